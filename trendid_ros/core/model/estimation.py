"""Trend estimation at test time: F and G frozen, only the Trend state of one session moves.

Unknowns theta = [z_0; zdot_0; eps_1; ...; eps_{n-1}] ((n + 1) x d) of n labelled grasps in
time order. The states are linear in theta, z = T_z theta and zdot = T_v theta (trend.rollout),
and the MAP estimate minimises (config.TrendLossConfig, L = twice the negative log posterior)

    L(theta) = alpha L_obs + beta L_eps + gamma L_v + zeta L_p + (Z_0 - m)^T P (Z_0 - m)

where N(m, P^-1) is the prior of the first state: the training population's start states
with P = eta S_0^-1 for a new session, or the marginal of an earlier posterior when a
tracker's window slides. Minimised by Levenberg-Marquardt on the Gauss-Newton/Fisher matrix

    H = T_z^T blockdiag_i(2 alpha (J_mu J_mu^T + 2 J_sigma J_sigma^T) / sigma_i^2) T_z
        + (exact Hessians of the quadratic priors) + zeta T_v^T (J_u^T J_u) T_v

(J = d(mu_i, sigma_i)/dz_i from G's float64 twin `head.HeadArrays`; u = zdot / |zdot|_c
for the Gauss-Newton form 1 - cos = |u_k - u_{k-1}|^2 / 2 of L_p); a step
(H + lambda diag H) delta = -grad is kept only if L decreases; lambda follows the gain ratio
rho = (actual decrease) / (decrease the model predicts): / 3 above 0.75, x 2 below 0.25.
A cold start (`TrendProblem.fit`) first picks z_0 from a grid over the prior and the training
sessions' start states, then solves without L_p before solving with it (1 - cos has barriers:
a velocity cannot turn around without passing through 0); a warm start (the tracker) solves
directly.

Laplace approximation: theta ~ N(theta*, 2 H^-1), so each state Z_i = T_i theta has covariance
C_i = 2 T_i H^-1 T_i^T. Predicting at time t from the latest grasp j at or before t
(tau = (t - t_j) / time_unit_s):

    Z ~ N(A(tau) Z_j, A(tau) C_j A(tau)^T + Q(tau))                       (trend.py)

and the predictive weight distribution is moment-matched over the 2d sigma points
z_k = m_z +- sqrt(d) (columns of C_z^(1/2)):

    mean = (1/2d) sum_k mu(z_k),   var = (1/2d) sum_k [sigma(z_k)^2 + (mu(z_k) - mean)^2]

which carries the Trend's own uncertainty into sigma (and keeps mean non-decreasing in depth).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from trendid_ros.core.model.blas import single_threaded
from trendid_ros.core.model.bounds import BoundsConfig, TrendBounds
from trendid_ros.core.model.config import TrendLossConfig
from trendid_ros.core.model.errors import ModelConfigError, ModelInputError, TrendDivergedError
from trendid_ros.core.model.grasp_model import GraspModel, readonly
from trendid_ros.core.model.head import interp_weights
from trendid_ros.core.session import FloatArray

LOG_2PI = float(np.log(2.0 * np.pi))


@dataclass(frozen=True)
class EstimatorConfig:
    """Options of the Levenberg-Marquardt Trend fit."""

    max_iters: int = 40
    """Largest number of LM iterations (each one pass of G with its Jacobian in z)."""
    abs_tol: float = 0.01
    """Stop when the Gauss-Newton model predicts L to fall by less than this (L is twice the
    negative log posterior: 0.005 nats)."""
    damping: float = 1e-3
    """Initial LM damping lambda (x3 down after a good step, x4 up after a bad one)."""
    ridge: float = 1e-8
    """Added to H's diagonal so that H^-1 exists even with zero prior weights."""
    static: bool = False
    """Fit one constant z per session (zdot = 0, no eps): the static-Trend baseline."""

    def __post_init__(self) -> None:
        if self.max_iters < 0 or self.abs_tol < 0 or self.damping <= 0 or self.ridge <= 0:
            raise ModelConfigError('need max_iters, abs_tol >= 0 and damping, ridge > 0')


