"""`TrendTracker`: online Trend estimation, one labelled grasp at a time, bounded work.

Each `add` appends the grasp to a window of at most ``window`` grasps, warm-starts theta from
the previous optimum extended by eps_n = 0 (the constant-velocity prediction), and runs at
most ``max_iters`` Levenberg-Marquardt iterations of the problem in `estimation` (the model
stays frozen). When the window is full the oldest grasp leaves it and the Laplace marginal
N(Z_1, C_1) of the new first state becomes the window's prior (a fixed-lag smoother), so
nothing learnt is thrown away and the cost per update stays bounded. Each update returns an
immutable `TrendPosterior`. An update that diverges (a non-finite posterior, or L rising by
more than ``max_loss_jump``, e.g. a residual of over 100 sigma), whose posterior leaves the
trained range (`bounds`: `TrendOutOfRangeError`, a `TrendDivergedError`) or that raises is
rolled back: the tracker is exactly as before it, the error is raised and counted in
`rollbacks`; a refused posterior is never visible, so no prediction comes from it. Not
thread-safe itself: one thread updates, any thread may use the snapshots.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from trendid_ros.core.model.blas import single_threaded
from trendid_ros.core.model.bounds import BoundsConfig, TrendBounds, TrendOutOfRangeError
from trendid_ros.core.model.errors import ModelConfigError, ModelInputError, TrendDivergedError
from trendid_ros.core.model.estimation import (
    EstimatorConfig,
    Labelled,
    TrendPosterior,
    TrendProblem,
    _no_trend,
    empty_posterior,
    population_prior,
)
from trendid_ros.core.model.grasp_model import GraspModel, readonly
from trendid_ros.core.session import FloatArray


@dataclass(frozen=True)
class TrackerConfig:
    """Work bounds of the online tracker."""

    window: int = 64
    """Most labelled grasps optimised at once; older ones live on in the window's prior."""
    max_iters: int = 3
    """LM iterations per `add` (warm-started). 3 as accurate as 6 in `trendid evaluate` (trend
    MAE 0.717 vs 0.720 g over 2 splits) at about two thirds of the update p99."""
    batch_iters: int = 40
    """LM iterations per `add_many` (a few-shot batch)."""
    abs_tol: float = 0.01
    """Stop an update early when L is predicted to fall by less than this."""
    static: bool = False
    """Track one constant z (the static-Trend baseline)."""
    noise_scale: float = 1.0
    """Process priors of the Trend on a new session: sigma_eps and sigma_v times this
    (`estimation.scaled_loss`; 1 = the trained state space, the paper's form)."""
    max_loss_jump: float = 1e4
    """An update raising L by more than this diverged and is rolled back (normal grasps add
    under 10; a weight 100 predicted sigma off adds about 1e4)."""
    bounds: BoundsConfig | None = field(default_factory=BoundsConfig)
    """The trained range an update's posterior must stay in (`bounds`; None: unchecked)."""

    def __post_init__(self) -> None:
        if self.window < 2 or self.max_iters < 1 or self.batch_iters < 1:
            raise ModelConfigError('need window >= 2, max_iters >= 1, batch_iters >= 1')
        if not self.noise_scale > 0:
            raise ModelConfigError(f'need noise_scale > 0, got {self.noise_scale}')

    def estimator(self, iters: int) -> EstimatorConfig:
        """The LM options of one update."""
        return EstimatorConfig(max_iters=iters, abs_tol=self.abs_tol, static=self.static)


@dataclass(frozen=True)
class TrackerSnapshot:
    """A `TrendTracker`'s mutable state at one moment (`TrendTracker.snapshot`)."""

    feats: list[FloatArray]
    depths: list[float]
    weights: list[float]
    times: list[float]
    theta: FloatArray | None
    damping: float | None
    prior: tuple[FloatArray, FloatArray] | None
    posterior: TrendPosterior


