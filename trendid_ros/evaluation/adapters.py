"""The model-based methods as prequential adapters (F and the trained G are never changed).

- ``trend``: `TrendTracker` on the Trend model: few-shot batch fit of Z_0, eps on the shots,
  then one warm-started update per labelled grasp; predictions carry the Laplace posterior of
  the Trend (`TrendPosterior.predict`).
- ``static_trend``: one constant z per session (zdot = 0, no eps) fitted on the shots only.
- ``no_trend``: the base model (trend_dim = 0): N(mu(f, a), sigma(f, a)^2), learns nothing.
- ``finetune``: transfer learning: a copy G' of the base model's head, warm-started from
  grasp to grasp (one Adam state for the session), trained on every labelled grasp seen so
  far, minimising (1/n) sum_i (y_i - mu_i)^2 / s_i^2 + log(s_i^2) + wd |theta - theta_G|^2
  with s_i = max(sigma'_i, floor sigma_i) (sigma_i under G: sigma cannot collapse) and the
  L2 pull towards G's weights (``shot_steps`` steps on the shots, ``update_steps`` per new
  grasp; lr, steps and wd picked on training sessions: `tuning`).
- ``trend_ekf`` / ``trend_ekf_gain``: the Trend (and a gain state) in one state space,
  filtered by an iterated EKF that carries the covariance (`TrendGainFilter`, below);
- ``hindsight_trend``: `fit_trend` on the whole session; grasp i is predicted from the
  smoothed state Z_i (use with `run_hindsight`).

Every Trend fit is held to the model's trained range (`model.bounds`): an update or fit whose
posterior leaves it is refused (the tracker rolls back, a batch fit keeps what it had) and
counted in the adapter's ``rejected``, so no prediction comes from such a posterior.
"""

from __future__ import annotations

import copy
import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.metrics import FloatArray
from trendid_ros.core.model import (
    BoundsConfig,
    EstimatorConfig,
    GraspModel,
    TrackerConfig,
    TrendPosterior,
    TrendTracker,
    empty_posterior,
    fit_trend,
)
from trendid_ros.core.model.blas import single_threaded
from trendid_ros.core.model.errors import ModelConfigError, ModelInputError, TrendDivergedError
from trendid_ros.core.model.estimation import scaled_loss
from trendid_ros.core.model.head import interp_weights
from trendid_ros.core.session import Grasp, ImageArray, Session
from trendid_ros.evaluation.prequential import Query

DEFAULT_BOUNDS = BoundsConfig()
"""The trained range every batch Trend fit of the evaluation is held to."""


class FeatureCache:
    """Features f = F(image) under one model's frozen F, computed once per distinct image.

    Images are keyed by a digest of their bytes, so a session's images can be computed in
    one batch up front (`prefetch`: inputs only, never labels, with the session's cell
    calibration) and looked up later. An image's features are those of the calibration in
    force when it was first seen: the one given to `prefetch`, else the cache's
    ``calibration`` (an image belongs to one cell).
    """

    def __init__(self, model: GraspModel, calibration: CellCalibration | None = None) -> None:
        self.model = model
        """The model whose F computes the features."""
        self.calibration = calibration
        """Cell calibration of images not prefetched (None: the model's training one)."""
        self._memo: dict[bytes, FloatArray] = {}

    @classmethod
    def of(cls, model: GraspModel, sessions: Sequence[Session]) -> FeatureCache:
        """A cache of ``model`` filled with the sessions' images, each with its calibration."""
        cache = cls(model)
        for s in sessions:
            cache.prefetch(s.images_mm, s.calibration)
        return cache

    def at(self, calibration: CellCalibration | None) -> FeatureCache:
        """The same cache (shared memo) computing new images with another calibration."""
        view = copy.copy(self)
        view.calibration = calibration
        return view

    @staticmethod
    def _key(image: ImageArray) -> bytes:
        a = np.ascontiguousarray(image, dtype=np.float32)
        h = hashlib.blake2b(str(a.shape).encode(), digest_size=16)
        h.update(a.tobytes())
        return h.digest()

    def prefetch(self, images_mm: ImageArray, calibration: CellCalibration | None = None) -> None:
        """Compute the features of (N, H, W) images not seen yet, in one batch.

        ``calibration``: theirs (None: the cache's ``calibration``).
        """
        keys = [self._key(im) for im in images_mm]
        todo = [i for i, k in enumerate(keys) if k not in self._memo]
        if todo:
            cal = self.calibration if calibration is None else calibration
            feats = self.model.features(images_mm[todo], cal)
            for i, f in zip(todo, feats, strict=True):
                self._memo[keys[i]] = np.asarray(f, dtype=np.float64)

    def __call__(self, images_mm: Sequence[ImageArray]) -> FloatArray:
        """(B, Df) features of B images."""
        stack = np.stack(list(images_mm))
        self.prefetch(stack)
        out: FloatArray = np.stack([self._memo[self._key(im)] for im in stack])
        return out

    def one(self, image_mm: ImageArray) -> FloatArray:
        """(Df,) features of one image."""
        self.prefetch(image_mm[None])
        return self._memo[self._key(image_mm)]


