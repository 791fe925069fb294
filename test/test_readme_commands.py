"""The README's quick start and node section run as written; the defaults it states are the
declarations (issue 29).

The quick start is ``make demo`` and ``make test``: CI runs ``make test`` (and this file in it),
so neither is run again here; the README's ``trendid`` lines run once per session in
test/quick_runs.py (test_readme). The node section ("Start the node") runs here, each line in a
temporary directory holding the README's relative paths (``models/``, ``config/``), under the
DDS isolation conftest sets, through the package's own entry points, since ros2cli and
``launch`` are not installable here:

- ``ros2 run trendid_ros X ARGS``: the venv's console script ``X ARGS``;
- ``ros2 launch trendid_ros cell.launch.py ARGS``: each node ``nodes/cell_launch.py`` gives for
  ARGS (what the launch file starts), as its console script with the same arguments;
- ``ros2 topic echo``, ``ros2 service call``, ``ros2 topic pub``: the same through an rclpy
  client, against the node the ``ros2 run`` line started.

Each node is brought to active, does what its line says, and exits 0 on SIGINT. Not run here,
for want of the tools: ``ros2 bag record`` (no rosbag2; bags as it writes them come from
test/cell_bags.py, and the README's ``empty_tray`` one from quick_runs) and ``ros2 lifecycle
set`` (no ros2cli; the same ``~/change_state`` transitions: test_node_lifecycle), both named in
the README's prose, not in its command blocks.
"""

from __future__ import annotations

import itertools
import json
import re
import shlex
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from lifecycle_msgs.srv import GetState
from node_harness import (
    BIN,
    REPO,
    RESEND_S,
    WAIT_S,
    CellClient,
    cell_client,
    log_on_failure,
    sim_images,
    wait_until,
)
from quick_runs import readme_commands
from sensor_msgs.msg import Image
from std_msgs.msg import Float64

from trendid_ros.core.sim import SimConfig
from trendid_ros.nodes import process, topics
from trendid_ros.nodes.cell_calibration import as_params
from trendid_ros.nodes.cell_launch import NodeSpec, cell_nodes
from trendid_ros.nodes.params import FIELDS, NodeParams

README = (REPO / 'README.md').read_text()
EXAMPLE = REPO / 'config' / 'cell.example.yaml'


def _section(title: str) -> str:
    start = README.index(f'## {title}\n')
    end = README.find('\n## ', start + 1)
    return README[start : end if end > 0 else None]


NODE_SECTION = readme_commands(_section('Start the node'))
QUICK_START = readme_commands(_section('Quick start'))
RUN = [c for c in NODE_SECTION if c[:2] == ['ros2', 'run']]
LAUNCH = [c for c in NODE_SECTION if c[:2] == ['ros2', 'launch']]
CLIENT = [c for c in NODE_SECTION if c[:2] in (['ros2', 'topic'], ['ros2', 'service'])]
NODE = f'/{topics.NODE_NAME}'


def test_every_command_of_the_quick_start_and_node_section_is_run() -> None:
    assert QUICK_START == [['make', 'demo'], ['make', 'test']]  # CI's own job: not re-run
    assert len(RUN) == 1 and len(LAUNCH) >= 2 and len(CLIENT) >= 3
    assert sorted(map(tuple, RUN + LAUNCH + CLIENT)) == sorted(map(tuple, NODE_SECTION))
    for c in CLIENT:  # the client below does exactly these
        assert c[2:4] in (
            ['echo', f'/{topics.INSERTION_DEPTH}'],
            ['call', f'{NODE}/reset_trend'],
            ['pub', '--once'],
        ), c


def _workdir(tmp_path: Path) -> Path:
    """A directory with the README's relative paths, where its commands run."""
    work = tmp_path / 'cell'
    work.mkdir()
    for name in ('models', 'config'):
        (work / name).symlink_to(REPO / name)
    return work


def _start(work: Path, executable: str, args: list[str]) -> process.RosProcess:
    """``executable args`` (a console script of the venv) run in ``work``."""
    line = shlex.join([str(BIN / executable), *args])
    return process.RosProcess(
        ['bash', '-c', f'cd {shlex.quote(str(work))} && exec {line}'],
        work / f'{executable}_{time.monotonic_ns()}.log',
    )


def _state(c: CellClient) -> str:
    client = c.create_client(GetState, f'{NODE}/get_state')
    answer = c._call(client, GetState.Request(), resend_s=RESEND_S)
    return str(answer.current_state.label)


def _f1_calibration() -> str:
    """The `/diagnostics` ``calibration`` of the example file: the factory f1's, as JSON."""
    return json.dumps(SimConfig().calibration('f1').to_dict(), sort_keys=True)


def _remapped(c: CellClient, command: list[str]) -> None:
    """Publish the images and weights on the topics the command remaps the node's to."""
    remaps = dict(v.split(':=', 1) for f, v in itertools.pairwise(command) if f == '-r')
    image = remaps.get(topics.IMAGE, topics.IMAGE)
    weight = remaps.get(topics.WEIGHT, topics.WEIGHT)
    c.pub_image = c.create_publisher(Image, image, topics.PUBLISHER_IMAGE_QOS)
    c.pub_weight = c.create_publisher(Float64, weight, topics.EVENT_QOS)


def _lot_start(command: list[str]) -> dict[str, Any]:
    """The message of the README's ``ros2 topic pub ... LotStart "{...}"`` line."""
    fields = yaml.safe_load(command[-1])
    assert set(fields) == {'material', 'batch'}, fields
    return {k: str(v) for k, v in fields.items()}


