"""`SimCell`: the interactive synthetic SCARA cell (one environment: factory, material, date).

Cycle: ``observe()`` waits the inter-grasp gap (drifting the latent state), lets the feeder
refill the tray when its level is low (within the gap), moves to a random candidate region
and returns its depth image and time; ``grasp(depth_mm)`` grasps there and returns the
weighed result, removing material.
Time gaps are ``cycle_s`` + Exp(``gap_mean_s``), plus with probability ``pause_prob`` a pause
U(``pause_s``). Independent random streams (tray, regions, camera, weight, latent, time)
derive from ``seed``, so times, regions and the latent trajectory do not depend on the
depths chosen: two policies run on the same seed face the same environment.
"""

from __future__ import annotations

import datetime as dt

import numpy as np
import numpy.typing as npt

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.session import FloatArray, ImageArray
from trendid_ros.core.sim.camera import depth_image
from trendid_ros.core.sim.config import Condition, SimConfig
from trendid_ros.core.sim.latent import LatentDrift
from trendid_ros.core.sim.physics import (
    captured_volume,
    footprint_mask,
    grasp_law,
    noise_std_g,
    surface_ref_mm,
    visible_volume,
)
from trendid_ros.core.sim.tray import Tray

START_HOUR_UTC = 8
"""Shift start: the first grasp falls within the hour after this time of the session date."""


class SimCellError(RuntimeError):
    """The cell was driven out of its cycle (grasp without a fresh observation)."""


def date_epoch_s(date: str) -> float:
    """UNIX time of START_HOUR_UTC on an ISO date."""
    d = dt.date.fromisoformat(date)
    t = dt.datetime(d.year, d.month, d.day, START_HOUR_UTC, tzinfo=dt.timezone.utc)
    return t.timestamp()


class SimCell:
    """One simulated environment, driven grasp by grasp (see module docstring)."""

    def __init__(
        self,
        cfg: SimConfig,
        factory: str,
        material: str,
        seed: int,
        condition: int | None = None,
        date: str | None = None,
        prototype: Condition | None = None,
    ) -> None:
        """Build the cell; ``condition`` indexes the material's conditions (None: by seed).

        ``prototype`` replaces the indexed condition's start and rates (a lot of a condition
        outside the material's table, e.g. an unseen one in an evaluation).
        """
        self.cfg = cfg
        self.seed = seed
        self.factory = factory
        self.material = material
        self.date = date or cfg.start_date
        self._spec = cfg.material(material)
        self._gripper = cfg.gripper(factory)
        streams = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(6)]
        self._rng_tray, self._rng_region, self._rng_cam, self._rng_w, rng_lat, self._rng_t = (
            streams
        )
        n_cond = len(self._spec.conditions)
        self.condition = int(rng_lat.integers(n_cond)) if condition is None else condition
        if not 0 <= self.condition < n_cond:
            raise ValueError(f'condition must be 0..{n_cond - 1}, got {condition}')
        self._drift = LatentDrift(cfg, prototype or self._spec.conditions[self.condition], rng_lat)
        self._tray = Tray(cfg, self._spec, self._rng_tray)
        self._mask: npt.NDArray[np.bool_] = footprint_mask(cfg, self._gripper)
        self.t_s = date_epoch_s(self.date) + float(self._rng_t.uniform(0.0, 3600.0))
        """Time of the latest observation, UNIX seconds."""
        self._started = False
        self._window: tuple[slice, slice] | None = None
        self._height: FloatArray = np.zeros((cfg.image_px, cfg.image_px))

    @property
    def calibration(self) -> CellCalibration:
        """The factory's cell calibration (`SimConfig.calibration`)."""
        return self.cfg.calibration(self.factory)

    def latent(self) -> FloatArray:
        """(3,) true latent state now (moisture, packing, particle_mm); evaluation only."""
        return self._drift.state

    def height_mm(self) -> FloatArray:
        """(H, W) true surface height of the last observed region, mm above the floor."""
        return self._height.copy()

    def fill_level(self) -> float:
        """Mean food level of the tray relative to the level after the last (re)fill."""
        return self._tray.level_mm() / self._tray.level0_mm

    def observe(self) -> tuple[ImageArray, float]:
        """Move to the next candidate region: its depth image (mm, NaN invalid) and time (s)."""
        cfg = self.cfg
        if self._started:
            gap = cfg.cycle_s + float(self._rng_t.exponential(cfg.gap_mean_s))
            if self._rng_t.random() < cfg.pause_prob:
                gap += float(self._rng_t.uniform(*cfg.pause_s))
            if self.fill_level() < cfg.refill_level:
                self._tray.refill()
            self._drift.advance(gap)
            self.t_s += gap
        self._started = True
        n = cfg.image_px
        r0 = int(self._rng_region.integers(0, self._tray.shape[0] - n + 1))
        c0 = int(self._rng_region.integers(0, self._tray.shape[1] - n + 1))
        self._window = (slice(r0, r0 + n), slice(c0, c0 + n))
        self._height = self._tray.height(*self._window)
        return depth_image(self._height, cfg, self._rng_cam), self.t_s

    def expected_weight(
        self, depths_mm: npt.ArrayLike, latent: npt.ArrayLike | None = None
    ) -> FloatArray:
        """Physics oracle: E[w] (g) at each depth for the last observed region.

        ``latent`` (3,) replaces the true state now (what-if for evaluation and tests).
        """
        d = np.atleast_1d(np.asarray(depths_mm, dtype=np.float64))
        x = self.latent() if latent is None else np.asarray(latent, dtype=np.float64)
        v = captured_volume(visible_volume(self._height, self._mask, d, self.cfg), self.cfg)
        return grasp_law(x, self._spec, self._gripper).expected_g(v)

    def noise_std(self, depths_mm: npt.ArrayLike) -> FloatArray:
        """Physics oracle: weight noise std (g) at each depth, true latent now."""
        return noise_std_g(self.expected_weight(depths_mm), self.cfg)

    def grasp(self, depth_mm: float) -> float:
        """Grasp at the last observed region with insertion depth_mm; the weight in grams."""
        if self._window is None:
            raise SimCellError('grasp() needs a fresh observe() first (one grasp per image)')
        if not np.isfinite(depth_mm) or depth_mm < 0:
            raise ValueError(f'insertion depth must be finite and >= 0 mm, got {depth_mm}')
        law = grasp_law(self.latent(), self._spec, self._gripper)
        d = np.array([depth_mm], dtype=np.float64)
        volume = float(visible_volume(self._height, self._mask, d, self.cfg)[0])
        mu = float(law.expected_g(captured_volume(np.array([volume]), self.cfg))[0])
        std = float(noise_std_g(np.array([mu]), self.cfg)[0])
        weight = max(0.0, mu + std * float(self._rng_w.standard_normal()))
        if volume > 0:
            frac = min(1.0, weight / (law.density_g_mm3 * volume))
            plane = max(surface_ref_mm(self._height, self.cfg) - depth_mm, 0.0)
            removed = frac * np.maximum(self._height - plane, 0.0)
            self._tray.remove(*self._window, self._mask.astype(np.float64), removed)
        self._window = None
        return weight
