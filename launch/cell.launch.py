"""Launch grasp_weight_node (and optionally the simulated cell) with a parameters file.

    ros2 launch trendid_ros cell.launch.py model_path:=/path/to/model.pt \\
        params_file:=/etc/trendid/cell.yaml
    ros2 launch trendid_ros cell.launch.py model_path:=model.pt sim:=true factory:=f2
    ros2 launch trendid_ros cell.launch.py model_path:=model.pt namespace:=cell1 \\
        use_sim_time:=true params_file:=/etc/trendid/cell.yaml

The arguments and what each node gets are ``trendid_ros.nodes.cell_launch``'s (plain data, so
that a test runs the same nodes where ``launch`` is not installed). ``params_file`` defaults
to the installed ``config/params.yaml``; a cell's own file (``config/cell.example.yaml``)
holds its calibration. With a ``namespace`` the node's topics, its services and its
parameters-file key move under it (``/cell1/grasp_weight_predictor``); ``/diagnostics`` stays
absolute. ``autostart:=false`` starts the node unconfigured, for a lifecycle manager to drive
(``~/change_state``). ``sim:=true`` also starts ``sim_cell`` for ``factory`` and gives the
node that factory's cell calibration at start; ``sim_cell`` sets it again before its first
image. Remap the topics to the cell's own with the usual launch remappings (see README).
"""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.launch_context import LaunchContext
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription
from trendid_ros.nodes.cell_launch import ARGUMENTS, cell_nodes


def _nodes(context: LaunchContext) -> list[Node]:
    params = Path(get_package_share_directory('trendid_ros')) / 'config' / 'params.yaml'
    given = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    return [
        Node(
            package='trendid_ros',
            executable=spec.executable,
            name=spec.name,
            namespace=spec.namespace,
            output='screen',
            parameters=[spec.params_file, spec.parameters],
        )
        for spec in cell_nodes(given, str(params))
    ]


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription(
        [
            *(
                DeclareLaunchArgument(name, description=text)
                if default is None
                else DeclareLaunchArgument(name, default_value=default, description=text)
                for name, (default, text) in ARGUMENTS.items()
            ),
            OpaqueFunction(function=_nodes),
        ]
    )
