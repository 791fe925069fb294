"""A cell calibration file for `trendid train`: read, refused by name, given to bare bags."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from trendid_ros.cli.calibration_file import load_calibration
from trendid_ros.cli.train import give_calibration
from trendid_ros.core.calibration import CalibrationError, CellCalibration
from trendid_ros.core.session import Session


def _session(name: str, cal: CellCalibration | None) -> Session:
    z = np.zeros(1)
    return Session(name, np.zeros((1, 4, 4), np.float32), z, z, z, calibration=cal)


def test_yaml_and_json_files_read_back_the_fields(tmp_path: Path) -> None:
    yaml_file = tmp_path / 'cell.yaml'
    yaml_file.write_text('mm_per_px: 0.5\nfloor_mm: 612\nsurface_ref: median\n')
    assert load_calibration(yaml_file) == CellCalibration(
        mm_per_px=0.5, floor_mm=612.0, surface_ref='median'
    )
    json_file = tmp_path / 'cell.json'
    json_file.write_text('{"footprint_angle_deg": 90, "footprint_length_mm": 40}')
    cal = load_calibration(json_file)
    assert (cal.footprint_angle_deg, cal.footprint_length_mm) == (90.0, 40.0)


@pytest.mark.parametrize(
    ('text', 'message'),
    [
        ('floor_mm: -3\n', 'floor_mm must be > 0'),
        ('focal_px: 3\n', 'unknown calibration field'),
        ('- 1\n- 2\n', 'holds a mapping'),
        ('a: [1\n', 'not a YAML or JSON file'),
    ],
)
def test_a_bad_file_is_refused_naming_it(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / 'cell.yaml'
    path.write_text(text)
    with pytest.raises(CalibrationError, match=message) as e:
        load_calibration(path)
    assert str(path) in str(e.value)
    with pytest.raises(CalibrationError, match='cannot read'):
        load_calibration(tmp_path / 'missing.yaml')


def test_the_file_calibrates_only_sessions_that_record_none() -> None:
    own = CellCalibration(floor_mm=500.0)
    given = CellCalibration(floor_mm=612.0)
    sessions = [_session('recorded', own), _session('bare', None)]
    assert give_calibration(sessions, given) == 1
    assert [s.calibration for s in sessions] == [own, given]
