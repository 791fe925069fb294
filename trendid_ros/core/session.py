"""Labelled grasp sessions: the data type every layer exchanges.

A session is one environment (factory, material, date) with N temporally ordered labelled
grasps. Images are depth images of the candidate grasp region in millimetres from the camera,
float32, NaN where the sensor gave no reading (the canonical form of REP-118's 16UC1/32FC1).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from trendid_ros.core.calibration import CellCalibration

FloatArray = npt.NDArray[np.float64]
ImageArray = npt.NDArray[np.float32]


@dataclass(frozen=True)
class Grasp:
    """One labelled grasp."""

    image_mm: ImageArray
    """(H, W) depth image seen before the grasp, mm, NaN = invalid."""
    depth_mm: float
    """Executed insertion depth, mm."""
    weight_g: float
    """Weighed result, grams."""
    t_s: float
    """Time of the grasp (the image's header stamp), seconds."""


@dataclass
class Session:
    """N temporally ordered labelled grasps of one environment."""

    name: str
    """Unique session name, e.g. ``f1_onion_2026-03-02``."""
    images_mm: ImageArray
    """(N, H, W) depth images, mm, NaN = invalid."""
    depths_mm: FloatArray
    """(N,) executed insertion depths, mm."""
    weights_g: FloatArray
    """(N,) grasped weights, grams."""
    times_s: FloatArray
    """(N,) grasp times, seconds, non-decreasing."""
    facts: dict[str, str] = field(default_factory=dict)
    """Session facts: factory, material, date, seed, ... (bag metadata ``custom_data``)."""
    latent: FloatArray | None = None
    """(N, L) true latent environment state per grasp; simulated sessions only."""
    expected_g: FloatArray | None = None
    """(N,) physically expected weight at the executed depth; simulated sessions only."""
    calibration: CellCalibration | None = None
    """The cell's camera scale, floor, footprint and depth reference (None: not recorded)."""

    def __post_init__(self) -> None:
        n = len(self.depths_mm)
        for name in ('images_mm', 'weights_g', 'times_s'):
            if len(getattr(self, name)) != n:
                raise ValueError(
                    f'session {self.name}: {name} has {len(getattr(self, name))} '
                    f'entries, depths_mm has {n}'
                )
        if self.images_mm.ndim != 3:
            raise ValueError(
                f'session {self.name}: images_mm must be (N, H, W), '
                f'got shape {self.images_mm.shape}'
            )
        if n > 1 and np.any(np.diff(self.times_s) < 0):
            raise ValueError(f'session {self.name}: times_s go backwards')

    def __len__(self) -> int:
        return len(self.depths_mm)

    def grasp(self, i: int) -> Grasp:
        """The i-th labelled grasp."""
        return Grasp(
            self.images_mm[i],
            float(self.depths_mm[i]),
            float(self.weights_g[i]),
            float(self.times_s[i]),
        )
