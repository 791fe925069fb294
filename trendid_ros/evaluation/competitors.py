"""Competitors a practitioner would use instead of the Trend, as prequential adapters.

- ``autotune``: ``no_trend``'s N(mu, sigma^2) times an online gain (`GainFilter`,
  the constant-velocity Kalman filter in one scalar): the plant's "autotuned" density factor;
- ``trend_autotune``: the Trend model at the population Trend (z = prior mean, never
  adapted) times the same gain;
- ``trend_gain`` (a variant of ours): the online Trend times the gain, which learns from the
  Trend's own prequential residuals after the shots (the shots go to the Trend);
- ``rls_affine``: y ~ theta^T x, x = (1, mu), by recursive least squares with forgetting
  lambda on the whitened pairs (x / sigma, y / sigma), theta_0 = (0, 1) with covariance
  s^2 P_0; the noise scale s^2 is the forgetting mean of the squared standardised
  innovations (prior s^2 = 1 with weight 2); predicts N(theta^T x, s^2 (sigma^2 + x^T P x)),
  where P is the whitened RLS matrix times sigma^2;
- ``context_only`` (CAVIA-like): one static z fitted (MAP under the population prior of z,
  `fit_trend` with ``static``) on the last ``window`` labelled grasps, refitted from scratch
  after each grasp: no dynamics, no memory beyond the window; a refit that leaves the
  trained range (`model.bounds`) is refused (the previous fit stays, counted in ``rejected``);
- ``volume_density`` / ``volume_density_sat``: the plant's volume x density (`volume_density`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from trendid_ros.core.metrics import FloatArray
from trendid_ros.core.model import (
    BoundsConfig,
    EstimatorConfig,
    TrendPosterior,
    empty_posterior,
    fit_trend,
)
from trendid_ros.core.model.errors import ModelConfigError, TrendDivergedError
from trendid_ros.core.session import Grasp
from trendid_ros.evaluation.adapters import FeatureCache
from trendid_ros.evaluation.prequential import Adapter, Query


class PopulationTrendAdapter:
    """The Trend model at the population mean z (never adapted); learns nothing."""

    def __init__(self, features: FeatureCache) -> None:
        self._features = features
        self._model = model = features.model
        self._z = model.prior.mean[: model.trend_dim][None]

    def predict(self, query: Query) -> tuple[FloatArray, FloatArray]:
        """N(mu(f, z_pop, a), sigma(f, z_pop, a)^2) at the query's depths."""
        feat = self._features.one(query.image_mm)
        mu, sigma = self._model.predict(feat[None], self._z, query.depths_mm)
        return mu[0], sigma[0]

    def learn(self, grasps: Sequence[Grasp]) -> None:
        """Nothing to learn."""


class GainAdapter:
    """A base adapter's prediction times an online gain (`GainFilter`).

    Each labelled grasp is first predicted by the base (before the base learns it); the gain
    learns from that prediction and the label. With ``learn_shots`` False the first batch
    (the shots) only goes to the base. Grasps are counted in the order learnt, which is
    their query index in both protocols.
    """

    def __init__(
        self, base: Adapter, cfg: GainConfig, time_unit_s: float, learn_shots: bool = True
    ) -> None:
        self._base = base
        self.filter = GainFilter(cfg, time_unit_s)
        """The gain filter."""
        self._learn_shots = learn_shots
        self._seen = 0
        self._last: tuple[int, float, FloatArray, FloatArray] | None = None

    def _base_at(self, query: Query) -> tuple[FloatArray, FloatArray]:
        last = self._last
        if (
            last is not None
            and (last[0], last[1]) == (query.index, query.t_s)
            and len(last[2]) == len(query.depths_mm)
        ):
            return last[2], last[3]
        mu, sigma = self._base.predict(query)
        mu, sigma = np.asarray(mu, np.float64), np.asarray(sigma, np.float64)
        self._last = (query.index, query.t_s, mu, sigma)
        return mu, sigma

    def predict(self, query: Query) -> tuple[FloatArray, FloatArray]:
        """The base's N(mu, sigma^2) through the gain (`GainFilter.predict`)."""
        mu, sigma = self._base_at(query)
        return self.filter.predict(mu, sigma, query.t_s)

    def learn(self, grasps: Sequence[Grasp]) -> None:
        """Update the gain on each grasp's base prediction, then hand the grasps to the base."""
        if not grasps:
            return
        first = self._seen == 0
        if self._learn_shots or not first:
            for j, g in enumerate(grasps):
                q = Query(self._seen + j, g.image_mm, g.t_s, np.array([g.depth_mm]))
                mu, sigma = self._base_at(q)
                self.filter.update(float(mu[0]), float(sigma[0]), g.weight_g, g.t_s)
        self._seen += len(grasps)
        self._base.learn(grasps)