class TrendAdapter:
    """The Trend method (or, with ``online=False``, Trend frozen after the first batch)."""

    def __init__(self, features: FeatureCache, cfg: TrackerConfig, online: bool = True) -> None:
        self._features = features
        self._model = model = features.model
        self._tracker = TrendTracker(model, cfg)
        self._online = online
        self.history: list[tuple[float, FloatArray]] = []
        """(time, Z) of the newest state after every update: the estimated trajectory."""
        self.rejected = 0
        """Labelled grasps whose update diverged and was rolled back (as the node does)."""

    def predict(self, query: Query) -> tuple[FloatArray, FloatArray]:
        """N(mu, sigma^2) at the query's depths from the posterior extrapolated to its time."""
        feat = self._features.one(query.image_mm)
        return self._tracker.posterior.predict(self._model, feat, query.depths_mm, query.t_s)

    def learn(self, grasps: Sequence[Grasp]) -> None:
        """First batch: few-shot fit; later grasps: one online update each (if online).

        An update that diverges leaves the tracker as it was (the grasp is skipped).
        """
        if not grasps or (self.history and not self._online):
            return
        feats = self._features([g.image_mm for g in grasps])
        if not self.history:
            try:
                post = self._tracker.add_many(
                    feats,
                    [g.depth_mm for g in grasps],
                    [g.weight_g for g in grasps],
                    [g.t_s for g in grasps],
                )
            except TrendDivergedError:
                self.rejected += len(grasps)
                return
            self.history.append((grasps[-1].t_s, post.Z.copy()))
            return
        for f, g in zip(feats, grasps, strict=True):
            try:
                post = self._tracker.add(f, g.depth_mm, g.weight_g, g.t_s)
            except TrendDivergedError:
                self.rejected += 1
                continue
            self.history.append((g.t_s, post.Z.copy()))


class NoTrendAdapter:
    """The base model without Trend input; learns nothing."""

    def __init__(self, features: FeatureCache) -> None:
        model = features.model
        if model.trend_dim != 0:
            raise ValueError(f'no_trend needs a model with trend_dim 0, got {model.trend_dim}')
        self._features = features
        self._model = model

    def predict(self, query: Query) -> tuple[FloatArray, FloatArray]:
        """N(mu(f, a), sigma(f, a)^2) at the query's depths."""
        feat = self._features.one(query.image_mm)
        mu, sigma = self._model.predict(feat[None], None, query.depths_mm)
        return mu[0], sigma[0]

    def learn(self, grasps: Sequence[Grasp]) -> None:
        """Nothing to learn."""


