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
  filtered by an iterated EKF that carries the covariance (`model.joint`);
- ``hindsight_trend``: `fit_trend` on the whole session; grasp i is predicted from the
  smoothed state Z_i (use with `run_hindsight`).

Every Trend fit is held to the model's trained range (`model.bounds`): an update or fit whose
posterior leaves it is refused (the tracker rolls back, a batch fit keeps what it had) and
counted in the adapter's ``rejected``, so no prediction comes from such a posterior.
"""

from __future__ import annotations

import copy
import hashlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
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
from trendid_ros.core.model.errors import ModelInputError, TrendDivergedError
from trendid_ros.core.model.joint import TrendGainConfig, TrendGainFilter
from trendid_ros.core.session import Grasp, ImageArray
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
    """The Trend and a gain filtered jointly (`model.joint.TrendGainFilter`), grasp by grasp."""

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
