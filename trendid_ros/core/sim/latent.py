"""Latent drift: moisture, packing and particle size change smoothly within a session.

A session starts at x0 = c.start + N(0, diag(start_jitter^2)) for its condition c and drifts
with velocity v(t) = r + u(t), r = c.rate * (1 + rate_jitter * N(0, 1)) per dimension (mean
drying, compaction, breakage) and u an Ornstein-Uhlenbeck wiggle of correlation time tau and
stationary std s = wiggle_rel * |r| + wiggle_floor:

    u(t + h) = u(t) exp(-h / tau) + s sqrt(1 - exp(-2 h / tau)) N(0, 1)
    x(t + h) = clip(x(t) + (r + u(t + h)) h, LATENT_LOW, LATENT_HIGH)

integrated in steps h <= 30 s. The position is smooth and its velocity wanders: a linear
trend with a slow wiggle, not an exact constant velocity.
"""

from __future__ import annotations

import numpy as np

from trendid_ros.core.session import FloatArray
from trendid_ros.core.sim.config import LATENT_HIGH, LATENT_LOW, Condition, SimConfig

STEP_S = 30.0
"""Largest integration step, s."""


class LatentDrift:
    """The true latent state of one session as it drifts in time."""

    def __init__(self, cfg: SimConfig, condition: Condition, rng: np.random.Generator) -> None:
        self._rng = rng
        self._tau = cfg.wiggle_tau_s
        self._low = np.asarray(LATENT_LOW)
        self._high = np.asarray(LATENT_HIGH)
        x0 = np.asarray(condition.start) + rng.standard_normal(3) * np.asarray(cfg.start_jitter)
        self._x: FloatArray = np.clip(x0, self._low, self._high)
        rate = np.asarray(condition.rate_per_h) * (1.0 + cfg.rate_jitter * rng.standard_normal(3))
        self._rate: FloatArray = rate / 3600.0
        wiggle = cfg.wiggle_rel * np.abs(rate) + np.asarray(cfg.wiggle_floor_per_h)
        self._wiggle: FloatArray = wiggle / 3600.0
        self._u: FloatArray = self._wiggle * rng.standard_normal(3)

    @property
    def state(self) -> FloatArray:
        """(3,) current latent state (moisture, packing, particle_mm)."""
        return self._x.copy()

    def advance(self, dt_s: float) -> None:
        """Drift the state forward by dt_s seconds (module docstring equations)."""
        n = int(np.ceil(max(dt_s, 0.0) / STEP_S))
        for _ in range(n):
            h = dt_s / n
            a = np.exp(-h / self._tau)
            self._u = self._u * a + self._wiggle * np.sqrt(
                1.0 - a * a
            ) * self._rng.standard_normal(3)
            self._x = np.clip(self._x + (self._rate + self._u) * h, self._low, self._high)