@dataclass(frozen=True)
class FinetuneConfig:
    """Fine-tuning of the base model's head G on an unseen session's labelled grasps."""

    lr: float = 1e-3
    """Adam learning rate."""
    shot_steps: int = 100
    """Full-batch Adam steps on the shots."""
    update_steps: int = 10
    """Full-batch Adam steps on all grasps seen so far after each new labelled grasp."""
    weight_decay: float = 0.0
    """wd: weight of |theta - theta_G|^2, the pull of G' towards the base head's weights."""
    sigma_floor: float = 0.5
    """G' predicts sigma' >= this fraction of the base head's sigma at the same input."""


class FinetuneAdapter:
    """Transfer learning: a private copy G' of the base head trained on the session so far."""

    def __init__(self, features: FeatureCache, cfg: FinetuneConfig) -> None:
        model = features.model
        if model.trend_dim != 0:
            raise ValueError(f'finetune needs a model with trend_dim 0, got {model.trend_dim}')
        self._features = features
        self._model = model
        self._cfg = cfg
        self.head = copy.deepcopy(model.head).requires_grad_(True)
        """The fine-tuned copy G' (the model's own head is never touched)."""
        self._start = [p.detach().clone() for p in self.head.parameters()]
        self._opt = torch.optim.Adam(self.head.parameters(), lr=cfg.lr)
        self._feats: list[FloatArray] = []
        self._depths: list[float] = []
        self._y: list[float] = []

    def predict_batch(
        self, feats: FloatArray, depths_mm: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """mu, sigma (B, K) grams under G' for features (B, Df), depths (K,) or (B, K)."""
        f = torch.as_tensor(feats, dtype=torch.float32)
        a = torch.as_tensor(depths_mm, dtype=torch.float32)
        with torch.no_grad():
            inputs = self._model.head_input(f, None)
            mu, sigma = self.head(inputs, a)
            sigma = torch.maximum(sigma, self._cfg.sigma_floor * self._model.head(inputs, a)[1])
        scale = self._model.config.weight_scale_g
        return mu.double().numpy() * scale, sigma.double().numpy() * scale

    def predict(self, query: Query) -> tuple[FloatArray, FloatArray]:
        """N(mu'(f, a), sigma'(f, a)^2) under the fine-tuned head."""
        feat = self._features.one(query.image_mm)
        mu, sigma = self.predict_batch(feat[None], query.depths_mm)
        return mu[0], sigma[0]

    def learn(self, grasps: Sequence[Grasp]) -> None:
        """Add the grasps and run Adam steps on everything seen so far."""
        if not grasps:
            return
        steps = self._cfg.update_steps if self._feats else self._cfg.shot_steps
        self._feats.extend(self._features([g.image_mm for g in grasps]))
        self._depths.extend(g.depth_mm for g in grasps)
        self._y.extend(g.weight_g / self._model.config.weight_scale_g for g in grasps)
        f = torch.as_tensor(np.stack(self._feats), dtype=torch.float32)
        inputs = self._model.head_input(f, None)
        a = torch.as_tensor(self._depths, dtype=torch.float32)[:, None]
        y = torch.as_tensor(self._y, dtype=torch.float32)[:, None]
        with torch.no_grad():
            floor = self._cfg.sigma_floor * self._model.head(inputs, a)[1]
        wd = self._cfg.weight_decay
        for _ in range(steps):
            mu, sigma = self.head(inputs, a)
            sigma = torch.maximum(sigma, floor)
            r = (y - mu) / sigma
            loss = (r * r + 2.0 * torch.log(sigma)).mean()
            if wd > 0:
                pull = sum(
                    ((p - p0) ** 2).sum()
                    for p, p0 in zip(self.head.parameters(), self._start, strict=True)
                )
                loss = loss + wd * pull
            self._opt.zero_grad(set_to_none=True)
            torch.autograd.backward(loss)
            self._opt.step()


class HindsightAdapter:
    """Trend fitted on the whole session; grasp i predicted from its smoothed state Z_i."""

    def __init__(
        self,
        features: FeatureCache,
        cfg: EstimatorConfig,
        bounds: BoundsConfig | None = DEFAULT_BOUNDS,
    ) -> None:
        self._features = features
        self._model = features.model
        self._cfg = cfg
        self._bounds = bounds
        self.posterior: TrendPosterior | None = None
        """The fit on all grasps (after `learn`)."""
        self.rejected = 0
        """Grasps of a fit refused for leaving the trained range (predicted from the prior)."""

    def learn(self, grasps: Sequence[Grasp]) -> None:
        """Fit Z_0 and every eps_i on all the session's grasps at once."""
        try:
            self.posterior = fit_trend(
                self._model,
                self._features([g.image_mm for g in grasps]),
                [g.depth_mm for g in grasps],
                [g.weight_g for g in grasps],
                [g.t_s for g in grasps],
                self._cfg,
                self._bounds,
            )
        except TrendDivergedError:
            self.rejected += len(grasps)
            self.posterior = empty_posterior(self._model, self._cfg.static)

    def predict(self, query: Query) -> tuple[FloatArray, FloatArray]:
        """N(mu, sigma^2) from the smoothed state at the query's time."""
        if self.posterior is None:
            raise RuntimeError('hindsight predicts only after learning the whole session')
        feat = self._features.one(query.image_mm)
        return self.posterior.predict(self._model, feat, query.depths_mm, query.t_s)


class TrendGainAdapter:
    """The Trend and a gain filtered jointly (`TrendGainFilter`), grasp by grasp."""

    def __init__(self, features: FeatureCache, cfg: TrendGainConfig) -> None:
        self._features = features
        self.filter = TrendGainFilter(features.model, cfg)
        """The joint filter."""
        self.rejected = 0
        """Labelled grasps whose update diverged and was skipped."""

    def predict(self, query: Query) -> tuple[FloatArray, FloatArray]:
        """N(mu, sigma^2) at the query's depths (`TrendGainFilter.predict`)."""
        return self.filter.predict(self._features.one(query.image_mm), query.depths_mm, query.t_s)

    def learn(self, grasps: Sequence[Grasp]) -> None:
        """One filter update per grasp, in time order (shots included)."""
        if not grasps:
            return
        feats = self._features([g.image_mm for g in grasps])
        for f, g in zip(feats, grasps, strict=True):
            try:
                self.filter.update(f, g.depth_mm, g.weight_g, g.t_s)
            except ModelInputError:
                self.rejected += 1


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
    """Online joint estimate of the Trend and a gain of one environment (trend_ekf*).

    State X = [z; zdot; l] (2d + 1): the Trend of `trend` and the log of a multiplicative gain
    g = e^l, which explains what the training sessions' Trend space does not span (a density
    factor beyond it). The weighed result of a grasp at depth a, features f, is

        y = e^l (mu(f, z, a) + sigma(f, z, a) n),   n ~ N(0, 1)     (weight units)

    Dynamics over dt time units (the Trend's own, `trend`; l a random walk):

        z += dt zdot,   Q = s^2 q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]] (+) q_l dt

    with q = sigma_eps^2 / beta of the trained model and s = ``noise_scale``; after each step the
    Trend's step prior L_v enters as pseudo-observation zdot ~ N(0, s^2 sigma_v^2 / (gamma dt) I).
    The first state is the population prior N(m, S_0 / eta) with l ~ N(0, p0_l).

    Update by an iterated EKF (``iters`` Gauss-Newton steps of the MAP of one grasp): h(X) = e^l
    mu(z), H = [e^l J_mu, 0, e^l mu], R = e^{2l} sigma(z)^2 / alpha, K = P H^T / (H P H^T + R).
    This carries the full covariance from grasp to grasp (where the tracker relinearises a window
    by LM). Prediction at depths a_k, time t: propagate to t, then

        mean_k = e^l mu_k,   var_k = e^{2l} sigma_k^2 + H_k P H_k^T.

    With ``p0_l = q_l = 0`` the gain is fixed at 1: the Trend alone, filtered.
    """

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
