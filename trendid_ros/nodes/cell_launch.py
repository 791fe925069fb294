"""What ``launch/cell.launch.py`` starts, as plain data: each node and its parameters.

The launch file turns each :class:`NodeSpec` into a ``launch_ros`` ``Node``; where ``launch``
is not installed (this project's venv) :meth:`NodeSpec.argv` is the same node as a command
line (``grasp_weight_node --ros-args -r __node:=... --params-file FILE -p ...``), which the
docs test runs for the README's ``ros2 launch`` lines. ROS-free.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from trendid_ros.core.sim import SimConfig
from trendid_ros.nodes.cell_calibration import as_params
from trendid_ros.nodes.process import ParamValue, ros_args

ARGUMENTS: dict[str, tuple[str | None, str]] = {
    'model_path': (None, 'checkpoint of the trained model (trendid train)'),
    'params_file': ('', 'parameters file (default: the installed config/params.yaml)'),
    'state_dir': ('', 'journal directory (empty: in memory only)'),
    'namespace': ('', 'namespace of the cell, e.g. cell1'),
    'use_sim_time': ('false', 'the node clock follows /clock'),
    'autostart': ('true', 'configure and activate at start; false: a managed node'),
    'sim': ('false', 'also start sim_cell, and give the node its factory calibration'),
    'factory': ('f1', 'the simulated factory of sim:=true'),
}
"""Launch argument -> (default, None: required; description)."""


@dataclass(frozen=True)
class NodeSpec:
    """One node of the launch: what ``launch_ros.actions.Node`` is given."""

    executable: str
    name: str
    namespace: str
    params_file: str
    parameters: dict[str, ParamValue] = field(default_factory=dict)
    """Set after the file, as launch_ros passes a dict after a file."""

    def argv(self) -> list[str]:
        """The node's arguments after its executable, as ``ros2 run`` would take them."""
        ns = ['-r', f'__ns:=/{self.namespace.strip("/")}'] if self.namespace.strip('/') else []
        out = ros_args({}, {'__node': self.name})
        return [*out, *ns, '--params-file', self.params_file, *ros_args(self.parameters)[1:]]


def _flag(name: str, text: str) -> bool:
    value = text.strip().lower()
    if value not in ('true', 'false'):
        raise ValueError(f'launch argument {name}:={text!r}: give true or false')
    return value == 'true'


def cell_nodes(given: Mapping[str, str], default_params_file: str) -> list[NodeSpec]:
    """The nodes of ``cell.launch.py`` for the launch arguments ``given`` (defaults filled).

    ValueError for an unknown argument, a missing ``model_path`` or a flag not true/false.
    """
    unknown = set(given) - set(ARGUMENTS)
    if unknown:
        raise ValueError(f'unknown launch arguments {sorted(unknown)}; known: {list(ARGUMENTS)}')
    args = {name: given.get(name, default) for name, (default, _) in ARGUMENTS.items()}
    model_path = args['model_path']
    if model_path is None:
        raise ValueError('launch argument model_path is required')
    params_file = args['params_file'] or default_params_file
    sim_time = _flag('use_sim_time', str(args['use_sim_time']))
    sim = _flag('sim', str(args['sim']))
    factory = str(args['factory'])
    calibration = as_params(SimConfig().calibration(factory)) if sim else {}
    namespace = str(args['namespace'])
    node = NodeSpec(
        'grasp_weight_node',
        'grasp_weight_predictor',
        namespace,
        params_file,
        {
            'model_path': model_path,
            'state_dir': str(args['state_dir']),
            'use_sim_time': sim_time,
            'autostart': _flag('autostart', str(args['autostart'])),
            **calibration,
        },
    )
    cell = NodeSpec(
        'sim_cell',
        'sim_cell',
        namespace,
        params_file,
        {'use_sim_time': sim_time, 'factory': factory},
    )
    return [node, cell] if sim else [node]
