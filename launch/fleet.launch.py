"""Launch a list of cells, each in its own namespace, sharing one model (issue 14).

    ros2 launch trendid_ros fleet.launch.py model_path:=model.pt cells:=cell1,cell2,cell3
    ros2 launch trendid_ros fleet.launch.py model_path:=model.pt cells:=cell1,cell2 \\
        one_process:=false state_root:=/var/lib/trendid sim:=true

Cell K gets namespace ``/K`` (topics ``/K/depth/image_raw`` ..., node
``/K/grasp_weight_predictor``), its own Trend and, with ``state_root``, its journal and lot
library in ``state_root/K``. ``one_process:=true`` (default) serves every cell from one
``fleet_host`` process (one copy of the weights, a multi-threaded executor);
``one_process:=false`` starts one ``grasp_weight_node`` process per cell (the same checkpoint
file, one copy each). ``sim:=true`` adds a ``sim_cell`` per cell. Parameters for every cell
come from ``params_file`` (its ``/**:`` key; a ``/K/grasp_weight_predictor:`` key for one
cell). All cells share the fleet topic ``/fleet/lots``.
"""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.launch_context import LaunchContext
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription
from trendid_ros.nodes.fleet_host import parse_cells


def _cells(context: LaunchContext) -> list[Node]:
    cells = parse_cells(LaunchConfiguration('cells').perform(context))
    model_path = LaunchConfiguration('model_path').perform(context)
    params_file = LaunchConfiguration('params_file').perform(context)
    state_root = LaunchConfiguration('state_root').perform(context)
    one_process = LaunchConfiguration('one_process').perform(context).lower() == 'true'
    sim = LaunchConfiguration('sim').perform(context).lower() == 'true'
    actions = []
    if one_process:
        actions.append(
            Node(
                package='trendid_ros',
                executable='fleet_host',
                name='fleet_host',
                output='screen',
                parameters=[
                    params_file,
                    {'cells': cells, 'model_path': model_path, 'state_root': state_root},
                ],
            )
        )
    for cell in cells:
        if not one_process:
            state_dir = str(Path(state_root) / cell) if state_root else ''
            actions.append(
                Node(
                    package='trendid_ros',
                    executable='grasp_weight_node',
                    name='grasp_weight_predictor',
                    namespace=cell,
                    output='screen',
                    parameters=[params_file, {'model_path': model_path, 'state_dir': state_dir}],
                )
            )
        if sim:
            actions.append(
                Node(
                    package='trendid_ros',
                    executable='sim_cell',
                    name='sim_cell',
                    namespace=cell,
                    output='screen',
                    parameters=[params_file],
                )
            )
    return actions


def generate_launch_description() -> LaunchDescription:
    params = Path(get_package_share_directory('trendid_ros')) / 'config' / 'params.yaml'
    return LaunchDescription(
        [
            DeclareLaunchArgument('model_path', description='checkpoint of the trained model'),
            DeclareLaunchArgument('cells', description='cell names: cell1,cell2,...'),
            DeclareLaunchArgument('params_file', default_value=str(params), description='YAML'),
            DeclareLaunchArgument('state_root', default_value='', description='state_root/K'),
            DeclareLaunchArgument('one_process', default_value='true', description='fleet_host'),
            DeclareLaunchArgument('sim', default_value='false', description='a sim_cell each'),
            OpaqueFunction(function=_cells),
        ]
    )
