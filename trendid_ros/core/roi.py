"""Region of interest of a full camera frame, and the check of its scale against the model.

A region (x, y, width, height) in pixels, as ``sensor_msgs/RegionOfInterest`` gives it:
columns x .. x + width - 1, rows y .. y + height - 1; width 0 (height 0) reaches the right
(bottom) edge of the frame, so (0, 0, 0, 0) is the whole frame. A region not inside the frame
is refused, never clipped (a clipped region would show the model a different scale).

Scale: the model centre-crops its input square, so what it sees of a region is a square of
side s = min(width, height) pixels, i.e. s * mm_per_px mm of tray. The model was trained on
squares of side ``region_mm``; the region's scale matches when

    | s * mm_per_px / region_mm - 1 | <= tolerance

(mm_per_px 0 or region_mm 0: unknown, not checked).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trendid_ros.core.session import ImageArray


class RoiError(ValueError):
    """A region that does not lie inside the frame."""


@dataclass(frozen=True)
class Roi:
    """A region of a frame, pixels (module docstring); the default is the whole frame."""

    x: int = 0
    """First column."""
    y: int = 0
    """First row."""
    width: int = 0
    """Columns (0: to the right edge)."""
    height: int = 0
    """Rows (0: to the bottom edge)."""

    def size_in(self, frame_h: int, frame_w: int) -> tuple[int, int]:
        """(rows, columns) of the region in a frame_h x frame_w frame; RoiError if outside."""
        if min(self.x, self.y, self.width, self.height) < 0:
            raise RoiError(f'region {self.text()} has a negative value')
        w = self.width or frame_w - self.x
        h = self.height or frame_h - self.y
        if w < 1 or h < 1 or self.x + w > frame_w or self.y + h > frame_h:
            raise RoiError(f'region {self.text()} is not inside the {frame_w} x {frame_h} frame')
        return h, w

    def text(self) -> str:
        """``x, y, width x height`` (0 sizes shown as ``edge``)."""
        return f'x {self.x}, y {self.y}, {self.width or "edge"} x {self.height or "edge"} px'


def crop(image: ImageArray, roi: Roi) -> ImageArray:
    """The region's pixels of an (H, W) frame; RoiError if it is not inside.

    The frame itself when the region is all of it (the callers pass a frame they just decoded:
    a copy of 640 x 480 pixels costs 0.03 ms a frame), else a copy (a small region does not
    keep the whole frame alive).
    """
    h, w = roi.size_in(*image.shape)
    if (h, w) == image.shape:
        return image
    return np.array(image[roi.y : roi.y + h, roi.x : roi.x + w])


def scale_problem(
    side_px: int, mm_per_px: float, region_mm: float, tolerance: float
) -> str | None:
    """Why a square of side_px pixels at mm_per_px does not match region_mm, or None."""
    if mm_per_px <= 0 or region_mm <= 0:
        return None
    side_mm = side_px * mm_per_px
    if abs(side_mm / region_mm - 1.0) <= tolerance:
        return None
    return (
        f'the region covers {side_mm:.4g} mm ({side_px} px x {mm_per_px:g} mm/px, its shorter '
        f'side), the model was trained on {region_mm:.4g} mm regions (tolerance '
        f'{100 * tolerance:g} %): a region of about {region_mm / mm_per_px:.0f} px matches'
    )
