"""`trendid train --bags` on a folder of real bags (rosbags writer: MCAP, sqlite3, loose .db3)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
from cell_bags import CELL, CellBag, calibration_file, write_cell_bag
from node_harness import BIN
from rosbags.rosbag2 import StoragePlugin, Writer

from trendid_ros.bagio import BagTopicError, read_session
from trendid_ros.bagio.layout import TYPESTORE
from trendid_ros.core.session import Session
from trendid_ros.core.sim import SimConfig, generate_dataset

TOPIC_OPTIONS = [
    '--image-topic',
    CELL.image,
    '--executed-depth-topic',
    CELL.executed_depth,
    '--weight-topic',
    CELL.weight,
]


def _sessions() -> list[Session]:
    return generate_dataset(SimConfig(seed=78, sessions_per_material=2, grasps_per_session=6))


def _folder(root: Path) -> Path:
    """Three usable bags (MCAP dir, sqlite3 dir, a loose .db3) and two that are not.

    ``a_mcap/``, ``b_sqlite3/``, ``c_no_scale/`` (images only), ``d_loose.db3``,
    ``e_truncated.mcap`` (cut in the middle).
    """
    bags = root / 'bags'
    s = _sessions()
    write_cell_bag(bags / 'a_mcap', s[0], CellBag(camera_hz=0))
    write_cell_bag(bags / 'b_sqlite3', s[1], CellBag(camera_hz=0, storage='sqlite3'))
    with Writer(bags / 'c_no_scale', version=9, storage_plugin=StoragePlugin.MCAP) as w:
        w.add_connection(CELL.image, 'sensor_msgs/msg/Image', typestore=TYPESTORE)
    tmp = root / 'tmp'
    write_cell_bag(tmp / 'loose', s[2], CellBag(camera_hz=0, storage='sqlite3'))
    shutil.copy(tmp / 'loose' / 'loose.db3', bags / 'd_loose.db3')
    write_cell_bag(tmp / 'cut', s[3], CellBag(camera_hz=0))
    data = (tmp / 'cut' / 'cut.mcap').read_bytes()
    (bags / 'e_truncated.mcap').write_bytes(data[: len(data) // 2])
    return bags


def _train(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(BIN / 'trendid'), 'train', '--quick', '--no-progress', *args, *TOPIC_OPTIONS],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )


def test_a_folder_of_real_bags_trains_on_the_usable_ones_and_names_the_others(
    tmp_path: Path,
) -> None:
    bags = _folder(tmp_path)
    out = tmp_path / 'model.pt'
    done = _train(
        '--bags', str(bags), '--out', str(out), '--calibration', str(calibration_file(tmp_path))
    )
    assert done.returncode == 0, done.stderr
    err = done.stderr
    for name in ('a_mcap', 'b_sqlite3', 'd_loose'):
        assert f'{name}: 6 labelled grasps, 0 unpaired images, rejected: none' in err, err
    assert (
        f'skipped: {bags / "c_no_scale"}: topics {CELL.executed_depth}, {CELL.weight} are '
        f"missing (topics in the bag: ['{CELL.image}'])"
    ) in err
    assert f'skipped: {bags / "e_truncated.mcap"}: ' in err
    assert f'{bags}: 3 of 5 bags used (18 labelled grasps), 2 skipped' in err
    assert 'trained on 18 grasps of 3 sessions' in done.stdout and out.is_file()


def test_strict_fails_on_the_first_unusable_bag(tmp_path: Path) -> None:
    bags = _folder(tmp_path)
    done = _train('--bags', str(bags), '--out', str(tmp_path / 'model.pt'), '--strict')
    assert done.returncode == 1
    assert done.stderr.strip().endswith(
        f'trendid train: {bags / "c_no_scale"}: topics {CELL.executed_depth}, {CELL.weight} '
        f"are missing (topics in the bag: ['{CELL.image}'])"
    ), done.stderr
    assert not (tmp_path / 'model.pt').exists()


def test_every_problem_of_a_bag_is_named_at_once(tmp_path: Path) -> None:
    """A bag with the image topic as CompressedImage and no executed depth or scale."""
    path = tmp_path / 'compressed'
    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        w.add_connection(CELL.image, 'sensor_msgs/msg/CompressedImage', typestore=TYPESTORE)
        w.add_connection('/tf', 'tf2_msgs/msg/TFMessage', typestore=TYPESTORE)
    with pytest.raises(BagTopicError) as err:
        read_session(path, topics=CELL)
    assert str(err.value) == (
        f'{path}: topics {CELL.executed_depth}, {CELL.weight} are missing (topics in the bag: '
        f"['{CELL.image}', '/tf']); topic {CELL.image} carries sensor_msgs/msg/CompressedImage, "
        'expected sensor_msgs/msg/Image (compressed depth images cannot be read: record the raw '
        'depth topic)'
    )


def test_a_scale_stream_read_per_grasp_hints_at_stream_mode(tmp_path: Path) -> None:
    path = tmp_path / 'stream'
    write_cell_bag(path, _sessions()[0], CellBag(camera_hz=0, scale='stream'))
    summary = read_session(path, topics=CELL).summary()
    assert 'duplicate' in summary and '--scale-mode stream' in summary
