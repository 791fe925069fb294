"""`TrendGainFilter`: the Trend and a gain in one state space, by an iterated EKF.

State X = [z; zdot; l] (2d + 1): the Trend of `trend` and the log of a multiplicative gain
g = e^l, which explains what the training sessions' Trend space does not span (a density
factor beyond it). The weighed result of a grasp at depth a, features f, is

    y = e^l (mu(f, z, a) + sigma(f, z, a) n),   n ~ N(0, 1)     (weight units)

Dynamics over dt time units (the Trend's own, `trend`; l a random walk):

    z += dt zdot,   Q = s^2 q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]] (+) q_l dt

with q = sigma_eps^2 / beta of the trained model and s = ``noise_scale``; after each step the
Trend's step prior L_v enters as a pseudo-observation zdot ~ N(0, s^2 sigma_v^2 / (gamma dt) I).
The first state is the population prior N(m, S_0 / eta) with l ~ N(0, p0_l).

Update by an iterated EKF (``iters`` Gauss-Newton steps of the MAP of one grasp): h(X) = e^l
mu(z), H = [e^l J_mu, 0, e^l mu], R = e^{2l} sigma(z)^2 / alpha, K = P H^T / (H P H^T + R).
This carries the full covariance from grasp to grasp (where the tracker relinearises a window
by LM). Prediction at depths a_k, time t: propagate to t, then

    mean_k = e^l mu_k,   var_k = e^{2l} sigma_k^2 + H_k P H_k^T.

With ``p0_l = q_l = 0`` the gain is fixed at 1: the Trend alone, filtered.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from trendid_ros.core.model.blas import single_threaded
from trendid_ros.core.model.errors import ModelConfigError, ModelInputError
from trendid_ros.core.model.estimation import scaled_loss
from trendid_ros.core.model.grasp_model import GraspModel
from trendid_ros.core.model.head import interp_weights
from trendid_ros.core.session import FloatArray


@dataclass(frozen=True)
class TrendGainConfig:
    """Noise of the joint Trend-gain filter (pick on training sessions)."""

    noise_scale: float = 1.0
    """s: the Trend's process priors (sigma_eps, sigma_v) times this (1: as trained)."""
    q_l: float = 1e-3
    """Random-walk rate of the log gain per time unit (0 with p0_l = 0: no gain)."""
    p0_l: float = 0.01
    """Prior variance of the log gain of a new session."""
    iters: int = 3
    """Iterated-EKF steps per update."""
    max_dt: float = 10.0
    """Longest step of the dynamics, time units."""

    def __post_init__(self) -> None:
        if not self.noise_scale > 0 or self.q_l < 0 or self.p0_l < 0:
            raise ModelConfigError('trend-gain filter: need noise_scale > 0, q_l, p0_l >= 0')
        if self.iters < 1 or not self.max_dt > 0:
            raise ModelConfigError('trend-gain filter: need iters >= 1 and max_dt > 0')


