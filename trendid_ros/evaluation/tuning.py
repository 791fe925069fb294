"""Hyperparameters of the competitors, picked on training sessions only (an inner split).

Per outer split, ``tune_unseen`` of its training sessions are held out (chosen with the split's
seed) and the Trend and no-trend models are trained on the rest, as the outer split does. Each
method runs the prequential protocol at M = shots on the held-out inner sessions for every
value of its grid; the value with the lowest pooled NLL is used on the split's unseen sessions
(NLL: the closed loop acts on the whole predicted distribution, not only its mean).

Our variants ``trend_tuned`` (the tracker's process-noise scale), ``trend_ekf`` and
``trend_ekf_gain`` (the joint filter's noise) are picked the same way; the paper's ``trend``
keeps the trained state space, nothing picked.

``volume_density`` and ``volume_density_sat`` (the filter's random-walk rate and the scale
noise) run with the population density (and capacity) of the inner training sessions, the
sessions the inner models train on (`volume_density.fit_density_prior`).

Gain methods are replayed: their base adapter learns nothing from the gain, so its pre-learn
prediction of every grasp is recorded once (`record`) and the gain filter of each grid value
runs over the recording (`ReplayAdapter`), exactly what `GainAdapter` sees live.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any, TypeVar

import numpy as np

from trendid_ros.core.metrics import FloatArray
from trendid_ros.core.model import TrackerConfig
from trendid_ros.core.session import Grasp, Session
from trendid_ros.evaluation.adapters import (
    FeatureCache,
    FinetuneAdapter,
    FinetuneConfig,
    NoTrendAdapter,
    TrendAdapter,
    TrendGainAdapter,
    TrendGainConfig,
)
from trendid_ros.evaluation.competitors import (
    ContextConfig,
    ContextOnlyAdapter,
    GainAdapter,
    GainConfig,
    PopulationTrendAdapter,
    RlsAffineAdapter,
    RlsConfig,
)
from trendid_ros.evaluation.prequential import (
    Adapter,
    MethodFactory,
    Predictions,
    Query,
    Unlabelled,
    run_prequential,
)
from trendid_ros.evaluation.volume_density import (
    METHOD_SHAPES,
    DensityConfig,
    DensityPrior,
    VolumeDensityAdapter,
    fit_density_prior,
)

GAIN_GRID = tuple(
    GainConfig(q_v=qv, q_g=qg, p0=p0)
    for qv in (0.0, 1e-5, 1e-4)
    for qg in (1e-4, 1e-3, 1e-2)
    for p0 in (0.01, 0.1)
)
"""Gain filter noise: velocity rate x random-walk rate x prior variance (18 values)."""
RLS_GRID = tuple(
    RlsConfig(forgetting=lam, p0_offset_g=off)
    for lam in (0.8, 0.9, 0.95, 0.99)
    for off in (0.3, 1.0)
)
"""RLS forgetting x prior std of the offset (8 values)."""
CONTEXT_GRID = tuple(ContextConfig(window=w) for w in (5, 10, 20, 40))
"""Sliding-window lengths of ``context_only``."""
FINETUNE_GRID = tuple(
    FinetuneConfig(lr=lr, shot_steps=60, update_steps=steps, weight_decay=wd)
    for lr in (3e-4, 1e-3, 3e-3)
    for steps in (2, 5)
    for wd in (0.0, 1e-2)
)
"""Fine-tuning learning rate x steps per grasp x L2 pull to G (12 values)."""
DENSITY_GRID = tuple(
    DensityConfig(q=q, noise_abs_g=r0, noise_rel=r1)
    for q in (0.0, 1e-4, 1e-3, 1e-2)
    for r0 in (0.2, 0.5)
    for r1 in (0.05, 0.1, 0.2)
)
"""volume_density(_sat): density random-walk rate x scale noise at 0 g x its growth (24)."""
NOISE_SCALE_GRID = (0.5, 1.0, 2.0, 4.0, 8.0)
"""``trend_tuned``: the tracker's process-noise scale (`TrackerConfig.noise_scale`)."""
EKF_GRID = tuple(TrendGainConfig(noise_scale=s, q_l=0.0, p0_l=0.0) for s in NOISE_SCALE_GRID)
"""``trend_ekf``: the Trend alone, filtered (gain fixed at 1), process-noise scale."""
EKF_GAIN_GRID = tuple(
    TrendGainConfig(noise_scale=s, q_l=q, p0_l=p)
    for s in (0.5, 1.0, 2.0, 4.0)
    for q in (1e-4, 1e-3, 1e-2)
    for p in (0.003, 0.03)
)
"""``trend_ekf_gain``: process-noise scale x log-gain rate x its prior variance (24 values)."""


