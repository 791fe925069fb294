"""A real cell's bags read for training: a 5 Hz camera, a continuous load cell (stream mode).

Bags written by the rosbags writer (test/cell_bags.py); the simulated session and load cell
are the ground truth.
"""

from __future__ import annotations

import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from cell_bags import CELL, CellBag, calibration_file, paired_stamp, write_cell_bag
from node_harness import BIN

from trendid_ros.bagio import read_session
from trendid_ros.bagio.reader import ReadConfig
from trendid_ros.core.scale import StepKind
from trendid_ros.core.session import Session
from trendid_ros.core.sim import SimConfig, generate_dataset
from trendid_ros.core.sim.load_cell import LoadCellConfig

STEP_TOLERANCE_G = 0.3
"""Largest error of a weight from the stream against the simulated mass (test_scale_settle)."""


def _session(grasps: int) -> Session:
    return generate_dataset(
        SimConfig(seed=80, sessions_per_material=1, grasps_per_session=grasps)
    )[0]


def _as_16uc1(images: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(images), np.clip(np.rint(images), 1, 65535), np.nan)


def test_a_streaming_camera_labels_each_grasp_with_the_frame_it_used(tmp_path: Path) -> None:
    """5 Hz: the last frame before the executed depth (the tray before the grasp) is the image."""
    s = _session(10)
    bag = tmp_path / 'camera_5hz'
    write_cell_bag(bag, s, CellBag(camera_hz=5.0))
    r = read_session(bag, topics=CELL)
    assert r.report.paired == 10
    np.testing.assert_array_equal(r.session.images_mm, _as_16uc1(s.images_mm))
    np.testing.assert_allclose(
        r.session.times_s, [paired_stamp(i, 5.0) for i in range(10)], rtol=0, atol=1e-6
    )
    np.testing.assert_array_equal(r.session.depths_mm, s.depths_mm)
    np.testing.assert_array_equal(r.session.weights_g, s.weights_g)
    assert r.report.unpaired_images == r.message_counts[CELL.image] - 10


@pytest.mark.parametrize(
    ('rate_hz', 'noise_g', 'wrench', 'storage'),
    [(10.0, 0.03, False, 'mcap'), (100.0, 0.05, True, 'sqlite3'), (1000.0, 0.2, True, 'mcap')],
)
def test_stream_mode_takes_each_grasps_weight_from_the_load_cell(
    tmp_path: Path, rate_hz: float, noise_g: float, wrench: bool, storage: str
) -> None:
    """The settled steps are the simulated masses within 0.3 g, each with its own image."""
    s = _session(8 if rate_hz < 1000 else 4)
    cfg = CellBag(
        camera_hz=5.0,
        scale='stream',
        wrench=wrench,
        load_cell=LoadCellConfig(rate_hz=rate_hz, noise_g=noise_g),
        storage=storage,  # type: ignore[arg-type]
    )
    bag = tmp_path / 'stream'
    masses = write_cell_bag(bag, s, cfg)
    topics = replace(CELL, scale_msg_type='wrench' if wrench else 'float64')
    r = read_session(bag, topics=topics, config=ReadConfig(scale_mode='stream'))
    n = len(s)
    assert r.report.paired == n, r.summary()
    assert np.max(np.abs(r.session.weights_g - masses)) <= STEP_TOLERANCE_G
    np.testing.assert_array_equal(r.session.images_mm, _as_16uc1(s.images_mm))
    np.testing.assert_array_equal(r.session.depths_mm, s.depths_mm)
    assert r.scale is not None
    assert r.scale.events[StepKind.GRASP] == n and r.scale.events[StepKind.BASELINE] == 1
    assert r.scale.samples == r.message_counts[topics.weight]
    assert f'steps: grasp {n}, baseline 1' in r.summary()


def test_train_takes_a_stream_bag_with_scale_mode_stream(tmp_path: Path) -> None:
    bags = tmp_path / 'bags'
    write_cell_bag(bags / 'stream', _session(8), CellBag(camera_hz=5.0, scale='stream'))
    cmd = [str(BIN / 'trendid'), 'train', '--bags', str(bags), '--out', str(tmp_path / 'm.pt')]
    cmd += ['--quick', '--no-progress', '--scale-mode', 'stream']
    cmd += ['--calibration', str(calibration_file(tmp_path))]
    cmd += ['--image-topic', CELL.image, '--executed-depth-topic', CELL.executed_depth]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stderr
    assert 'stream: 8 labelled grasps' in done.stderr
    assert 'scale stream: ' in done.stderr and 'steps: grasp 8, baseline 1' in done.stderr
    assert 'trained on 8 grasps of 1 sessions' in done.stdout
