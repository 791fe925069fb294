"""The README is the integrator's, in order, and every command it shows is exercised.

`trendid` lines run verbatim; `ros2` itself is not installable here, so its lines are checked
against what they name: the package's executables, launch files and their arguments,
parameters (the node's and `fleet_host`'s), topics and service; test_readme_commands runs the
node section's lines through the package's own entry points.
"""

from __future__ import annotations

import itertools
import re

import pytest
from quick_runs import GROUP, QuickRuns, readme_commands

from helpers import REPO
from trendid_ros.cli.main import build_parser
from trendid_ros.nodes import topics
from trendid_ros.nodes.cell_launch import ARGUMENTS
from trendid_ros.nodes.params import FIELDS

README = (REPO / 'README.md').read_text()
ENTRY_POINTS = ('trendid', 'grasp_weight_node', 'sim_cell', 'fleet_host')
SECTIONS = (
    'Quick start',
    'Install',
    'Calibrate the cell',
    'Start the node',
    'Topics',
    'Lifecycle',
    'Diagnostics',
    'Record, train, validate, swap, replay',
    'Shift report',
    'Results',
    'Links',
)
"""The README's sections, in the order a cell integrator needs them (issues 21, 22, 29)."""
MAX_LINES = 250
HOST_PARAMS = frozenset(
    re.findall(
        r"declare_parameter\(\s*'(\w+)'",
        (REPO / 'trendid_ros' / 'nodes' / 'fleet_host.py').read_text(),
    )
)
"""The parameters `fleet_host` declares on its own node (the cells' reach them too)."""


COMMANDS = readme_commands(README)
TRENDID = [c for c in COMMANDS if c[0] == 'trendid']
ROS2 = [c for c in COMMANDS if c[0] == 'ros2']


def test_readme_is_short_and_in_the_integrators_order() -> None:
    assert len(README.splitlines()) <= MAX_LINES
    assert tuple(re.findall(r'^## (.+)$', README, flags=re.M)) == SECTIONS
    quick = README[README.index('## Quick start') : README.index('## Install')]
    assert '```bash\nmake demo\nmake test\n```' in quick  # the quick start, and CI's command


def test_every_command_is_known() -> None:
    assert len(TRENDID) >= 5 and len(ROS2) >= 4
    for command in COMMANDS:
        assert command[0] in ('make', 'trendid', 'ros2'), command
    makefile = (REPO / 'Makefile').read_text()
    for command in COMMANDS:
        if command[0] == 'make':
            assert re.search(rf'^{command[1]}:', makefile, flags=re.M), command


@pytest.mark.parametrize('command', TRENDID, ids=lambda c: ' '.join(c[:2]))
def test_trendid_lines_parse(command: list[str]) -> None:
    build_parser().parse_args(command[1:])


@pytest.mark.slow
@pytest.mark.ros
@pytest.mark.xdist_group(GROUP)
def test_trendid_lines_run_verbatim_in_order(quick_runs: QuickRuns) -> None:
    """Each line in order in one directory (test/quick_runs.py: its outputs are checked by
    the tests of those commands)."""
    ran = quick_runs.readme()
    assert [r.command for r in ran] == TRENDID
    for r in ran:
        ok = (0, 3) if r.command[1] == 'validate' else (0,)  # validate: 0 promote, 3 keep
        assert r.result.returncode in ok, (
            r.command,
            r.result.stdout[-2000:],
            r.result.stderr[-2000:],
        )
    for produced in ('sessions', 'model.pt', 'replay.json', 'eval.json', 'bench.json'):
        assert (quick_runs.root / 'out' / produced).exists(), produced


def _ros_args(command: list[str]) -> tuple[dict[str, str], dict[str, str]]:
    params, remaps = {}, {}
    for flag, value in itertools.pairwise(command):
        if flag == '-p':
            name, _, v = value.partition(':=')
            params[name] = v
        elif flag == '-r':
            src, _, dst = value.partition(':=')
            remaps[src] = dst
    return params, remaps


@pytest.mark.parametrize('command', ROS2, ids=lambda c: ' '.join(c[:2]))
def test_ros2_lines_name_what_exists(command: list[str]) -> None:
    verb = command[1]
    node_topics = {
        topics.IMAGE,
        topics.WEIGHT,
        topics.EXECUTED_DEPTH,
        topics.INSERTION_DEPTH,
        topics.PREDICTION,
        topics.GRASP_PREDICTION,
        topics.TREND,
        topics.LOT_START,
    }
    if verb == 'run':
        assert command[2] == 'trendid_ros' and command[3] in ENTRY_POINTS
        params, remaps = _ros_args(command)
        known = set(FIELDS) | (HOST_PARAMS if command[3] == 'fleet_host' else set())
        assert set(params) <= known, set(params) - known
        assert set(remaps) <= node_topics
        if '--params-file' in command:
            assert (REPO / command[command.index('--params-file') + 1]).is_file()
    elif verb == 'launch':
        assert command[2] == 'trendid_ros' and (REPO / 'launch' / command[3]).is_file()
        launch = (REPO / 'launch' / command[3]).read_text()
        if command[3] == 'cell.launch.py':  # its arguments are cell_launch's
            assert {a.partition(':=')[0] for a in command[4:]} <= set(ARGUMENTS)
        else:
            for arg in command[4:]:
                assert f"DeclareLaunchArgument('{arg.partition(':=')[0]}'" in launch, arg
        params_file = dict(a.partition(':=')[::2] for a in command[4:]).get('params_file')
        assert params_file is None or (REPO / params_file).is_file(), params_file
    elif verb == 'topic':
        words = [w for w in command[3:] if not w.startswith('--')]
        assert words[0].lstrip('/') in node_topics | {topics.DIAGNOSTICS.lstrip('/')}
        if command[2] == 'pub':  # the type it names is the one the node subscribes with
            assert words[0].lstrip('/') == topics.LOT_START
            assert words[1] == 'trendid_interfaces/msg/LotStart'
    elif verb == 'service':
        assert command[3] == topics.RESET_TREND_SERVICE
        assert command[4] == 'std_srvs/srv/Trigger'
    elif verb == 'bag':
        recorded = {t.lstrip('/') for t in command if t.startswith('/')}
        assert recorded == {topics.IMAGE, topics.EXECUTED_DEPTH, topics.WEIGHT}
    else:
        pytest.fail(f'unchecked ros2 verb {verb}')


def test_model_path_in_readme_exists() -> None:
    checked = 0
    for command in ROS2:
        params, _ = _ros_args(command)
        if command[1] == 'launch':
            params = dict(a.partition(':=')[::2] for a in command[4:])
        if 'model_path' in params:
            assert (REPO / params['model_path']).is_file(), params['model_path']
            checked += 1
    assert checked >= 3, checked