@dataclass(frozen=True)
class TrendPosterior:
    """Immutable Laplace posterior of a session's Trend states (safe to share between threads).

    Its arrays are read-only copies; nothing refers back to the tracker that made it.
    """

    times_s: FloatArray
    """(n,) times of the labelled grasps it was fitted to, s."""
    states: FloatArray
    """(n, 2d) MAP states Z_i = [z_i; zdot_i] at those grasps."""
    covs: FloatArray
    """(n, 2d, 2d) Laplace covariances of the states."""
    prior_mean: FloatArray
    """(2d,) prior mean of the first state (what predicts before any grasp)."""
    prior_cov: FloatArray
    """(2d, 2d) prior covariance of the first state."""
    process_noise_rate: float
    """q: velocity noise variance per time unit for extrapolation (0 for a static fit)."""
    time_unit_s: float
    """Time unit of the dynamics, s."""
    loss: float
    """L at the optimum (twice the negative log posterior, weight units)."""
    iterations: int
    """LM iterations the last fit used."""

    @property
    def n_grasps(self) -> int:
        """Number of labelled grasps in the posterior."""
        return len(self.times_s)

    @property
    def Z(self) -> FloatArray:  # noqa: N802 (the paper's symbol)
        """(2d,) newest state [z; zdot] (the prior mean before any grasp)."""
        return self.states[-1] if self.n_grasps else self.prior_mean

    @property
    def cov(self) -> FloatArray:
        """(2d, 2d) covariance of the newest state."""
        return self.covs[-1] if self.n_grasps else self.prior_cov

    @property
    def t_s(self) -> float:
        """Time of the newest grasp, s (NaN before any grasp)."""
        return float(self.times_s[-1]) if self.n_grasps else float('nan')

    def state_at(self, t_s: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Predicted state mean (B, 2d) and covariance (B, 2d, 2d) at times t_s (B,).

        From the latest grasp at or before t (hindsight for earlier times), else the prior.
        """
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        k = self.prior_mean.shape[0]
        d = k // 2
        if self.n_grasps == 0:
            return (
                np.broadcast_to(self.prior_mean, (len(t), k)),
                np.broadcast_to(self.prior_cov, (len(t), k, k)),
            )
        j = np.searchsorted(self.times_s, t, side='right') - 1
        before = j < 0
        j = np.maximum(j, 0)
        tau = np.where(before, 0.0, np.maximum(t - self.times_s[j], 0.0) / self.time_unit_s)
        a = np.broadcast_to(np.eye(k), (len(t), k, k)).copy()
        a[:, :d, d:] = tau[:, None, None] * np.eye(d)
        q = self.process_noise_rate
        block = np.stack([tau**3 / 3.0, tau**2 / 2.0, tau**2 / 2.0, tau], axis=-1).reshape(
            -1, 2, 2
        )
        noise = q * np.einsum('bij,pq->bipjq', block, np.eye(d)).reshape(len(t), k, k)
        mean = np.einsum('bij,bj->bi', a, self.states[j])
        cov = a @ self.covs[j] @ a.transpose(0, 2, 1) + noise
        mean = np.where(before[:, None], self.prior_mean, mean)
        cov = np.where(before[:, None, None], self.prior_cov, cov)
        return mean, cov

    def predict(
        self, model: GraspModel, feat: npt.ArrayLike, depths_mm: npt.ArrayLike, t_s: float
    ) -> tuple[FloatArray, FloatArray]:
        """mu, sigma (K,) grams for one image's features (Df,) at time t_s (module docstring)."""
        f = np.asarray(feat, dtype=np.float32)
        if f.ndim != 1:
            raise ModelInputError(f'feat must be (Df,), got shape {f.shape}')
        mu, sigma = self.predict_batch(model, f[None], depths_mm, np.array([t_s]))
        return mu[0], sigma[0]

    def predict_batch(
        self,
        model: GraspModel,
        feats: npt.ArrayLike,
        depths_mm: npt.ArrayLike,
        times_s: npt.ArrayLike,
    ) -> tuple[FloatArray, FloatArray]:
        """mu, sigma (B, K) grams for features (B, Df), depths (K,) or (B, K), times (B,)."""
        f = np.asarray(feats, dtype=np.float64)
        t = np.asarray(times_s, dtype=np.float64).reshape(-1)
        a = np.asarray(depths_mm, dtype=np.float64)
        b, d = len(f), model.trend_dim
        if (
            f.ndim != 2
            or f.shape[1] != model.feature_dim
            or len(t) != b
            or a.ndim not in (1, 2)
            or (a.ndim == 2 and len(a) != b)
        ):
            raise ModelInputError(
                f'predict_batch: features {f.shape} (Df = {model.feature_dim}), {len(t)} times, '
                f'depths {a.shape}'
            )
        if 2 * d != self.prior_mean.shape[0]:
            raise ModelInputError(f'posterior of dimension {self.prior_mean.shape[0]} for d={d}')
        with single_threaded():
            return self._predict(model, f, a, t)

    def _predict(
        self, model: GraspModel, f: FloatArray, a: FloatArray, t: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        b, d = len(f), model.trend_dim
        w = interp_weights(a, model.config)
        w = np.broadcast_to(w, (b, *w.shape[-2:]))  # (B, K, n)
        if d == 0:
            mu_k, sigma_k = model.head_arrays.curves(f)
            mu = np.einsum('bkn,bn->bk', w, mu_k)
            sigma = np.einsum('bkn,bn->bk', w, sigma_k)
        else:
            mean, cov = self.state_at(t)
            lam, vec = np.linalg.eigh(cov[:, :d, :d])
            root = vec * np.sqrt(np.maximum(lam, 0.0) * d)[:, None, :]  # columns sqrt(d) C^1/2
            offsets = np.concatenate([root, -root], axis=2).transpose(0, 2, 1)  # (B, 2d, d)
            points = (mean[:, None, :d] + offsets).reshape(b * 2 * d, d)
            inputs = np.concatenate([np.repeat(f, 2 * d, axis=0), points], axis=1)
            mu_k, sigma_k = model.head_arrays.curves(inputs)
            mu_p = np.einsum('bkn,bsn->bsk', w, mu_k.reshape(b, 2 * d, -1))
            var_p = np.einsum('bkn,bsn->bsk', w, sigma_k.reshape(b, 2 * d, -1)) ** 2
            mu = mu_p.mean(axis=1)
            sigma = np.sqrt((var_p + (mu_p - mu[:, None]) ** 2).mean(axis=1))
        scale = model.config.weight_scale_g
        return mu * scale, sigma * scale


@dataclass(frozen=True)
class Labelled:
    """A window of labelled grasps of one session, in time order (read-only arrays)."""

    feats: FloatArray
    """(n, Df) features."""
    depths_mm: FloatArray
    """(n,) executed depths, mm."""
    y: FloatArray
    """(n,) weights in weight units."""
    times_s: FloatArray
    """(n,) grasp times, s."""

    @staticmethod
    def of(
        model: GraspModel,
        feats: npt.ArrayLike,
        depths_mm: npt.ArrayLike,
        weights_g: npt.ArrayLike,
        times_s: npt.ArrayLike,
    ) -> Labelled:
        """Validated labelled grasps (ModelInputError on bad shapes or values)."""
        f = np.asarray(feats, dtype=np.float64)
        a = np.asarray(depths_mm, dtype=np.float64).reshape(-1)
        w = np.asarray(weights_g, dtype=np.float64).reshape(-1)
        t = np.asarray(times_s, dtype=np.float64).reshape(-1)
        n = len(a)
        if f.shape != (n, model.feature_dim) or len(w) != n or len(t) != n:
            raise ModelInputError(
                f'labelled grasps: feats {f.shape}, {n} depths, {len(w)} weights, '
                f'{len(t)} times (feature dim {model.feature_dim})'
            )
        if not (np.isfinite(f).all() and np.isfinite(a).all() and np.isfinite(w).all()):
            raise ModelInputError('labelled grasps hold non-finite features, depths or weights')
        if not np.isfinite(t).all() or np.any(np.diff(t) < 0):
            raise ModelInputError('labelled grasp times must be finite and non-decreasing')
        return Labelled(
            readonly(f), readonly(a), readonly(w / model.config.weight_scale_g), readonly(t)
        )

    def __len__(self) -> int:
        return len(self.times_s)


class TrendProblem:
    """The MAP problem of one window (module docstring), with its linear maps T_z, T_v.

    theta is an (r, d) matrix: rows z_0, zdot_0, eps_1..eps_{n-1} (r = n + 1), or the single
    row z_0 of a static fit; gradients and H use its row-major order (row a, dim p).
    """

    def __init__(
        self,
        model: GraspModel,
        data: Labelled,
        prior_mean: FloatArray,
        prior_precision: FloatArray,
        static: bool = False,
        noise_scale: float = 1.0,
    ) -> None:
        if len(data) < 1:
            raise ModelInputError('a Trend fit needs at least one labelled grasp')
        self.model, self.data, self.static = model, data, static
        self.lc = lc = scaled_loss(model, noise_scale)
        self.zeta = lc.zeta
        """Weight of L_p in use (0 during the first phase of `fit`)."""
        self.d = d = model.trend_dim
        self.head = model.head_arrays
        n = len(data)
        tau = (data.times_s - data.times_s[0]) / model.config.time_unit_s
        dt = np.maximum(np.diff(tau), lc.min_dt)
        if static:
            tz, tv, quad = np.ones((n, 1)), np.zeros((n, 1)), np.zeros((1, 1))
        else:
            tv = np.zeros((n, n + 1))
            tv[:, 1] = 1.0
            tv[:, 2:] = np.tril(np.ones((n, n - 1)), -1)
            tz = np.cumsum(np.vstack([np.zeros((1, n + 1)), dt[:, None] * tv[:-1]]), axis=0)
            tz[:, 0] = 1.0
            eps_prec = np.concatenate([np.zeros(2), lc.beta / (lc.sigma_eps**2 * dt)])
            vel_w = (lc.gamma / lc.sigma_v**2) * dt  # gamma |z_k - z_(k-1)|^2 / (s^2 dt)
            quad = np.diag(eps_prec) + tv[:-1].T @ (vel_w[:, None] * tv[:-1])
        self.tz, self.tv, self.quad = tz, tv, quad  # L_eps + L_v = sum_p theta_p^T quad theta_p
        self.rows = r = tz.shape[1]
        self.p = r * d
        self.eye_d = np.eye(d)
        ts = np.stack([tz, tv], axis=1)  # (n, 2, r)
        # T_i = d Z_i / d vec(theta), (n, 2d, p)
        self.t_all = (ts[:, :, None, :, None] * self.eye_d[None, None, :, None, :]).reshape(
            n, 2 * d, self.p
        )
        self.prior_mean = np.array(prior_mean, dtype=np.float64)
        self.prior_prec = np.array(prior_precision, dtype=np.float64)
        self.prior_cov = np.linalg.inv(self.prior_prec)
        if static:  # the marginal prior of z; zdot is 0
            self.prior_mean[d:] = 0.0
            self.prior_cov[d:], self.prior_cov[:, d:] = 0.0, 0.0
            self.prior_prec = np.zeros_like(self.prior_prec)
            self.prior_prec[:d, :d] = np.linalg.inv(self.prior_cov[:d, :d])
        t0 = self.t_all[0]
        self.hess_fixed = 2.0 * np.kron(quad, self.eye_d) + 2.0 * t0.T @ self.prior_prec @ t0
        self.interp = interp_weights(data.depths_mm, model.config)  # (n, knots)

    def initial(self) -> FloatArray:
        """The start theta (r, d): the prior mean, no process noise."""
        theta = np.zeros((self.rows, self.d))
        theta[0] = self.prior_mean[: self.d]
        if not self.static:
            theta[1] = self.prior_mean[self.d :]
        return theta

    def _cos_terms(self, theta: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Velocities v (n, d), their safe norms (n,) and cosines of neighbours (n - 1,)."""
        v = self.tv @ theta
        norm = np.sqrt((v * v).sum(-1) + self.lc.cos_eps**2)
        cos = (v[1:] * v[:-1]).sum(-1) / (norm[1:] * norm[:-1])
        return v, norm, cos

    def derivatives(self, theta: FloatArray) -> tuple[float, FloatArray, FloatArray]:
        """L, gradient (p,) and Gauss-Newton matrix H (p, p) at theta (r, d)."""
        lc, n, d = self.lc, len(self.data), self.d
        inputs = np.concatenate([self.data.feats, self.tz @ theta], axis=1)
        mu, sigma, j_mu, j_s = self.head.with_jacobian(inputs, self.interp, d)
        r = (self.data.y - mu) / sigma
        e0 = self.t_all[0] @ theta.reshape(-1) - self.prior_mean
        quad_theta = self.quad @ theta
        loss = (
            lc.alpha * float((r * r + 2.0 * np.log(sigma) + LOG_2PI).sum())
            + float((theta * quad_theta).sum())
            + float(e0 @ self.prior_prec @ e0)
        )
        g_z = (2.0 * lc.alpha / sigma)[:, None] * (-r[:, None] * j_mu + (1 - r * r)[:, None] * j_s)
        grad = (self.tz.T @ g_z + 2.0 * quad_theta).reshape(-1)
        grad += 2.0 * self.t_all[0].T @ (self.prior_prec @ e0)
        # Fisher of L_obs = A^T A, rows sqrt(2 alpha) / sigma_i J_mu_i^T T_z,i and
        # 2 sqrt(alpha) / sigma_i J_sigma_i^T T_z,i
        w = (lc.alpha**0.5 / sigma)[:, None, None] * self.tz[:, :, None]
        rows = np.concatenate([2.0**0.5 * w * j_mu[:, None, :], 2.0 * w * j_s[:, None, :]])
        rows = rows.reshape(2 * n, self.p)
        hess = rows.T @ rows + self.hess_fixed
        if n > 1 and self.zeta > 0 and not self.static:
            v, norm, cos = self._cos_terms(theta)
            loss += self.zeta * float((1.0 - cos).sum())
            g_v, jac = self._persistence(v, norm, cos)
            grad += (self.tv.T @ g_v).reshape(-1)
            hess += self.zeta * jac.T @ jac
        return loss, grad, hess

    def _persistence(
        self, v: FloatArray, norm: FloatArray, cos: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Gradient of zeta L_p in zdot (n, d) and the Jacobian ((n - 1) d, p) of u_k - u_{k-1}.

        d(1 - cos)/d v_k = -(v_{k-1} / (n_k n_{k-1}) - cos v_k / n_k^2) (and symmetrically),
        u = v / n with du/dv = (I - u u^T) / n.
        """
        zeta, d = self.zeta, self.d
        nk, np_ = norm[1:, None], norm[:-1, None]
        vk, vp = v[1:], v[:-1]
        g = np.zeros_like(v)
        g[1:] -= zeta * (vp / (nk * np_) - cos[:, None] * vk / nk**2)
        g[:-1] -= zeta * (vk / (nk * np_) - cos[:, None] * vp / np_**2)
        u = v / norm[:, None]
        du = (self.eye_d - u[:, :, None] * u[:, None, :]) / norm[:, None, None]  # (n, d, d)
        blocks = du[:, :, None, :] * self.tv[:, None, :, None]  # d u_k / d theta (n, d, r, d)
        return g, (blocks[1:] - blocks[:-1]).reshape((len(v) - 1) * d, self.p)

    def solve(
        self, theta: FloatArray, cfg: EstimatorConfig, damping: float | None = None
    ) -> tuple[FloatArray, FloatArray, float, int, float]:
        """LM from theta (r, d): (theta*, H at theta*, L(theta*), iterations, last damping).

        Stops when the Gauss-Newton model predicts a decrease below abs_tol, after max_iters,
        or when the damping saturates.
        """
        loss, grad, hess = self.derivatives(theta)
        lam = cfg.damping if damping is None else damping
        ridge = cfg.ridge * np.eye(self.p)
        it = 0
        while it < cfg.max_iters:
            damp = hess + lam * np.diag(np.diagonal(hess)) + ridge
            step = np.linalg.solve(damp, -grad)
            predicted = -(grad @ step + 0.5 * step @ hess @ step)
            if predicted < cfg.abs_tol:
                break
            it += 1
            cand = theta + step.reshape(theta.shape)
            new, g_new, h_new = self.derivatives(cand)
            gain = (loss - new) / predicted if np.isfinite(new) else -1.0
            if gain > 0:
                theta, loss, grad, hess = cand, new, g_new, h_new
            if gain > 0.75:
                lam = max(lam / 3.0, 1e-9)
            elif gain < 0.25:
                lam *= 2.0 if gain > 0 else 4.0
                if lam > 1e8:
                    break
        return theta, hess + ridge, loss, it, lam

    def _best_start(self, theta: FloatArray) -> FloatArray:
        """The theta with z_0 moved to the best (L_obs + L_0 at constant z) of a few candidates.

        Candidates: theta's own z_0, the grid m + sum_j k_j s_j (k_j in -2..2 prior std along
        each principal axis s_j of the prior z-covariance; along the axes only for d > 3), and
        the training sessions' start states (G can be multimodal in z; a local method needs
        a start in the right basin).
        """
        d, m = self.d, self.prior_mean
        lam, vec = np.linalg.eigh(self.prior_cov[:d, :d])
        axes = (vec * np.sqrt(np.maximum(lam, 0.0))).T  # (d, d) rows: principal std vectors
        levels = np.arange(-2.0, 2.5, 1.0)
        if d <= 3:
            grid = np.stack(np.meshgrid(*[levels] * d, indexing='ij'), -1).reshape(-1, d)
        else:
            grid = np.concatenate([np.outer(levels, row) for row in np.eye(d)])
        cands = [theta[0], *(m[:d] + grid @ axes), *(s.states[0, :d] for s in self.model.sessions)]
        z = np.asarray(cands)  # (C, d)
        n = len(self.data)
        inputs = np.concatenate(
            [np.tile(self.data.feats, (len(z), 1)), np.repeat(z, n, axis=0)], axis=1
        )
        mu_k, sigma_k = self.head.curves(inputs)
        w = np.tile(self.interp, (len(z), 1))
        mu, sigma = (mu_k * w).sum(1), (sigma_k * w).sum(1)
        r = (np.tile(self.data.y, len(z)) - mu) / sigma
        obs = (r * r + 2.0 * np.log(sigma)).reshape(len(z), n).sum(1)
        e = np.concatenate([z, np.tile(theta[1] if not self.static else m[d:], (len(z), 1))], 1)
        e = e - m
        score = self.lc.alpha * obs + np.einsum('ci,ij,cj->c', e, self.prior_prec, e)
        out = theta.copy()
        out[0] = z[int(np.argmin(score))]
        return out

    def fit(self, theta: FloatArray, cfg: EstimatorConfig) -> tuple[FloatArray, TrendPosterior]:
        """Cold start: the best start (`_best_start`), LM without L_p (smooth), then with it.

        1 - cos has barriers (a velocity cannot turn around without passing through 0), so
        the second phase starts from the better (in L) of the first phase's path and the
        straight line through its ends (eps = 0, zdot = (z_n - z_0) / T, L_p = 0).
        """
        theta = self._best_start(theta)
        iters = 0
        if self.zeta > 0 and len(self.data) > 2 and not self.static:
            self.zeta = 0.0
            theta, _, _, iters, _ = self.solve(theta, cfg)
            self.zeta = self.lc.zeta
            z = self.tz @ theta
            line = np.zeros_like(theta)
            line[0] = z[0]
            line[1] = (z[-1] - z[0]) / max(float(self.tz[-1, 1]), 1e-12)
            if self.derivatives(line)[0] < self.derivatives(theta)[0]:
                theta = line
        theta, hess, loss, it, _ = self.solve(theta, cfg)
        return theta, self.posterior(theta, hess, loss, iters + it)

    def posterior(
        self, theta: FloatArray, hess: FloatArray, loss: float, iterations: int
    ) -> TrendPosterior:
        """Laplace posterior of every state of the window (module docstring)."""
        cov_theta: FloatArray
        try:
            chol_inv = np.linalg.inv(np.linalg.cholesky(hess))
            cov_theta = 2.0 * chol_inv.T @ chol_inv
        except np.linalg.LinAlgError:
            cov_theta = 2.0 * np.asarray(np.linalg.pinv(hess), dtype=np.float64)
        states = self.t_all @ theta.reshape(-1)
        covs = (self.t_all @ cov_theta) @ self.t_all.transpose(0, 2, 1)
        covs = 0.5 * (covs + covs.transpose(0, 2, 1))
        lc = self.lc
        return TrendPosterior(
            times_s=self.data.times_s,
            states=readonly(states),
            covs=readonly(covs),
            prior_mean=readonly(self.prior_mean),
            prior_cov=readonly(self.prior_cov),
            process_noise_rate=0.0 if self.static else lc.process_noise_rate,
            time_unit_s=self.model.config.time_unit_s,
            loss=loss,
            iterations=iterations,
        )


def scaled_loss(model: GraspModel, noise_scale: float = 1.0) -> TrendLossConfig:
    """The model's Trend loss with its process priors widened: sigma_eps, sigma_v x scale.

    scale = 1 is the trained model's own state space (the paper's form); the tracker's
    ``noise_scale`` lets the Trend move faster (> 1) or slower (< 1) on a new session.
    """
    lc = model.config.trend_loss
    if noise_scale == 1.0:
        return lc
    if not noise_scale > 0:
        raise ModelConfigError(f'noise scale must be > 0, got {noise_scale}')
    return replace(lc, sigma_eps=lc.sigma_eps * noise_scale, sigma_v=lc.sigma_v * noise_scale)


def population_prior(model: GraspModel) -> tuple[FloatArray, FloatArray]:
    """Prior (mean, precision P = eta S_0^-1) of a new session's first state."""
    eta = model.config.trend_loss.eta
    prec = eta * np.asarray(np.linalg.inv(model.prior.cov), dtype=np.float64)
    return model.prior.mean, prec


def empty_posterior(
    model: GraspModel, static: bool = False, noise_scale: float = 1.0
) -> TrendPosterior:
    """The posterior before any labelled grasp: the population prior of the first state."""
    k = 2 * model.trend_dim
    rate = scaled_loss(model, noise_scale).process_noise_rate
    return TrendPosterior(
        times_s=readonly(np.zeros(0)),
        states=readonly(np.zeros((0, k))),
        covs=readonly(np.zeros((0, k, k))),
        prior_mean=model.prior.mean,
        prior_cov=readonly(model.prior.cov / max(model.config.trend_loss.eta, 1e-12)),
        process_noise_rate=0.0 if static else rate,
        time_unit_s=model.config.time_unit_s,
        loss=0.0,
        iterations=0,
    )


def fit_trend(
    model: GraspModel,
    feats: npt.ArrayLike,
    depths_mm: npt.ArrayLike,
    weights_g: npt.ArrayLike,
    times_s: npt.ArrayLike,
    cfg: EstimatorConfig | None = None,
    bounds: BoundsConfig | None = None,
) -> TrendPosterior:
    """Few-shot: MAP Z_0 and eps_1..n-1 of a new session from n labelled grasps (+ Laplace).

    With ``bounds``, a fit whose posterior leaves the trained range (`bounds`) or is not
    finite raises `TrendOutOfRangeError` / `TrendDivergedError` instead of being returned.
    """
    cfg = cfg or EstimatorConfig()
    data = Labelled.of(model, feats, depths_mm, weights_g, times_s)
    if model.trend_dim == 0 or len(data) == 0:
        post = empty_posterior(model, cfg.static)
        return post if model.trend_dim else _no_trend(post, data)
    mean, prec = population_prior(model)
    with single_threaded():
        problem = TrendProblem(model, data, mean, prec, cfg.static)
        post = problem.fit(problem.initial(), cfg)[1]
    if bounds is not None:
        if not (np.isfinite(post.states).all() and np.isfinite(post.covs).all()):
            raise TrendDivergedError('Trend fit diverged: non-finite posterior')
        TrendBounds.of(model, bounds).check(post)
    return post


def _no_trend(post: TrendPosterior, data: Labelled) -> TrendPosterior:
    """Posterior of a model without Trend: its grasps' times, zero-dimensional states."""
    n = len(data)
    return TrendPosterior(
        times_s=data.times_s,
        states=readonly(np.zeros((n, 0))),
        covs=readonly(np.zeros((n, 0, 0))),
        prior_mean=post.prior_mean,
        prior_cov=post.prior_cov,
        process_noise_rate=post.process_noise_rate,
        time_unit_s=post.time_unit_s,
        loss=0.0,
        iterations=0,
    )