@dataclass(frozen=True)
class Picked:
    """The value picked for every tuned method, and its inner-split NLL."""

    gain: dict[str, GainConfig] = field(default_factory=dict)
    """Gain filter per gain method (autotune, trend_autotune, trend_gain)."""
    rls: RlsConfig = field(default_factory=RlsConfig)
    """rls_affine."""
    context: ContextConfig = field(default_factory=ContextConfig)
    """context_only."""
    finetune: FinetuneConfig = field(default_factory=FinetuneConfig)
    """finetune."""
    noise_scale: float = 1.0
    """trend_tuned: the tracker's process-noise scale."""
    joint: dict[str, TrendGainConfig] = field(default_factory=dict)
    """The joint filter per method (trend_ekf, trend_ekf_gain)."""
    density: dict[str, DensityConfig] = field(default_factory=dict)
    """The density filter per method (volume_density, volume_density_sat)."""
    inner_nll: dict[str, float] = field(default_factory=dict)
    """Pooled inner-split NLL of the picked value per method."""

    def describe(self) -> dict[str, dict[str, float]]:
        """Method -> picked hyperparameters (plain floats)."""

        def floats(cfg: Any) -> dict[str, float]:
            return {k: float(v) for k, v in asdict(cfg).items()}

        out = {name: floats(cfg) for name, cfg in self.gain.items()}
        out['rls_affine'] = floats(self.rls)
        out['context_only'] = floats(self.context)
        out['finetune'] = floats(self.finetune)
        out['trend_tuned'] = {'noise_scale': self.noise_scale}
        out |= {name: floats(cfg) for name, cfg in [*self.joint.items(), *self.density.items()]}
        for name, nll in self.inner_nll.items():
            out.setdefault(name, {})['inner_nll'] = nll
        return out


class ReplayAdapter:
    """Replays recorded base predictions by query index; learns nothing."""

    def __init__(self, mu: FloatArray, sigma: FloatArray) -> None:
        self._mu, self._sigma = mu, sigma

    def predict(self, query: Query) -> tuple[FloatArray, FloatArray]:
        """The recorded N(mu_i, sigma_i^2) of grasp ``query.index``."""
        i = query.index
        return self._mu[i : i + 1], self._sigma[i : i + 1]

    def learn(self, grasps: Sequence[Grasp]) -> None:
        """Nothing to learn."""


def record(factory: MethodFactory, session: Session, shots: int) -> tuple[FloatArray, FloatArray]:
    """A base adapter's prediction of every grasp before it learns it (shots as one batch)."""
    inputs = Unlabelled.of(session)
    adapter = factory(inputs)
    n = len(session)
    mu, sigma = np.empty(n), np.empty(n)
    for i in range(n):
        m, s = adapter.predict(inputs.query(i))
        mu[i], sigma[i] = float(np.asarray(m).reshape(-1)[0]), float(np.asarray(s).reshape(-1)[0])
        if i == shots - 1:
            adapter.learn([session.grasp(j) for j in range(shots)])
        elif i >= shots:
            adapter.learn([session.grasp(i)])
    return mu, sigma


def _nll(factory: MethodFactory, sessions: Sequence[Session], shots: int) -> float:
    parts = [run_prequential(factory, s, shots) for s in sessions]
    return Predictions.concat(parts).scores().nll


C = TypeVar('C')


def _best(
    grid: Sequence[C], make: Callable[[C], MethodFactory], sessions: Sequence[Session], shots: int
) -> tuple[C, float]:
    scores = [_nll(make(c), sessions, shots) for c in grid]
    k = int(np.argmin(scores))
    return grid[k], scores[k]


def _replayed(
    rec: dict[str, tuple[FloatArray, FloatArray]], unit: float, learn_shots: bool
) -> Callable[[GainConfig], MethodFactory]:
    """Gain config -> factory of `GainAdapter` over the recorded base of each session."""

    def make(c: GainConfig) -> MethodFactory:
        def factory(u: Unlabelled) -> Adapter:
            return GainAdapter(ReplayAdapter(*rec[u.name]), c, unit, learn_shots)

        return factory

    return make