@dataclass(frozen=True)
class RlsConfig:
    """Recursive least squares with forgetting on (1, mu)."""

    forgetting: float = 0.95
    """lambda: weight of a grasp k steps old is lambda^k."""
    p0_offset_g: float = 1.0
    """Prior std of the offset, g (in units of the noise scale)."""
    p0_slope: float = 0.3
    """Prior std of the slope around 1."""

    def __post_init__(self) -> None:
        if not 0.0 < self.forgetting <= 1.0 or self.p0_offset_g <= 0 or self.p0_slope <= 0:
            raise ValueError('rls: need forgetting in (0, 1] and positive prior stds')


class RlsAffineAdapter:
    """``no_trend`` + an affine correction y ~ a + b mu by forgetting RLS (module docstring)."""

    def __init__(self, base: Adapter, cfg: RlsConfig) -> None:
        self._base = base
        self._cfg = cfg
        self.theta = np.array([0.0, 1.0])
        """(a, b) of the correction."""
        self._p = np.diag([cfg.p0_offset_g**2, cfg.p0_slope**2])  # covariance / s^2, grams
        self._s2 = 1.0
        self._n = 2.0

    def predict(self, query: Query) -> tuple[FloatArray, FloatArray]:
        """N(a + b mu, s^2 (sigma^2 + x^T P x)), x = (1, mu)."""
        mu, sigma = (np.asarray(v, np.float64) for v in self._base.predict(query))
        x = np.stack([np.ones_like(mu), mu], axis=-1)
        mean = x @ self.theta
        var = self._s2 * (sigma**2 + np.einsum('ki,ij,kj->k', x, self._p, x))
        return mean, np.sqrt(var)

    def learn(self, grasps: Sequence[Grasp]) -> None:
        """One RLS step per grasp on its base prediction."""
        lam = self._cfg.forgetting
        for j, g in enumerate(grasps):
            q = Query(j, g.image_mm, g.t_s, np.array([g.depth_mm]))
            mu, sigma = (float(np.asarray(v).reshape(-1)[0]) for v in self._base.predict(q))
            x = np.array([1.0, mu])
            p = self._p / lam
            s = sigma * sigma + float(x @ p @ x)
            r = g.weight_g - float(x @ self.theta)
            k = p @ x / s
            self.theta = self.theta + k * r
            self._p = p - np.outer(k, x @ p)
            self._n = lam * self._n + 1.0
            self._s2 += (r * r / s - self._s2) / self._n
        self._base.learn(grasps)


@dataclass(frozen=True)
class ContextConfig:
    """The context-only competitor."""

    window: int = 10
    """Labelled grasps the static z is fitted on (the newest)."""
    max_iters: int = 20
    """LM iterations of each fit."""

    def __post_init__(self) -> None:
        if self.window < 1 or self.max_iters < 1:
            raise ValueError('context_only: need window >= 1 and max_iters >= 1')


class ContextOnlyAdapter:
    """Static z on a sliding window, refitted after every grasp (module docstring)."""

    def __init__(self, features: FeatureCache, cfg: ContextConfig) -> None:
        self._features = features
        self._model = features.model
        self._cfg = cfg
        self._grasps: list[Grasp] = []
        self._post: TrendPosterior = empty_posterior(self._model, static=True)
        self.rejected = 0
        """Labelled grasps whose refit was refused (left the trained range; the previous fit
        stayed)."""

    def predict(self, query: Query) -> tuple[FloatArray, FloatArray]:
        """N(mu, sigma^2) from the window's static posterior (Laplace sigma points)."""
        feat = self._features.one(query.image_mm)
        return self._post.predict(self._model, feat, query.depths_mm, query.t_s)

    def learn(self, grasps: Sequence[Grasp]) -> None:
        """Refit z on the newest ``window`` grasps."""
        if not grasps:
            return
        self._grasps = [*self._grasps, *grasps][-self._cfg.window :]
        w = self._grasps
        try:
            self._post = fit_trend(
                self._model,
                self._features([g.image_mm for g in w]),
                [g.depth_mm for g in w],
                [g.weight_g for g in w],
                [g.t_s for g in w],
                EstimatorConfig(max_iters=self._cfg.max_iters, static=True),
                BoundsConfig(),
            )
        except TrendDivergedError:
            self.rejected += len(grasps)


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
    """Online estimate of the gain of one environment (autotune).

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
