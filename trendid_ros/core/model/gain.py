"""`GainFilter`: an online multiplicative gain on a model's prediction, by a scalar Kalman filter.

The plant habit of "autotuning" a density factor from the scale, made probabilistic. The
weighed result of a grasp whose model predicts N(mu, sigma^2) is modelled as

    y = g (mu + sigma n),   n ~ N(0, 1),

with the gain state G = [g; gdot] following the constant-velocity dynamics of the Trend in one
scalar plus a random walk on g (dt in time units, as `trend`):

    G_i = A(dt) G_{i-1} + w_i,   A(dt) = [[1, dt], [0, 1]],
    Q(dt) = q_v [[dt^3 / 3, dt^2 / 2], [dt^2 / 2, dt]] + q_g [[dt, 0], [0, 0]].

Update (linear in G; the noise variance uses the predicted gain): H = [mu, 0],
R = (g^2 + P_gg) sigma^2, S = H P H^T + R, K = P H^T / S. Prediction for a new grasp:

    mean = g mu,   var = (g^2 + P_gg) sigma^2 + mu^2 P_gg

(exact moments of g (mu + sigma n) for g ~ N(g, P_gg) independent of n): sigma is scaled with
the gain and widened by its variance. The gain is kept above ``min_gain``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trendid_ros.core.model.errors import ModelConfigError
from trendid_ros.core.session import FloatArray


@dataclass(frozen=True)
class GainConfig:
    """Noise of the gain filter (pick on training sessions: `evaluation.tuning`)."""

    q_v: float = 1e-5
    """Velocity noise rate of the gain, per time unit^3 (constant-velocity part of Q)."""
    q_g: float = 1e-3
    """Random-walk noise rate of the gain itself, per time unit."""
    p0: float = 0.1
    """Prior variance of the gain (mean 1): how far a new environment may start from the model."""
    pv0: float = 1e-4
    """Prior variance of the gain's velocity (mean 0), per time unit^2."""
    min_gain: float = 0.05
    """Floor of the gain estimate (a weight cannot be scaled to nothing or below)."""
    max_dt: float = 10.0
    """Longest step of the dynamics, time units (a long pause is not extrapolated further)."""

    def __post_init__(self) -> None:
        values = (self.q_v, self.q_g, self.p0, self.pv0)
        if min(values) < 0 or self.p0 <= 0 or self.min_gain <= 0 or self.max_dt <= 0:
            raise ModelConfigError(
                'gain filter: need q_v, q_g, pv0 >= 0 and p0, min_gain, max_dt > 0'
            )


class GainFilter:
    """Online estimate of the gain of one environment (module docstring)."""

    def __init__(self, cfg: GainConfig, time_unit_s: float) -> None:
        if time_unit_s <= 0:
            raise ModelConfigError(f'gain filter: time unit must be > 0 s, got {time_unit_s}')
        self.cfg = cfg
        self._unit = time_unit_s
        self.mean = np.array([1.0, 0.0])
        """[g, gdot] after the last update."""
        self.cov = np.diag([cfg.p0, cfg.pv0])
        """Its covariance."""
        self.t_s = math.nan
        """Time of the last update, s (NaN before any)."""

    def _at(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """State mean and covariance propagated to time t_s."""
        if math.isnan(self.t_s):
            return self.mean, self.cov
        dt = min(max(t_s - self.t_s, 0.0) / self._unit, self.cfg.max_dt)
        a = np.array([[1.0, dt], [0.0, 1.0]])
        q = self.cfg.q_v * np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
        q[0, 0] += self.cfg.q_g * dt
        return a @ self.mean, a @ self.cov @ a.T + q

    @property
    def gain(self) -> float:
        """The current gain estimate g."""
        return float(self.mean[0])

    def predict(
        self, mu: FloatArray, sigma: FloatArray, t_s: float
    ) -> tuple[FloatArray, FloatArray]:
        """Gained mean and std (K,) at time t_s for the model's mu, sigma (K,)."""
        m, c = self._at(t_s)
        g, p = max(float(m[0]), self.cfg.min_gain), float(c[0, 0])
        mean = g * mu
        var = (g * g + p) * sigma**2 + mu**2 * p
        return mean, np.sqrt(var)

    def update(self, mu: float, sigma: float, y: float, t_s: float) -> None:
        """Take one weighed grasp y whose model prediction was N(mu, sigma^2) at time t_s."""
        m, c = self._at(t_s)
        g = max(float(m[0]), self.cfg.min_gain)
        h = np.array([mu, 0.0])
        r = (g * g + c[0, 0]) * sigma * sigma
        s = float(h @ c @ h) + r
        k = c @ h / s
        m = m + k * (y - g * mu)
        c = c - np.outer(k, h @ c)
        m[0] = max(float(m[0]), self.cfg.min_gain)
        self.mean, self.cov, self.t_s = m, 0.5 * (c + c.T), t_s