@pytest.mark.ros
@pytest.mark.slow
def test_ros2_run_line_starts_the_shipped_model_and_answers(tmp_path: Path) -> None:
    (command,) = RUN
    assert command[2:4] == ['trendid_ros', 'grasp_weight_node']
    work = _workdir(tmp_path)
    images, times = sim_images(2)  # the factory f1's cell, the example file's calibration
    with _start(work, command[3], command[4:]) as node, cell_client() as c, log_on_failure(node):
        _remapped(c, command)
        c.wait_ready()
        assert _state(c) == 'active'
        wait_until(lambda: 'calibration' in c.diag, WAIT_S, 'the calibration in /diagnostics')
        assert c.diag['calibration'] == _f1_calibration()
        for line in CLIENT:
            if line[2] == 'echo':  # an image in, the depth out on grasp/insertion_depth
                rows, depth = c.decide(c.image(images[0], times[0]))
                assert rows[0, 0] <= depth <= rows[-1, 0]
                n = c.counter('labelled_grasps_total')
                c.weigh(6.1)
                wait_until(lambda n=n: c.counter('labelled_grasps_total') > n, WAIT_S, 'grasp')
            elif line[2] == 'call':
                n = len(c.lot_changes)
                assert c.reset().success
                wait_until(lambda n=n: len(c.lot_changes) > n, WAIT_S, 'the reset LotChange')
                assert c.lot_changes[-1].reason == 'announced'
            else:
                msg = _lot_start(line)
                change = c.lot_start(msg['batch'], msg['material'])
                assert change.reason == 'announced'
        assert node.stop() == 0, node.log_text()[-2000:]
    assert (work / 'trendid_state' / 'journal.jsonl').is_file()  # state_dir, relative to cwd


def _launch_args(command: list[str]) -> dict[str, str]:
    assert command[2:4] == ['trendid_ros', 'cell.launch.py']
    return dict(a.split(':=', 1) for a in command[4:])


def _launched(work: Path, specs: list[NodeSpec]) -> list[process.RosProcess]:
    return [_start(work, s.executable, s.argv()) for s in specs]


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize('index', range(len(LAUNCH)))
def test_ros2_launch_lines_start_their_nodes(tmp_path: Path, index: int) -> None:
    command = LAUNCH[index]
    args = _launch_args(command)
    specs = cell_nodes(args, str(REPO / 'config' / 'params.yaml'))
    work = _workdir(tmp_path)
    procs = _launched(work, specs)
    try:
        with cell_client() as c, log_on_failure(*procs):
            wait_until(lambda: c.counter('decisions') >= 0, WAIT_S, 'the node /diagnostics')
            assert _state(c) == 'active'
            wait_until(lambda: 'calibration' in c.diag, WAIT_S, 'the calibration')
            factory = args.get('factory', 'f1')  # sim:=true: its factory's; else the file's
            cal = SimConfig().calibration(factory).to_dict()
            assert c.diag['calibration'] == json.dumps(cal, sort_keys=True)
            if args.get('sim') == 'true':  # sim_cell grasps: labelled grasps reach the node
                wait_until(
                    lambda: c.counter('labelled_grasps_total') >= 2, WAIT_S, 'sim_cell grasps'
                )
            node = procs[0]
            assert node.stop() == 0, node.log_text()[-2000:]
    finally:
        for p in procs:
            p.stop()
    if args.get('state_dir'):
        assert (work / args['state_dir'] / 'journal.jsonl').is_file()


def _stated_defaults(text: str) -> dict[str, str]:
    """Each ```name` (default...)`` of the README's parameter paragraph: name -> its text."""
    return dict(re.findall(r'`(\w+)` \(([^()]*)\)', text))


def _value(text: str) -> Any:
    """The value a stated default names: `x`, true/false, empty, or a number."""
    head = re.split(r'[,:;]| grams| nats| /', text, maxsplit=1)[0].strip()
    if head.startswith('`'):
        return head.strip('`')
    if head in ('true', 'false'):
        return head == 'true'
    if head.startswith('empty'):
        return ''
    return float(head)


def test_every_default_the_readme_states_is_the_declared_one() -> None:
    text = _section('Start the node')
    paragraph = text[text.index('Parameters (') :]
    stated = _stated_defaults(' '.join(paragraph.split()))
    model_range = {'depth_min_mm', 'depth_max_mm'}  # default: the model's trained range
    for name in model_range:
        assert name not in stated or "the model's trained range" in stated[name]
    checked = 0
    for name, text_ in stated.items():
        if name not in FIELDS or name in model_range:
            continue
        default = getattr(NodeParams(), name)
        assert _value(text_) == default, (name, text_, default)
        checked += 1
    assert checked >= 24, checked
    calibrate = _section('Calibrate the cell')
    named = set(re.findall(r'`(\w+)`', calibrate + text))
    assert set(FIELDS) <= named, sorted(set(FIELDS) - named)  # every parameter is named
    for name in FIELDS:  # the calibration parameters: 0 / empty, the model's
        if name.startswith('calibration_'):
            assert getattr(NodeParams(), name) in (0.0, ''), name


def test_the_example_file_holds_a_real_calibration_and_the_declared_defaults() -> None:
    raw = yaml.safe_load(EXAMPLE.read_text())
    node = raw['/**/grasp_weight_predictor']['ros__parameters']
    assert set(node) <= set(FIELDS)
    calibration = as_params(SimConfig().calibration('f1'))
    assert {k: node[k] for k in calibration} == calibration
    for name, value in node.items():
        if name not in calibration:
            assert value == getattr(NodeParams(), name), name
