"""The Trend's trained range: a posterior outside it is refused, never predicted from.

G was trained on the training sessions' Trend trajectories only (`GraspModel.sessions`); far
outside them its output means nothing, and the Laplace sigma points of a posterior that is
wide there evaluate it exactly where it means nothing (an estimator with no curvature on the
newest velocity: z sd ~ 100 at the query against a trained range of +-2, predictions of
10^5 g). With lo, hi (d,) the extremes of the trained z, the span u = max_j (hi_j - lo_j)
(one unit for every coordinate: a coordinate the training barely moved along is no reason
to refuse a step along it) and the margin m, a posterior is in range when every state
Z_i = [z_i; zdot_i] of it has

    lo - m u <= z_i,  z_i + H zdot_i <= hi + m u                           (the mean)
    lambda_max(C_z,i(h)) <= c * lambda_max(S_z(h))                          (the covariance)

The velocity is held by where it takes z in H = ``velocity_horizon`` time units (its own
trained range is narrow, the training smooths it: online estimates of a well trained model
leave it by a span while moving z by a hundredth of one). C_z,i(h) is the z block of the
state's covariance extrapolated h time units ahead, A(h) C_i A(h)^T + Q(h) (`estimation`;
h = ``horizon``, so a velocity known to no better than +-100 cannot hide behind a small z
covariance at the grasp itself), S_z(h) the same of the population prior of a new session's
first state S_0 / eta (with the posterior's own process noise) and c = ``cov_factor``: no
direction may be much more uncertain than the population's widest one (the prior's narrow
directions do not bound the posterior: sessions drift along them). A posterior is never wider
than its prior unless its process noise outgrows the data, so c = 25 (a z sd of 5 times the
population's) separates by orders of magnitude an estimator that lost its curvature (Laplace
covariance ~ 1 / ridge) from one whose velocity merely random-walks. Without trained
trajectories (a model saved without them) only the covariance is checked.

Measured (online tracker, every update, `TrendBounds.excess`): the paper's model trained on
split 0 of `trendid evaluate` stays within 0.13 u beyond the range on simulator seed 3's 20
sessions (the shipped model within 0.31 u, window 6), and at variance ratios of at most 0.49
on the evaluation's 20 sessions after 5 shots; there the ablations ``no_zeta`` reach 1.05,
``no_gamma`` 6.6 (nothing holds its velocity: its variance grows along the session),
``no_beta`` and ``per_sample_ids`` 10^5 to 10^9 from the shots on. The test suite's 4-session
model leaves the range by up to 2.8 u on ordinary unseen cells (a narrow trained range),
hence the margin m = 3.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from trendid_ros.core.model.errors import ModelConfigError, TrendDivergedError
from trendid_ros.core.model.grasp_model import GraspModel
from trendid_ros.core.session import FloatArray

if TYPE_CHECKING:
    from trendid_ros.core.model.estimation import TrendPosterior

RELATIVE_SLACK = 1e-6
"""Rounding allowed on the covariance bound (a posterior equal to its prior passes)."""


def _ahead(covs: FloatArray, h: float) -> FloatArray:
    """(n, d, d) z blocks of (n, 2d, 2d) state covariances h time units ahead, A C A^T.

    Q(h) adds q h^3 / 3 to the z block's diagonal, so to every eigenvalue: added by the caller.
    """
    d = covs.shape[-1] // 2
    zz, zv, vv = covs[:, :d, :d], covs[:, :d, d:], covs[:, d:, d:]
    out: FloatArray = zz + h * (zv + zv.transpose(0, 2, 1)) + h * h * vv
    return out


def _lambda_max(m: FloatArray) -> FloatArray:
    """(n,) largest eigenvalue of (n, d, d) symmetric matrices (closed form for d <= 2)."""
    d = m.shape[-1]
    if d == 1:
        out: FloatArray = m[:, 0, 0]
        return out
    if d == 2:
        a, b, c = m[:, 0, 0], 0.5 * (m[:, 0, 1] + m[:, 1, 0]), m[:, 1, 1]
        out = 0.5 * (a + c) + np.sqrt(0.25 * (a - c) ** 2 + b * b)
        return out
    out = np.asarray(np.linalg.eigvalsh(0.5 * (m + m.transpose(0, 2, 1)))[:, -1], np.float64)
    return out


class TrendOutOfRangeError(TrendDivergedError):
    """A Trend fit whose posterior leaves the trained range (module formulas); rolled back."""


@dataclass(frozen=True)
class BoundsConfig:
    """How far a posterior may leave the trained range (module formulas)."""

    margin: float = 3.0
    """m: allowed excess of z beyond the trained extremes, in trained spans u."""
    velocity_horizon: float = 10.0
    """H: zdot must not carry z out of range within this many time units."""
    cov_factor: float = 25.0
    """c: largest z variance allowed, times the population prior's largest z variance."""
    horizon: float = 1.0
    """h: the covariance is checked this many time units after each state."""

    def __post_init__(self) -> None:
        values = (self.margin, self.velocity_horizon, self.horizon)
        if not (min(values) >= 0 and self.cov_factor > 0):
            raise ModelConfigError(
                'trend bounds: need margin, velocity_horizon, horizon >= 0 and cov_factor > 0'
            )


