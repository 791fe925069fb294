"""`CellCalibration`: what a real cell knows about its camera, tray and gripper.

The depth image D (mm from the camera, NaN invalid) of a grasp region becomes heights above
the tray floor, H = floor_mm - D, on a grid of mm_per_px. The gripper's footprint F is a
length x width rectangle centred in the region, its length at angle_deg from the image x
axis (counter-clockwise, image y pointing down). The robot measures its insertion depth a
from the surface reference s = ref(H over the centre patch of side surface_patch_mm), ref the
mean or the median. Every field is in the contract (docs/INTERFACE.md, "Cell calibration");
the simulator writes each factory's into its bags, checkpoints carry the training one, and
the node takes it as parameters.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
import numpy.typing as npt

SURFACE_REFS = ('mean', 'median')
"""Ways the robot's depth reference reads the centre patch."""


class CalibrationError(ValueError):
    """A calibration value out of range, or one that does not fit the region it is used on."""


@dataclass(frozen=True)
class CellCalibration:
    """One cell's camera scale, tray floor, gripper footprint and depth reference."""

    mm_per_px: float = 1.0
    """Metric size of one depth pixel at the tray, mm (CameraInfo: distance / fx)."""
    floor_mm: float = 400.0
    """Distance from the camera to the empty tray's floor, mm (`trendid calibrate-floor`)."""
    footprint_length_mm: float = 36.0
    """Gripper footprint length, mm."""
    footprint_width_mm: float = 24.0
    """Gripper footprint width, mm."""
    footprint_angle_deg: float = 0.0
    """Angle of the footprint's length from the image x axis, degrees."""
    surface_patch_mm: float = 6.0
    """Side of the centre patch the insertion depth is measured from, mm."""
    surface_ref: str = 'mean'
    """How the robot reads that patch: ``mean`` or ``median``."""

    def __post_init__(self) -> None:
        """Refuse values out of range, naming the field."""
        positive = ('mm_per_px', 'floor_mm', 'footprint_length_mm', 'footprint_width_mm')
        for name in (*positive, 'surface_patch_mm'):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0:
                raise CalibrationError(f'calibration {name} must be > 0, got {value}')
        if not math.isfinite(self.footprint_angle_deg):
            raise CalibrationError('calibration footprint_angle_deg must be finite')
        if self.surface_ref not in SURFACE_REFS:
            raise CalibrationError(
                f'calibration surface_ref must be one of {SURFACE_REFS}, got {self.surface_ref!r}'
            )

    def footprint_extent_mm(self) -> tuple[float, float]:
        """(along x, along y) extent of the rotated footprint, mm."""
        t = math.radians(self.footprint_angle_deg)
        c, s = abs(math.cos(t)), abs(math.sin(t))
        ln, wd = self.footprint_length_mm, self.footprint_width_mm
        return ln * c + wd * s, ln * s + wd * c

    def check_region(self, rows: int, cols: int) -> None:
        """CalibrationError if the footprint or the centre patch is larger than the region."""
        ex, ey = self.footprint_extent_mm()
        w_mm, h_mm = cols * self.mm_per_px, rows * self.mm_per_px
        if ex > w_mm + 1e-9 or ey > h_mm + 1e-9:
            raise CalibrationError(
                f'the gripper footprint ({self.footprint_length_mm:g} x '
                f'{self.footprint_width_mm:g} mm at {self.footprint_angle_deg:g} deg, '
                f'{ex:.1f} x {ey:.1f} mm in the image) is larger than the region '
                f'({cols} x {rows} px = {w_mm:.1f} x {h_mm:.1f} mm at {self.mm_per_px:g} mm/px)'
            )
        if self.surface_patch_mm > min(w_mm, h_mm):
            raise CalibrationError(
                f'the surface patch ({self.surface_patch_mm:g} mm) is larger than the region '
                f'({w_mm:.1f} x {h_mm:.1f} mm)'
            )

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (bags, checkpoints, reports)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = 'calibration') -> CellCalibration:
        """From a plain dict; CalibrationError naming ``where`` on unknown or bad fields."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise CalibrationError(f'{where}: unknown calibration field(s) {unknown}')
        try:
            return cls(**d)
        except (TypeError, CalibrationError) as e:
            raise CalibrationError(f'{where}: {e}') from e


@dataclass(frozen=True)
class FloorEstimate:
    """The tray floor's distance from the camera, measured on empty-tray frames."""

    floor_mm: float
    """Median over frames of each frame's median valid depth, mm."""
    spread_mm: float
    """Interquartile range of the per-frame medians, mm (a tilted or dirty tray shows here)."""
    frames: int
    """Frames with at least one valid pixel."""


def floor_distance(frames: Iterable[npt.ArrayLike]) -> FloorEstimate:
    """`FloorEstimate` of empty-tray depth frames (mm from the camera, NaN invalid).

    floor = median_f(median of the valid pixels of frame f), robust to a few frames with a
    hand or a piece in view; CalibrationError if no frame has a valid pixel.
    """
    medians = []
    for frame in frames:
        d = np.asarray(frame, dtype=np.float64)
        d = d[np.isfinite(d) & (d > 0)]
        if d.size:
            medians.append(float(np.median(d)))
    if not medians:
        raise CalibrationError('no empty-tray frame with a valid depth pixel')
    q1, q2, q3 = np.percentile(medians, [25, 50, 75])
    return FloorEstimate(float(q2), float(q3 - q1), len(medians))
