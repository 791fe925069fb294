"""`trendid calibrate-floor`: the floor distance from empty-tray frames of a bag another tool
wrote (the rosbags writer, test/cell_bags.py), against the simulated camera's truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cell_bags import CELL, CellBag, write_cell_bag

from helpers import run, script
from trendid_ros.cli.calibration_file import load_calibration
from trendid_ros.core.calibration import CalibrationError, floor_distance
from trendid_ros.core.session import Session
from trendid_ros.core.sim import SimConfig
from trendid_ros.core.sim.camera import depth_image


def _empty_tray(n: int, floor_mm: float) -> Session:
    """n frames of an empty tray seen by the simulated camera from floor_mm."""
    cfg = SimConfig(camera_height_mm=floor_mm)
    rng = np.random.default_rng(5)
    images = np.stack([depth_image(np.zeros((64, 64)), cfg, rng) for _ in range(n)])
    images[0, :, :20] = floor_mm - 60.0  # a hand in view on one frame: the median ignores it
    t = 1.7e9 + 6.0 * np.arange(n)
    return Session('empty', images, np.full(n, 20.0), np.full(n, 0.5), t)


def test_the_floor_is_measured_within_a_millimetre(tmp_path: Path) -> None:
    bag = tmp_path / 'empty_tray'
    write_cell_bag(bag, _empty_tray(12, 612.0), CellBag(camera_hz=0))
    out = tmp_path / 'cell.yaml'
    out.write_text('mm_per_px: 0.5\nfootprint_angle_deg: 90\n')
    done = run([script('trendid'), 'calibrate-floor', str(bag), '--image-topic', CELL.image,
                '--out', str(out)])  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert 'floor_mm: 612' in done.stdout and 'median of 12 frames' in done.stdout
    cal = load_calibration(out)
    # The camera rounds to 1 mm with 0.5 mm noise at 400 mm (more at 612): the median is the
    # floor to 1 mm; the file's other fields are kept.
    assert cal.floor_mm == pytest.approx(612.0, abs=1.0)
    assert (cal.mm_per_px, cal.footprint_angle_deg) == (0.5, 90.0)


def test_refusals_name_the_bag_and_topic(tmp_path: Path) -> None:
    bag = tmp_path / 'empty_tray'
    write_cell_bag(bag, _empty_tray(3, 400.0), CellBag(camera_hz=0))
    done = run([script('trendid'), 'calibrate-floor', str(bag), '--image-topic', '/nope'])
    assert done.returncode == 1
    assert done.stderr.startswith(f'trendid calibrate-floor: {bag}') and '/nope' in done.stderr
    with pytest.raises(CalibrationError, match='no empty-tray frame'):
        floor_distance([np.full((4, 4), np.nan)])
