"""Launch grasp_weight_node (and optionally the simulated cell) with config/params.yaml.

    ros2 launch trendid_ros cell.launch.py model_path:=/path/to/model.pt
    ros2 launch trendid_ros cell.launch.py model_path:=model.pt sim:=true factory:=f2
    ros2 launch trendid_ros cell.launch.py model_path:=model.pt namespace:=cell1 \\
        use_sim_time:=true params_file:=/etc/trendid/params.yaml

Remap the topics to the cell's own with the usual launch remappings (see README). With a
``namespace`` the node's topics, its services and its parameters-file key move under it
(``/cell1/grasp_weight_predictor``); ``/diagnostics`` stays absolute. ``autostart:=false``
starts the node unconfigured, for a lifecycle manager to drive (``~/change_state``).
``sim:=true`` also starts ``sim_cell`` for ``factory`` and gives the node that factory's cell
calibration (``calibration_*``, ``roi_mm_per_px``) at start, so a model trained on several
factories' calibrations starts too; ``sim_cell`` sets it again before its first image.
"""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.launch_context import LaunchContext
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

from launch import LaunchDescription
from trendid_ros.core.sim import SimConfig
from trendid_ros.nodes.cell_calibration import as_params


def _nodes(context: LaunchContext) -> list[Node]:
    namespace = LaunchConfiguration('namespace')
    params_file = LaunchConfiguration('params_file')
    sim_time = ParameterValue(LaunchConfiguration('use_sim_time'), value_type=bool)
    sim = LaunchConfiguration('sim').perform(context).lower() == 'true'
    factory = LaunchConfiguration('factory').perform(context)
    calibration = as_params(SimConfig().calibration(factory)) if sim else {}
    return [
        Node(
            package='trendid_ros',
            executable='grasp_weight_node',
            name='grasp_weight_predictor',
            namespace=namespace,
            output='screen',
            parameters=[
                params_file,
                {
                    'model_path': ParameterValue(
                        LaunchConfiguration('model_path'), value_type=str
                    ),
                    'state_dir': ParameterValue(LaunchConfiguration('state_dir'), value_type=str),
                    'use_sim_time': sim_time,
                    'autostart': ParameterValue(LaunchConfiguration('autostart'), value_type=bool),
                    **calibration,
                },
            ],
        ),
        *(
            [
                Node(
                    package='trendid_ros',
                    executable='sim_cell',
                    name='sim_cell',
                    namespace=namespace,
                    output='screen',
                    parameters=[params_file, {'use_sim_time': sim_time, 'factory': factory}],
                )
            ]
            if sim
            else []
        ),
    ]


def generate_launch_description() -> LaunchDescription:
    params = Path(get_package_share_directory('trendid_ros')) / 'config' / 'params.yaml'
    return LaunchDescription(
        [
            DeclareLaunchArgument('model_path', description='checkpoint of the trained model'),
            DeclareLaunchArgument('params_file', default_value=str(params), description='YAML'),
            DeclareLaunchArgument('state_dir', default_value='', description='journal dir'),
            DeclareLaunchArgument('namespace', default_value='', description='of the cell'),
            DeclareLaunchArgument('use_sim_time', default_value='false', description='/clock'),
            DeclareLaunchArgument('autostart', default_value='true', description='or managed'),
            DeclareLaunchArgument('sim', default_value='false', description='start sim_cell'),
            DeclareLaunchArgument('factory', default_value='f1', description="sim's factory"),
            OpaqueFunction(function=_nodes),
        ]
    )
