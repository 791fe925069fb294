"""Launch grasp_weight_node (and optionally the simulated cell) with config/params.yaml.

    ros2 launch trendid_ros cell.launch.py model_path:=/path/to/model.pt
    ros2 launch trendid_ros cell.launch.py model_path:=model.pt sim:=true

Remap the topics to the cell's own with the usual launch remappings (see README).
"""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription


def generate_launch_description() -> LaunchDescription:
    params = Path(get_package_share_directory('trendid_ros')) / 'config' / 'params.yaml'
    return LaunchDescription(
        [
            DeclareLaunchArgument('model_path', description='checkpoint of the trained model'),
            DeclareLaunchArgument('params_file', default_value=str(params)),
            DeclareLaunchArgument('state_dir', default_value='', description='journal dir'),
            DeclareLaunchArgument('sim', default_value='false', description='start sim_cell'),
            Node(
                package='trendid_ros',
                executable='grasp_weight_node',
                name='grasp_weight_predictor',
                output='screen',
                parameters=[
                    LaunchConfiguration('params_file'),
                    {
                        'model_path': LaunchConfiguration('model_path'),
                        'state_dir': LaunchConfiguration('state_dir'),
                    },
                ],
            ),
            Node(
                package='trendid_ros',
                executable='sim_cell',
                name='sim_cell',
                output='screen',
                parameters=[LaunchConfiguration('params_file')],
                condition=IfCondition(LaunchConfiguration('sim')),
            ),
        ]
    )