class TrendGainFilter:
    """Online joint estimate of the Trend and the gain of one environment (module docstring)."""

    def __init__(self, model: GraspModel, cfg: TrendGainConfig) -> None:
        d = model.trend_dim
        if d == 0:
            raise ModelInputError('the trend-gain filter needs a model with a Trend (d > 0)')
        self.model, self.cfg, self.d = model, cfg, d
        lc = scaled_loss(model, cfg.noise_scale)
        self._q = lc.process_noise_rate
        self._vel_var = lc.sigma_v**2 / lc.gamma if lc.gamma > 0 else math.inf
        self._alpha = lc.alpha
        self._min_dt = lc.min_dt
        self.mean = np.concatenate([model.prior.mean, [0.0]])
        """[z; zdot; l] after the last update."""
        cov = np.zeros((2 * d + 1, 2 * d + 1))
        cov[: 2 * d, : 2 * d] = model.prior.cov / max(lc.eta, 1e-12)
        cov[-1, -1] = cfg.p0_l
        self.cov = cov
        """Its covariance."""
        self.t_s = math.nan
        """Time of the last update, s (NaN before any)."""

    @property
    def gain(self) -> float:
        """The current gain e^l."""
        return math.exp(float(self.mean[-1]))

    def _propagate(self, t_s: float, steps_prior: bool) -> tuple[FloatArray, FloatArray]:
        m, c = self.mean, self.cov
        if math.isnan(self.t_s):
            return m, c
        d = self.d
        dt = min(max(t_s - self.t_s, 0.0) / self.model.config.time_unit_s, self.cfg.max_dt)
        if steps_prior:
            dt = max(dt, self._min_dt)
        a = np.eye(2 * d + 1)
        a[:d, d : 2 * d] = dt * np.eye(d)
        q = np.zeros_like(c)
        block = np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
        q[: 2 * d, : 2 * d] = self._q * np.kron(block, np.eye(d))
        q[-1, -1] = self.cfg.q_l * dt
        m, c = a @ m, a @ c @ a.T + q
        if steps_prior and math.isfinite(self._vel_var) and dt > 0:
            # L_v as a pseudo-observation zdot = 0 with variance sigma_v^2 / (gamma dt)
            h = np.zeros((d, 2 * d + 1))
            h[:, d : 2 * d] = np.eye(d)
            s = h @ c @ h.T + (self._vel_var / dt) * np.eye(d)
            k = np.linalg.solve(s, h @ c).T
            m = m - k @ (h @ m)
            c = c - k @ h @ c
        return m, 0.5 * (c + c.T)

    def _observe(
        self, feats: FloatArray, weights: FloatArray, x: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Mean h, std (K,) and Jacobian H (K, 2d + 1) of y at x for K (features, depth) rows."""
        d = self.d
        inputs = np.concatenate([feats, np.broadcast_to(x[:d], (len(feats), d))], axis=1)
        mu, sigma, j_mu, _ = self.model.head_arrays.with_jacobian(inputs, weights, d)
        g = math.exp(float(x[-1]))
        jac = np.zeros((len(feats), 2 * d + 1))
        jac[:, :d] = g * j_mu
        jac[:, -1] = g * mu
        return g * mu, g * sigma, jac

    def predict(
        self, feat: npt.ArrayLike, depths_mm: npt.ArrayLike, t_s: float
    ) -> tuple[FloatArray, FloatArray]:
        """mu, sigma (K,) grams for one image's features (Df,) at depths (K,), time t_s."""
        f = np.asarray(feat, dtype=np.float64).reshape(1, -1)
        a = np.asarray(depths_mm, dtype=np.float64).reshape(-1)
        with single_threaded():
            m, c = self._propagate(t_s, steps_prior=False)
            w = interp_weights(a, self.model.config)
            h, s, jac = self._observe(np.repeat(f, len(a), axis=0), w, m)
            var = s * s + np.einsum('ki,ij,kj->k', jac, c, jac)
        scale = self.model.config.weight_scale_g
        return h * scale, np.sqrt(var) * scale

    def update(self, feat: npt.ArrayLike, depth_mm: float, weight_g: float, t_s: float) -> None:
        """Take one weighed grasp (iterated EKF, module docstring)."""
        f = np.asarray(feat, dtype=np.float64).reshape(1, -1)
        y = weight_g / self.model.config.weight_scale_g
        if not (np.isfinite(f).all() and math.isfinite(y) and math.isfinite(t_s)):
            raise ModelInputError('trend-gain filter: non-finite features, weight or time')
        with single_threaded():
            m0, c = self._propagate(t_s, steps_prior=True)
            w = interp_weights(np.array([depth_mm]), self.model.config)
            x = m0
            for _ in range(self.cfg.iters):
                h, s, jac = self._observe(f, w, x)
                r = s[0] ** 2 / self._alpha
                hv = jac[0]
                sv = float(hv @ c @ hv) + r
                k = c @ hv / sv
                x = m0 + k * (y - h[0] - float(hv @ (m0 - x)))
            c = c - np.outer(k, hv @ c)
        if not (np.isfinite(x).all() and np.isfinite(c).all()):
            raise ModelInputError('trend-gain filter: update diverged (state left as it was)')
        self.mean, self.cov, self.t_s = x, 0.5 * (c + c.T), t_s