class TrendTracker:
    """Online Trend estimate of the current environment (module docstring)."""

    def __init__(self, model: GraspModel, cfg: TrackerConfig | None = None) -> None:
        self.model = model
        self.cfg = cfg = cfg or TrackerConfig()
        self.bounds = (
            TrendBounds.of(model, cfg.bounds)
            if cfg.bounds is not None and model.trend_dim
            else None
        )
        """The trained range of the model (None: unchecked)."""
        self.rollbacks = {'out_of_range': 0, 'diverged': 0, 'failed': 0}
        """Updates rolled back since construction, by cause (`reset` keeps the counts)."""
        self.reset()

    def reset(self, prior: tuple[FloatArray, FloatArray] | None = None) -> None:
        """Forget the environment (a new material lot): back to the population prior.

        With ``prior`` = (mean (2d,), precision (2d, 2d)): back to that prior of the first
        state instead (e.g. a past lot's).
        """
        self._feats: list[FloatArray] = []
        self._depths: list[float] = []
        self._weights: list[float] = []
        self._times: list[float] = []
        self._theta: FloatArray | None = None
        self._damping: float | None = None
        self._prior: tuple[FloatArray, FloatArray] | None
        post = empty_posterior(self.model, self.cfg.static, self.cfg.noise_scale)
        if prior is not None and self.model.trend_dim:
            mean, prec = (np.array(a, dtype=np.float64) for a in prior)
            k = 2 * self.model.trend_dim
            if mean.shape != (k,) or prec.shape != (k, k) or not np.isfinite(prec).all():
                raise ModelInputError(
                    f'reset prior must be a finite mean ({k},) and precision ({k}, {k}), got '
                    f'{mean.shape} and {prec.shape}'
                )
            self._prior = (readonly(mean), readonly(prec))
            post = replace(
                post, prior_mean=self._prior[0], prior_cov=readonly(np.linalg.inv(prec))
            )
        else:
            self._prior = population_prior(self.model) if self.model.trend_dim else None
        self._posterior = post

    def snapshot(self) -> TrackerSnapshot:
        """Everything an update changes, to `restore` later (e.g. to roll back several calls)."""
        return TrackerSnapshot(
            list(self._feats),
            list(self._depths),
            list(self._weights),
            list(self._times),
            self._theta,
            self._damping,
            self._prior,
            self._posterior,
        )

    def restore(self, snap: TrackerSnapshot) -> None:
        """Back to exactly the state of `snapshot` (its lists are copied again)."""
        self._feats, self._depths = list(snap.feats), list(snap.depths)
        self._weights, self._times = list(snap.weights), list(snap.times)
        self._theta, self._damping, self._prior = snap.theta, snap.damping, snap.prior
        self._posterior = snap.posterior

    @property
    def posterior(self) -> TrendPosterior:
        """The latest immutable snapshot."""
        return self._posterior

    def add(
        self, feat: npt.ArrayLike, depth_mm: float, weight_g: float, t_s: float
    ) -> TrendPosterior:
        """Take one labelled grasp (features (Df,)), re-optimise, return the new posterior."""
        f = np.asarray(feat, dtype=np.float64).reshape(1, -1)
        return self.add_many(f, [depth_mm], [weight_g], [t_s], iters=self.cfg.max_iters)

    def add_many(
        self,
        feats: npt.ArrayLike,
        depths_mm: npt.ArrayLike,
        weights_g: npt.ArrayLike,
        times_s: npt.ArrayLike,
        iters: int | None = None,
    ) -> TrendPosterior:
        """Take labelled grasps (B, Df) in time order at once (``batch_iters`` iterations).

        All or nothing: a diverged or failed update is rolled back (module docstring).
        """
        saved = self.snapshot()
        try:
            post = self._add_many(feats, depths_mm, weights_g, times_s, iters)
            _check_update(saved.posterior, post, self.cfg.max_loss_jump)
            if self.bounds is not None and post is not saved.posterior:
                self.bounds.check(post, 'Trend update', 'rolled back')
        except Exception as e:
            self.restore(saved)
            kind = (
                'out_of_range'
                if isinstance(e, TrendOutOfRangeError)
                else 'diverged'
                if isinstance(e, TrendDivergedError)
                else 'failed'
            )
            self.rollbacks[kind] += 1
            raise
        self._posterior = post  # only a checked posterior is ever visible to other threads
        return post

    def _add_many(
        self,
        feats: npt.ArrayLike,
        depths_mm: npt.ArrayLike,
        weights_g: npt.ArrayLike,
        times_s: npt.ArrayLike,
        iters: int | None,
    ) -> TrendPosterior:
        new = Labelled.of(self.model, feats, depths_mm, weights_g, times_s)
        if self._times and len(new) and new.times_s[0] < self._times[-1]:
            raise ModelInputError(
                f'labelled grasp at t={new.times_s[0]:.3f} s is older than the last one '
                f'(t={self._times[-1]:.3f} s)'
            )
        if not len(new):
            return self._posterior
        self._feats.extend(np.asarray(feats, dtype=np.float64).reshape(len(new), -1))
        self._depths.extend(float(a) for a in new.depths_mm)
        self._weights.extend(float(w) for w in np.asarray(weights_g, dtype=np.float64).ravel())
        self._times.extend(float(t) for t in new.times_s)
        model, d = self.model, self.model.trend_dim
        if d == 0:
            return _no_trend(self._posterior, self._window())
        with single_threaded():
            self._slide()
            assert self._prior is not None
            problem = TrendProblem(
                model, self._window(), *self._prior, self.cfg.static, self.cfg.noise_scale
            )
            theta = problem.initial()
            n_iter = iters if iters is not None else self.cfg.batch_iters
            if self._theta is None:  # cold start
                theta, post = problem.fit(theta, self.cfg.estimator(n_iter))
            else:
                theta[: len(self._theta)] = self._theta
                theta, hess, loss, it, self._damping = problem.solve(
                    theta, self.cfg.estimator(n_iter), self._damping
                )
                post = problem.posterior(theta, hess, loss, it)
            self._theta = theta
        return post

    def _window(self) -> Labelled:
        return Labelled.of(
            self.model, np.stack(self._feats), self._depths, self._weights, self._times
        )

    def _slide(self) -> None:
        """Drop the oldest grasps beyond the window; their information moves into the prior."""
        drop = len(self._times) - self.cfg.window
        if drop <= 0:
            return
        post, d = self._posterior, self.model.trend_dim
        fitted = post.n_grasps  # grasps of the previous optimum, a prefix of the window
        if drop >= fitted or self._theta is None:
            raise ModelInputError(
                f'{len(self._times)} grasps at once exceed the tracker window {self.cfg.window}'
            )
        mean, cov = post.states[drop], post.covs[drop]
        self._prior = (mean, np.linalg.inv(cov + 1e-12 * np.eye(len(cov))))
        first = mean.reshape(2, d)
        self._theta = first[:1] if self.cfg.static else np.vstack([first, self._theta[2 + drop :]])
        del self._feats[:drop], self._depths[:drop], self._weights[:drop], self._times[:drop]


def _check_update(before: TrendPosterior, after: TrendPosterior, max_jump: float) -> None:
    """Raise TrendDivergedError unless ``after`` is finite and L grew by at most max_jump."""
    arrays = (after.states, after.covs)
    if not (all(np.isfinite(a).all() for a in arrays) and np.isfinite(after.loss)):
        raise TrendDivergedError('Trend update diverged: non-finite posterior; rolled back')
    if after.loss - before.loss > max_jump:
        raise TrendDivergedError(
            f'Trend update diverged: L rose by {after.loss - before.loss:.4g} '
            f'(> max_loss_jump {max_jump:g}); rolled back'
        )