@dataclass(frozen=True)
class Excess:
    """How far a posterior goes: its worst state against `TrendBounds` (module formulas)."""

    mean_spans: float
    """Largest excess of z_i or z_i + H zdot_i beyond the trained extremes, in spans u
    (negative: inside them; -inf without trained trajectories)."""
    mean_at: tuple[int, int]
    """(grasp, coordinate) of that excess."""
    var_ratio: float
    """Largest lambda_max(C_z,i(h)) / lambda_max(S_z(h))."""
    var_at: int
    """Grasp of that ratio."""


@dataclass(frozen=True)
class TrendBounds:
    """The trained range of one model (`BoundsConfig` applied to it)."""

    low: FloatArray | None
    """(d,) lowest trained z (None: the model has no trained trajectories)."""
    high: FloatArray | None
    """(d,) highest trained z."""
    span: float
    """u: the largest trained span of a z coordinate."""
    prior_var: float
    """lambda_max of the z block of S_0 / eta (the population prior of a new session's first
    state) h time units ahead, without process noise."""
    cfg: BoundsConfig
    """The margins."""

    @staticmethod
    def of(model: GraspModel, cfg: BoundsConfig) -> TrendBounds:
        """The bounds of a Trend model (trend_dim > 0)."""
        d = model.trend_dim
        if d == 0:
            raise ModelConfigError('trend bounds need a model with a Trend (trend_dim > 0)')
        eta = max(model.config.trend_loss.eta, 1e-12)
        prior = np.asarray(model.prior.cov, dtype=np.float64)[None] / eta
        prior_var = float(_lambda_max(_ahead(prior, cfg.horizon))[0])
        states = [np.asarray(s.states, dtype=np.float64) for s in model.sessions]
        states = [s[:, :d] for s in states if s.ndim == 2 and s.shape[1] == 2 * d and len(s)]
        if not states:
            return TrendBounds(None, None, 0.0, prior_var, cfg)
        z = np.concatenate(states)
        low, high = z.min(axis=0), z.max(axis=0)
        span = max(float((high - low).max()), 1e-9)
        return TrendBounds(low, high, span, prior_var, cfg)

    def excess(self, post: TrendPosterior) -> Excess:
        """The posterior's worst mean excess and variance ratio (module formulas)."""
        states, covs = np.asarray(post.states), np.asarray(post.covs)
        mean, mean_at = -np.inf, (0, 0)
        if post.n_grasps == 0:
            return Excess(mean, mean_at, 0.0, 0)
        d = states.shape[1] // 2
        if self.low is not None and self.high is not None:
            z = states[:, :d]
            ahead = z + self.cfg.velocity_horizon * states[:, d:]
            out = np.maximum.reduce(
                [self.low - z, z - self.high, self.low - ahead, ahead - self.high]
            )
            i, j = np.unravel_index(int(np.argmax(out)), out.shape)
            mean, mean_at = float(out[i, j]) / self.span, (int(i), int(j))
        h = self.cfg.horizon
        noise = post.process_noise_rate * h**3 / 3.0
        var = _lambda_max(_ahead(covs, h))
        worst = int(np.argmax(var))
        return Excess(mean, mean_at, (float(var[worst]) + noise) / (self.prior_var + noise), worst)

    def violation(self, post: TrendPosterior) -> str | None:
        """Why the posterior leaves the range (its worst state), or None if it stays in it."""
        e = self.excess(post)
        cfg = self.cfg
        if e.mean_spans > cfg.margin:
            i, j = e.mean_at
            return (
                f'z[{j}] (or where its velocity takes it in {cfg.velocity_horizon:g} time units) '
                f'at grasp {i} is {e.mean_spans:.3g} trained spans beyond the trained range '
                f'(margin {cfg.margin:g})'
            )
        if not e.var_ratio <= cfg.cov_factor * (1.0 + RELATIVE_SLACK):
            return (
                f'z variance at grasp {e.var_at} ({cfg.horizon:g} time units ahead) is '
                f"{e.var_ratio:.4g} x the population prior's widest (cov_factor "
                f'{cfg.cov_factor:g})'
            )
        return None

    def check(
        self, post: TrendPosterior, what: str = 'Trend fit', outcome: str = 'refused'
    ) -> None:
        """TrendOutOfRangeError if the posterior leaves the range (`violation`)."""
        why = self.violation(post)
        if why is not None:
            raise TrendOutOfRangeError(f'{what} left the trained range: {why}; {outcome}')