def _density(prior: DensityPrior, unit: float) -> Callable[[DensityConfig], MethodFactory]:
    """Density config -> factory of `VolumeDensityAdapter` with this population prior."""

    def make(c: DensityConfig) -> MethodFactory:
        return lambda u: VolumeDensityAdapter.for_inputs(u, prior, c, unit)

    return make


def pick(
    trend: FeatureCache,
    base: FeatureCache,
    sessions: Sequence[Session],
    shots: int,
    tracker: TrackerConfig,
    train: Sequence[Session] = (),
) -> Picked:
    """Pick every grid on the held-out inner sessions (module docstring).

    ``train``: the inner training sessions (the volume x density population prior); without
    them the density methods are not tuned (their defaults are used).
    """
    unit = trend.model.config.time_unit_s
    bases: dict[str, tuple[MethodFactory, bool]] = {
        'autotune': (lambda _u: NoTrendAdapter(base), True),
        'trend_autotune': (lambda _u: PopulationTrendAdapter(trend), True),
        'trend_gain': (lambda _u: TrendAdapter(trend, tracker), False),
    }
    gains, nll = pick_gains(bases, sessions, shots, unit)
    rls, nll['rls_affine'] = _best(
        RLS_GRID, lambda c: lambda _u: RlsAffineAdapter(NoTrendAdapter(base), c), sessions, shots
    )
    ctx, nll['context_only'] = pick_context(trend, sessions, shots)
    ft, nll['finetune'] = _best(
        FINETUNE_GRID, lambda c: lambda _u: FinetuneAdapter(base, c), sessions, shots
    )
    scale, nll['trend_tuned'] = _best(
        NOISE_SCALE_GRID,
        lambda c: lambda _u: TrendAdapter(trend, replace(tracker, noise_scale=c)),
        sessions,
        shots,
    )
    joint: dict[str, TrendGainConfig] = {}
    for name, grid in (('trend_ekf', EKF_GRID), ('trend_ekf_gain', EKF_GAIN_GRID)):
        joint[name], nll[name] = _best(
            grid, lambda c: lambda _u: TrendGainAdapter(trend, c), sessions, shots
        )
    density: dict[str, DensityConfig] = {}
    if len(train) >= 2:
        for name, shape in METHOD_SHAPES.items():
            density[name], nll[name] = pick_density(train, sessions, shape, shots, unit)
    return Picked(gains, rls, ctx, ft, scale, joint, density, nll)


def pick_gains(
    bases: dict[str, tuple[MethodFactory, bool]],
    sessions: Sequence[Session],
    shots: int,
    unit: float,
) -> tuple[dict[str, GainConfig], dict[str, float]]:
    """Per base (factory, learn_shots): its `GAIN_GRID` value and NLL, the base replayed."""
    gains: dict[str, GainConfig] = {}
    nll: dict[str, float] = {}
    for name, (factory, learn_shots) in bases.items():
        rec = {s.name: record(factory, s, shots) for s in sessions}
        gains[name], nll[name] = _best(
            GAIN_GRID, _replayed(rec, unit, learn_shots), sessions, shots
        )
    return gains, nll


def pick_context(
    trend: FeatureCache, sessions: Sequence[Session], shots: int
) -> tuple[ContextConfig, float]:
    """``context_only``'s `CONTEXT_GRID` window (and its NLL)."""
    return _best(CONTEXT_GRID, lambda c: lambda _u: ContextOnlyAdapter(trend, c), sessions, shots)


def pick_density(
    train: Sequence[Session], held: Sequence[Session], shape: str, shots: int, unit: float
) -> tuple[DensityConfig, float]:
    """The `DENSITY_GRID` value (and its NLL) of one volume response on held-out sessions.

    The population density (and capacity) comes from ``train`` (>= 2 labelled sessions).
    """
    return _best(DENSITY_GRID, _density(fit_density_prior(train, shape), unit), held, shots)


def inner_split(n_train: int, held_out: int, seed: int) -> tuple[list[int], list[int]]:
    """Positions (train, held out) of an inner split of n_train training sessions."""
    if not 0 < held_out < n_train - 1:
        raise ValueError(f'inner split: cannot hold out {held_out} of {n_train} sessions')
    order = np.random.default_rng(seed + 7919).permutation(n_train)
    return sorted(int(i) for i in order[held_out:]), sorted(int(i) for i in order[:held_out])
