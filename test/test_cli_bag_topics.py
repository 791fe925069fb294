"""`trendid train` and `trendid replay` on bags recorded under a cell's own topic names."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from node_harness import BAGS, BIN, tiny_model

from trendid_ros.bagio import TopicConfig, read_session, write_session
from trendid_ros.cli.main import main

CELL = TopicConfig(
    image='/camera/depth/image_rect_raw',
    executed_depth='/robot/executed_depth',
    weight='/loadcell/wrench',
    scale_msg_type='wrench',
)
OPTIONS = [
    '--image-topic',
    CELL.image,
    '--executed-depth-topic',
    CELL.executed_depth,
    '--weight-topic',
    CELL.weight,
    '--scale-type',
    'wrench',
]


def cell_bag(tmp_path: Path) -> Path:
    """A shipped session rewritten under the cell's names, weights as WrenchStamped."""
    session = read_session(BAGS / 'f2_green_onion_2026-03-02').session
    return write_session(session, tmp_path / 'bags', topics=CELL)


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(BIN / 'trendid'), *args], capture_output=True, text=True, timeout=300, check=False
    )


def test_train_reads_a_cell_bag_by_its_topic_names(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = cell_bag(tmp_path)
    out = tmp_path / 'model.pt'
    # The refusals through main() (what the script exits with), the training through the script.
    plain = main(
        ['train', '--bags', str(bag.parent), '--out', str(out), '--quick', '--no-progress']
    )
    assert plain == 1
    err = capsys.readouterr().err
    assert (  # every missing topic at once; the bag skipped, nothing left to train on
        'topics /depth/image_raw, /grasp/executed_depth, /scale/weight are missing (topics in '
        f'the bag: {sorted([CELL.image, CELL.executed_depth, CELL.weight])})'
    ) in err
    assert 'none of its 1 bags can be used' in err
    no_scale = main(['train', '--bags', str(bag.parent), '--out', str(out), *OPTIONS[:-2]])
    assert no_scale == 1
    assert (
        f'topic {CELL.weight} carries geometry_msgs/msg/WrenchStamped, expected '
        'std_msgs/msg/Float64 (a WrenchStamped scale? scale type wrench)'
    ) in capsys.readouterr().err
    assert not out.exists()
    done = _run(
        'train', '--bags', str(bag.parent), '--out', str(out), '--quick', '--no-progress', *OPTIONS
    )
    assert done.returncode == 0, done.stderr
    assert 'f2_green_onion_2026-03-02: 45 labelled grasps' in done.stderr
    assert 'trained on 45 grasps of 1 sessions' in done.stdout and out.is_file()


@pytest.mark.ros
@pytest.mark.slow
def test_replay_plays_a_cell_bag_into_the_node(tmp_path: Path) -> None:
    bag = cell_bag(tmp_path)
    wrong = _run('replay', str(bag), '--quiet', *OPTIONS[:-2])  # no --scale-type wrench
    assert wrong.returncode == 2
    assert (
        f'{bag}: topic {CELL.weight} carries geometry_msgs/msg/WrenchStamped, expected '
        'std_msgs/msg/Float64 (a WrenchStamped scale? scale type wrench)'
    ) in wrong.stderr
    report = tmp_path / 'report.json'
    done = _run(
        'replay',
        str(bag),
        '--rate',
        '0',
        '--quiet',
        '--model',
        str(tiny_model()),
        '--state-dir',
        str(tmp_path / 'state'),
        '--out',
        str(report),
        *OPTIONS,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    r = json.loads(report.read_text())
    assert r['images_sent'] == 45 and r['labelled_grasps_sent'] == 45 == r['labelled_grasps_seen']
