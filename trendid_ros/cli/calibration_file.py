"""A cell calibration file (YAML or JSON): the `CellCalibration` fields of one cell.

    mm_per_px: 0.5
    floor_mm: 612.0
    footprint_length_mm: 36.0
    footprint_width_mm: 24.0
    footprint_angle_deg: 90.0
    surface_patch_mm: 6.0
    surface_ref: median

Fields left out take the defaults of `CellCalibration` (docs/INTERFACE.md, "Cell calibration").
"""

from __future__ import annotations

from pathlib import Path

from ruamel.yaml import YAML
from ruamel.yaml.error import YAMLError

from trendid_ros.core.calibration import CalibrationError, CellCalibration


def load_calibration(path: Path) -> CellCalibration:
    """The calibration a file states; CalibrationError naming the file on any problem."""
    try:
        data = YAML(typ='safe', pure=True).load(path.read_text())  # JSON is YAML too
    except OSError as e:
        raise CalibrationError(f'{path}: cannot read the calibration file: {e.strerror}') from e
    except YAMLError as e:
        raise CalibrationError(f'{path}: not a YAML or JSON file: {e}') from e
    if not isinstance(data, dict):
        raise CalibrationError(f'{path}: a calibration file holds a mapping of fields')
    return CellCalibration.from_dict(data, where=str(path))
