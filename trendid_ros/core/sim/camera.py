"""The depth camera above the tray: what a real sensor would report for a region.

Orthographic view from ``camera_height_mm`` above the floor. For surface height H (mm):

    D = q(Z + sigma(Z) eps),  Z = camera_height_mm - H,  sigma(Z) = depth_noise_mm (Z / 400)^2

with q rounding to ``depth_quantum_mm`` (1 mm = the 16UC1 encoding). A pixel is invalid (NaN)
with probability ``invalid_fraction``, and with probability ``invalid_slope_prob`` where the
surface slope |grad H| exceeds ``invalid_slope`` (shadowed edges).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from trendid_ros.core.session import FloatArray, ImageArray


class DepthCamera(Protocol):
    """The camera settings the noise model reads (`SimConfig` and the MuJoCo world's camera)."""

    @property
    def camera_height_mm(self) -> float:
        """Camera to floor, mm."""

    @property
    def depth_noise_mm(self) -> float:
        """Depth noise std at 400 mm, mm."""

    @property
    def depth_quantum_mm(self) -> float:
        """Depth quantisation step, mm (0: none)."""

    @property
    def mm_per_px(self) -> float:
        """Pixel size at the tray, mm."""

    @property
    def invalid_slope(self) -> float:
        """Slope above which a pixel may be shadowed."""

    @property
    def invalid_fraction(self) -> float:
        """Random dropout probability."""

    @property
    def invalid_slope_prob(self) -> float:
        """Dropout probability at steep slopes."""


def depth_image(height_mm: FloatArray, cfg: DepthCamera, rng: np.random.Generator) -> ImageArray:
    """Camera image (H, W) float32 mm of a height window (module docstring model)."""
    z = cfg.camera_height_mm - height_mm
    d = z + cfg.depth_noise_mm * (z / 400.0) ** 2 * rng.standard_normal(z.shape)
    if cfg.depth_quantum_mm > 0:
        d = np.round(d / cfg.depth_quantum_mm) * cfg.depth_quantum_mm
    gy, gx = np.gradient(height_mm, cfg.mm_per_px)
    steep = np.hypot(gx, gy) > cfg.invalid_slope
    u = rng.random(z.shape)
    invalid = (u < cfg.invalid_fraction) | (steep & (u < cfg.invalid_slope_prob))
    d[invalid] = np.nan
    return d.astype(np.float32)
