"""The evaluation experiment: per held-out split, train, adapt to the unseen sessions, score.

Per split (its own training seed): train the Trend model and, over its frozen F, the no-trend
base model (trend_dim = 0); pick the competitors' (and our variants') hyperparameters on an
inner split of the training sessions (`tuning`); then on each unseen session, for every M of
the sweep, run the prequential protocol (`prequential`) for every method of
`PREQUENTIAL_METHODS` (ours: `adapters`; the competitors: `competitors` and
`volume_density`, whose population density is fitted on the split's training sessions), and
score ``hindsight_trend`` and ``physics_oracle`` on the same grasps (i >= M). A Trend update
or fit that diverges or leaves the trained range is refused and counted (``rejected``: the
tables' ``diverged`` column), so no row prints the 10^5 g of a blown-up posterior.
Pooled over the split's unseen sessions, each method gets one (MAE, NLL, coverage90) per split;
the report gives their mean and std over splits. The few-shot curve scores each method
adapted on the first M shots only (then frozen) on the common grasps i >= max sweep, so that
curves over M compare like with like. At M = shots also: the ablation models
(``trend`` protocol), the model-inputs ablation (a Trend model per `ModelConfig.inputs`,
online ``trend`` and hindsight; ``auto`` is the main model, its inputs picked on the split's
training sessions: `core.model.selection`), forgetting, the closed loop on the unseen environments
(every adaptive method as a policy, with the plant metrics `plant_metrics`), the MAE per
executed-depth bin, and R^2 of the true latent state explained by z.

Latent R^2 (the simulator knows the true latent state x): an affine map x ~ z W + b is fitted
on the training trajectories (R^2 there); applied to the unseen sessions' online estimates it
explains 1 - MSE / Var_train(x) of the population's variance (negative: worse than the
population mean); refitted on the unseen estimates alone it gives their in-sample R^2.

Forgetting: ``trend_max_abs_change_g`` = max over training grasps |mu_after - mu_before| of the
Trend model at the trained trajectories, before vs after all adaptation of the split;
``finetune_train_mae_change_g`` = MAE on the training sessions under G' (after fine-tuning on
an unseen session) minus under G, averaged over unseen sessions and splits.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Any, Protocol, TextIO, cast

import numpy as np

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.metrics import (
    FloatArray,
    Scores,
    apply_affine,
    fit_affine,
    linear_r2,
    r2_of,
)
from trendid_ros.core.model import EstimatorConfig, GraspModel, TrainConfig
from trendid_ros.core.model.selection import ModelSelection
from trendid_ros.core.session import Session
from trendid_ros.core.sim import SimConfig, noise_std_g
from trendid_ros.evaluation.adapters import (
    FeatureCache,
    FinetuneAdapter,
    HindsightAdapter,
    NoTrendAdapter,
    TrendAdapter,
    TrendGainAdapter,
)
from trendid_ros.evaluation.baselines import (
    CellOracle,
    OracleCell,
    SessionOracle,
    best_fixed_depth,
)
from trendid_ros.evaluation.closed_loop import (
    Cell,
    Chooser,
    ClosedLoopRun,
    FixedDepthPolicy,
    PackRun,
    Policy,
    PredictivePolicy,
    run_closed_loop,
    run_packs,
)
from trendid_ros.evaluation.competitors import (
    ContextOnlyAdapter,
    GainAdapter,
    GainConfig,
    PopulationTrendAdapter,
    RlsAffineAdapter,
)
from trendid_ros.evaluation.config import ABLATIONS, EvalConfig
from trendid_ros.evaluation.harness import Fold, Split
from trendid_ros.evaluation.lot_envs import Environment
from trendid_ros.evaluation.prequential import (
    Adapter,
    MethodFactory,
    Predictions,
    Unlabelled,
    frozen,
    run_hindsight,
    run_prequential,
)
from trendid_ros.evaluation.report import Table, format_pm, seconds_line
from trendid_ros.evaluation.tuning import Picked, pick
from trendid_ros.evaluation.volume_density import (
    METHOD_SHAPES,
    DensityConfig,
    DensityPrior,
    VolumeDensityAdapter,
    fit_density_prior,
)

PREQUENTIAL_METHODS = (
    'trend',
    'trend_tuned',
    'trend_ekf',
    'trend_ekf_gain',
    'trend_gain',
    'no_trend',
    'static_trend',
    'finetune',
    'autotune',
    'trend_autotune',
    'rls_affine',
    'context_only',
    'volume_density',
    'volume_density_sat',
)
"""Methods scored by the prequential protocol."""
COMPETITORS = (
    'no_trend',
    'finetune',
    'autotune',
    'trend_autotune',
    'rls_affine',
    'context_only',
    'volume_density',
    'volume_density_sat',
)
"""The methods a practitioner would use instead of the Trend (the targets compare with these)."""
METHODS = (*PREQUENTIAL_METHODS, 'hindsight_trend', 'physics_oracle')
"""Every method of the report, in table order."""
ADAPTIVE_POLICIES = tuple(m for m in PREQUENTIAL_METHODS if m != 'static_trend')
"""Closed-loop policies that predict with a method's adapter."""
POLICIES = (*ADAPTIVE_POLICIES, 'fixed_depth', 'physics_oracle')

PACK_METHODS = (
    'trend',
    'volume_density_sat',
    'volume_density',
    'autotune',
    'finetune',
    'physics_oracle',
)
"""Methods that fill lots of packs under the node's ``average_quantity`` policy."""
PACK_MODES = ('no_topup', 'topup')
"""One grasp a pack; up to `EvalConfig.pack_topups` top-ups a pack."""

ABSENT = Scores(float('nan'), float('nan'), float('nan'))
"""The scores of a method the world cannot run (``physics_oracle`` without an oracle)."""
"""Closed-loop policies."""
DEPTH_BINS = 3
"""Equal bins of the simulator's depth range for the MAE by executed depth (``by_depth``)."""


@dataclass
class SplitResult:
    """Everything one split measured."""

    split: Split
    """The split."""
    scores: dict[int, dict[str, Scores]] = field(default_factory=dict)
    """scores[M][method], pooled over the split's unseen sessions."""
    few_shot: dict[int, dict[str, Scores]] = field(default_factory=dict)
    """few_shot[M][method]: adapted on M shots then frozen, scored on grasps i >= max sweep."""
    ablation: dict[str, Scores] = field(default_factory=dict)
    """Prequential scores at M = shots of each ablation model."""
    inputs: dict[str, dict[str, Scores]] = field(default_factory=dict)
    """inputs[model inputs]['online' | 'hindsight']: the Trend model with those inputs at
    M = shots, online (``trend``) and in hindsight (``hindsight_trend``)."""
    inputs_train_s: dict[str, float] = field(default_factory=dict)
    """Training seconds of each model-inputs row's Trend model."""
    selection: ModelSelection | None = None
    """How the main Trend model's inputs were picked on the split's training sessions
    (inputs ``auto``; None: given)."""
    trend_max_abs_change_g: float = float('nan')
    """Max |change| of the Trend model's training predictions after adaptation, g."""
    finetune_train_mae_change_g: float = float('nan')
    """Training MAE under the fine-tuned head minus under the base head, g (mean)."""
    train_fit: dict[str, Scores] = field(default_factory=dict)
    """Scores on the training grasps (trend: at the trained trajectories; no_trend)."""
    closed_loop: dict[str, float] = field(default_factory=dict)
    """Success rate per policy, pooled over the unseen environments."""
    closed_loop_mae_to_target_g: dict[str, float] = field(default_factory=dict)
    """Mean |w - target| per policy over the counted closed-loop grasps, g."""
    plant: dict[str, dict[str, float]] = field(default_factory=dict)
    """Plant metrics per policy over the counted grasps (`plant_metrics`)."""
    packs: dict[str, dict[str, list[PackRun]]] = field(default_factory=dict)
    """packs[mode][method]: one lot of packs per unseen environment under the node's
    ``average_quantity`` policy (`run_packs`), mode ``no_topup`` or ``topup``
    (`PACK_MODES`)."""
    by_depth: dict[str, list[float]] = field(default_factory=dict)
    """Prequential MAE at M = shots per method in each depth bin (`DEPTH_BINS`), g."""
    picked: Picked = field(default_factory=Picked)
    """Hyperparameters of the competitors picked on the inner split of the training sessions."""
    density_priors: dict[str, DensityPrior] = field(default_factory=dict)
    """Population density (and capacity) per volume x density method, from the split's
    training sessions."""
    fixed_depth_mm: float = float('nan')
    """The fixed_depth policy's depth, mm."""
    latent_r2_train: FloatArray = field(default_factory=lambda: np.zeros(0))
    """(L,) R^2 of the affine map z -> true latent on the training trajectories."""
    latent_r2_unseen: FloatArray = field(default_factory=lambda: np.zeros(0))
    """(L,) 1 - MSE / Var_train of that same map on the unseen sessions' online estimates."""
    latent_r2_unseen_refit: FloatArray = field(default_factory=lambda: np.zeros(0))
    """(L,) R^2 of an affine map fitted to the unseen online estimates themselves."""
    train_trajectories: list[tuple[str, FloatArray]] = field(default_factory=list)
    """(name, (N, d) z) of every training session."""
    unseen_histories: list[list[tuple[float, FloatArray]]] = field(default_factory=list)
    """(t, Z) online estimates after each update, per unseen session (trend at M = shots)."""
    unseen_trajectories: list[tuple[str, FloatArray]] = field(default_factory=list)
    """(name, (n, d) z) of those estimates."""
    rejected: dict[str, int] = field(default_factory=dict)
    """Labelled grasps whose Trend update or fit diverged or left the trained range and was
    refused (rolled back), at M = shots: trend, context_only, hindsight_trend,
    ablation.<name>."""
    labelled: dict[str, int] = field(default_factory=dict)
    """Labelled grasps offered to each method of `rejected` (the fraction's denominator)."""
    seconds: dict[str, float] = field(default_factory=dict)
    """Wall time per phase, s."""


class Refusing(Protocol):
    """An adapter that counts the labelled grasps whose Trend fit it refused."""

    rejected: int


def _train_predictions(model: GraspModel, sessions: Sequence[Session]) -> Predictions:
    """The Trend model at every training grasp with its trained trajectory (F recomputed)."""
    trained = {t.name: t for t in model.sessions}
    d = model.trend_dim
    parts = []
    for s in sessions:
        z = trained[s.name].states[:, :d]
        f = model.features(s.images_mm, s.calibration)
        mu, sigma = model.predict(f, z, s.depths_mm[:, None])
        parts.append(Predictions(np.arange(len(s)), s.weights_g, mu[:, 0], sigma[:, 0]))
    return Predictions.concat(parts)


class SplitRunner:
    """Runs one split of the experiment (module docstring)."""

    def __init__(self, cfg: EvalConfig, fold: Fold, choose: Chooser, out: TextIO) -> None:
        self.cfg = cfg
        self.fold = fold
        self.split = fold.split
        self.train, self.unseen = fold.train, fold.unseen
        self.choose = choose
        self.out = out
        self.result = SplitResult(fold.split)
        self._noise = lambda e: noise_std_g(e, cfg.sim)

    def _timed(self, phase: str, t0: float, what: str = '') -> None:
        """Add the time since t0 to a phase and print a progress line."""
        dt = time.perf_counter() - t0
        self.result.seconds[phase] = self.result.seconds.get(phase, 0.0) + dt
        print(f'  split {self.split.index}: {phase}{what} {dt:.1f} s', file=self.out, flush=True)

    @contextmanager
    def _phase(self, phase: str, what: str = '') -> Iterator[None]:
        """Add the block's wall time to a phase and print a progress line (`_timed`)."""
        t0 = time.perf_counter()
        yield
        self._timed(phase, t0, what)

    def run(self) -> SplitResult:
        """Train, run every method and the closed loop, measure forgetting."""
        cfg, fold, tc = self.cfg, self.fold, replace(self.cfg.train, seed=self.split.seed)
        with self._phase('train_trend'):
            model = fold.model(tc)
        self.result.selection = model.selection
        fixed = tc.trained_as(model)  # the main model's inputs, picked once: no selection again
        with self._phase('train_no_trend'):
            base = fold.base(tc, model)
        before = _train_predictions(model, self.train)
        with self._phase('tune_competitors'):
            self.result.picked = self._tune(fixed)
            self.result.density_priors = {
                name: fit_density_prior(self.train, shape) for name, shape in METHOD_SHAPES.items()
            }
        with self._phase('prequential'):
            trend_f, base_f = self._features(model), self._features(base)
            self._prequential(trend_f, base_f)
        if self.split.index < cfg.ablation_splits:
            for name in cfg.ablations:
                with self._phase('train_ablations', f' ({name})'):
                    abl = fold.model(ABLATIONS[name](fixed))
                with self._phase('prequential_ablations'):
                    parts, adapters = self._online(self._features(abl))
                    self.result.ablation[name] = Predictions.concat(parts).scores()
                    self._refused(f'ablation.{name}', adapters)
            for name in cfg.inputs_ablation:
                self._inputs_row(name, tc, model, trend_f)
        if runs_closed_loop(cfg, self.split.index):
            with self._phase('closed_loop'):
                self._closed_loop(trend_f, base_f)
        after = _train_predictions(model, self.train)
        change = np.maximum(np.abs(after.mu - before.mu), np.abs(after.sigma - before.sigma))
        self.result.trend_max_abs_change_g = float(np.max(change))
        self.result.train_fit['trend'] = before.scores()
        self._latent(model)
        return self.result

    def _inputs_row(
        self, inputs: str, tc: TrainConfig, model: GraspModel, features: FeatureCache
    ) -> None:
        """The model-inputs ablation's row: online trend and hindsight of a model with inputs."""
        cfg = self.cfg
        if inputs == tc.model.inputs:
            self.result.inputs_train_s[inputs] = self.result.seconds['train_trend']
        else:
            t0 = time.perf_counter()
            itc = replace(tc, model=replace(tc.model, inputs=inputs))
            model = self.fold.model(itc)
            self.result.inputs_train_s[inputs] = time.perf_counter() - t0
            self._timed('train_inputs', t0, f' ({inputs})')
            features = self._features(model)
        with self._phase('prequential_inputs'):
            online, adapters = self._online(features)
            hindsight = [
                run_hindsight(
                    lambda _u: HindsightAdapter(features, EstimatorConfig()), s, cfg.shots
                )
                for s in self.unseen
            ]
            self.result.inputs[inputs] = {
                'online': Predictions.concat(online).scores(),
                'hindsight': Predictions.concat(hindsight).scores(),
            }
            self.result.rejected[f'inputs.{inputs}'] = sum(a.rejected for a in adapters)

    def _online(self, features: FeatureCache) -> tuple[list[Predictions], list[TrendAdapter]]:
        """``trend`` of a model on each unseen session at M = shots; its adapters."""
        adapters = [TrendAdapter(features, self.cfg.tracker) for _ in self.unseen]
        pairs = zip(self.unseen, adapters, strict=True)
        return [run_prequential(_given(a), s, self.cfg.shots) for s, a in pairs], adapters

    def _tune(self, tc: TrainConfig) -> Picked:
        """Train on an inner split of the training sessions, pick every competitor's grid.

        ``tc``: the main model's training with its inputs fixed (`TrainConfig.trained_as`).
        """
        cfg = self.cfg
        model, base, train, sessions = self.fold.inner(tc, cfg.tune_unseen)
        assert base is not None
        caches = FeatureCache.of(model, sessions), FeatureCache.of(base, sessions)
        return pick(*caches, sessions, cfg.shots, cfg.tracker, train)

    def _features(self, model: GraspModel) -> FeatureCache:
        """A feature cache of the model, filled with the unseen sessions' images."""
        return FeatureCache.of(model, self.unseen)

    def _prequential(self, model: FeatureCache, base: FeatureCache) -> None:
        cfg = self.cfg
        fits = [HindsightAdapter(model, EstimatorConfig()) for _ in self.unseen]
        hindsight = [
            run_hindsight(_given(a), s, 0) for a, s in zip(fits, self.unseen, strict=True)
        ]
        self._refused('hindsight_trend', fits)
        has_oracle = not self.fold.world.no_oracle
        oracle = [
            run_prequential(lambda u: SessionOracle(u, self._noise), s, 0)
            for s in (self.unseen if has_oracle else ())
        ]
        window = max(cfg.sweep)
        for m in cfg.sweep:
            scores: dict[str, Scores] = {}
            few: dict[str, Scores] = {}
            online, trends, finetunes, contexts = self._factories(model, base)
            for name, factory in online.items():
                parts = [run_prequential(factory, s, m) for s in self.unseen]
                scores[name] = Predictions.concat(parts).scores()
                if m == cfg.shots:
                    self.result.by_depth[name] = mae_by_depth(cfg.sim, self.unseen, parts)
            for name, factory in self._factories(model, base)[0].items():
                parts = [run_prequential(frozen(factory), s, m) for s in self.unseen]
                few[name] = _after(parts, window).scores()
            scores['hindsight_trend'] = _after(hindsight, m).scores()
            scores['physics_oracle'] = _after(oracle, m).scores() if has_oracle else ABSENT
            few['hindsight_trend'] = _after(hindsight, window).scores()
            few['physics_oracle'] = _after(oracle, window).scores() if has_oracle else ABSENT
            self.result.scores[m] = scores
            self.result.few_shot[m] = few
            if m == cfg.shots:
                self._finetune_forgetting(base.model, finetunes)
                self._refused('trend', trends)
                self._refused('context_only', contexts)
                self.result.unseen_histories = [a.history for a in trends]

    def _refused(self, name: str, adapters: Sequence[Refusing]) -> None:
        """Record the refused grasps of one method's adapters (one per unseen session)."""
        self.result.rejected[name] = sum(a.rejected for a in adapters)
        self.result.labelled[name] = sum(len(s) for s in self.unseen)

    def _factories(
        self, model: FeatureCache, base: FeatureCache
    ) -> tuple[
        dict[str, MethodFactory],
        list[TrendAdapter],
        list[FinetuneAdapter],
        list[ContextOnlyAdapter],
    ]:
        """The prequential methods, and lists collecting the trend/finetune/context adapters."""
        made = method_factories(
            self.cfg, model, base, self.result.picked, self.result.density_priors
        )
        trends: list[TrendAdapter] = []
        finetunes: list[FinetuneAdapter] = []
        contexts: list[ContextOnlyAdapter] = []

        def kept(name: str, into: list[Any]) -> MethodFactory:
            def make(u: Unlabelled) -> Adapter:
                adapter = made[name](u)
                into.append(adapter)
                return adapter

            return make

        collected: dict[str, list[Any]] = {'trend': trends, 'finetune': finetunes}
        collected['context_only'] = contexts
        factories = {**made, **{name: kept(name, into) for name, into in collected.items()}}
        return factories, trends, finetunes, contexts

    def _finetune_forgetting(self, base: GraspModel, adapters: Sequence[FinetuneAdapter]) -> None:
        feats = [base.features(s.images_mm, s.calibration) for s in self.train]
        y = np.concatenate([s.weights_g for s in self.train])
        preds = [
            base.predict(f, None, s.depths_mm[:, None])
            for f, s in zip(feats, self.train, strict=True)
        ]
        mu0 = np.concatenate([mu[:, 0] for mu, _ in preds])
        sigma0 = np.concatenate([sigma[:, 0] for _, sigma in preds])
        self.result.train_fit['no_trend'] = Scores.of(y, mu0, sigma0)
        mae0 = float(np.mean(np.abs(y - mu0)))
        changes = []
        for a in adapters:
            mu = np.concatenate(
                [
                    a.predict_batch(np.asarray(f, np.float64), s.depths_mm[:, None])[0][:, 0]
                    for f, s in zip(feats, self.train, strict=True)
                ]
            )
            changes.append(float(np.mean(np.abs(y - mu))) - mae0)
        self.result.finetune_train_mae_change_g = float(np.mean(changes))

    def _closed_loop(self, model: FeatureCache, base: FeatureCache) -> None:
        cfg = self.cfg
        lo, hi = cfg.sim.depth_min_mm, cfg.sim.depth_max_mm
        candidates = np.linspace(lo, hi, cfg.num_candidates)
        fixed = best_fixed_depth(self.train, candidates, cfg.target, cfg.tolerance)
        self.result.fixed_depth_mm = float(candidates[fixed])
        runs: dict[str, list[ClosedLoopRun]] = {p: [] for p in POLICIES}
        for index, session in zip(self.split.unseen, self.unseen, strict=True):
            cal = session.calibration  # the environment's cell: its calibration
            factories = self._factories(model.at(cal), base.at(cal))[0]
            unlabelled = _closed_loop_inputs(index, cal)
            env = self.fold.world.environment(cfg.sim, index)
            for name in POLICIES:
                if not self._runs(name):
                    continue
                cell = self.fold.cell(env, cfg.sim)
                policy: Policy = (
                    FixedDepthPolicy(fixed)
                    if name == 'fixed_depth'
                    else PredictivePolicy(_adapter(name, factories, unlabelled, cell), self.choose)
                )
                runs[name].append(
                    run_closed_loop(
                        cell,
                        policy,
                        candidates,
                        cfg.closed_loop_grasps,
                        cfg.target,
                        cfg.tolerance,
                        warmup=cfg.shots,
                    )
                )
            self._packs(env, factories, unlabelled)
        for name, rs in runs.items():
            if not rs:  # no oracle in the world, or not asked for: NaN, null in the report
                nan = float('nan')
                self.result.closed_loop[name] = self.result.closed_loop_mae_to_target_g[name] = nan
                self.result.plant[name] = {k: nan for k in ('cv', 'giveaway_g', 'underfill_rate')}
                continue
            self.result.closed_loop[name] = ClosedLoopRun.pooled_rate(rs)
            w = np.concatenate([r.weights_g[r.warmup :] for r in rs])
            self.result.closed_loop_mae_to_target_g[name] = float(np.abs(w - cfg.target).mean())
            self.result.plant[name] = plant_metrics(w, cfg.target, cfg.tolerance)

    def _runs(self, name: str) -> bool:
        """Whether the closed loop and the packs run policy ``name``.

        Not the oracle in a world without one; only ``EvalConfig.closed_loop_policies`` where
        those are given.
        """
        if name == 'physics_oracle' and self.fold.world.no_oracle:
            return False
        wanted = self.cfg.closed_loop_policies
        return wanted is None or name in wanted

    def _packs(
        self, env: Environment, factories: dict[str, MethodFactory], unlabelled: Unlabelled
    ) -> None:
        """One lot of packs per `PACK_METHODS` method and `PACK_MODES` mode in ``env``."""
        cfg = self.cfg
        candidates = np.linspace(cfg.sim.depth_min_mm, cfg.sim.depth_max_mm, cfg.pack_candidates)
        for mode in PACK_MODES:
            rule = cfg.pack_config(topups=mode == 'topup')
            got = self.result.packs.setdefault(mode, {})
            for name in PACK_METHODS:
                if not self._runs(name):
                    continue
                cell = self.fold.cell(env, cfg.sim)
                adapter = _adapter(name, factories, unlabelled, cell)
                run = run_packs(cell, adapter, candidates, rule, cfg.lot_packs, cfg.shots)
                got.setdefault(name, []).append(run)

    def _latent(self, model: GraspModel) -> None:
        d = model.trend_dim
        trained = {t.name: t for t in model.sessions}
        z_train = [trained[s.name].states[:, :d] for s in self.train]
        self.result.train_trajectories = [
            (s.name, z) for s, z in zip(self.train, z_train, strict=True)
        ]
        lat = [s.latent for s in self.train]
        if d == 0 or any(x is None for x in lat):
            return
        x, y = np.concatenate(z_train), np.concatenate([x for x in lat if x is not None])
        w = fit_affine(x, y)
        self.result.latent_r2_train = r2_of(apply_affine(w, x), y)
        zs, ys = [], []
        for s, history in zip(self.unseen, self.result.unseen_histories, strict=True):
            z = np.stack([state[:d] for _, state in history]).reshape(-1, d)
            self.result.unseen_trajectories.append((s.name, z))
            if s.latent is not None and len(z):
                at = np.searchsorted(s.times_s, [t for t, _ in history], side='right') - 1
                zs.append(z)
                ys.append(s.latent[at])
        if zs:
            zu, yu = np.concatenate(zs), np.concatenate(ys)
            mse = np.mean((apply_affine(w, zu) - yu) ** 2, axis=0)
            self.result.latent_r2_unseen = 1.0 - mse / y.var(axis=0)
            self.result.latent_r2_unseen_refit = linear_r2(zu, yu)


def method_factories(
    cfg: EvalConfig,
    model: FeatureCache,
    base: FeatureCache | None,
    picked: Picked,
    priors: Mapping[str, DensityPrior],
) -> dict[str, MethodFactory]:
    """The factory of each `PREQUENTIAL_METHODS` method, in that order.

    Over the Trend model ``model`` and the no-trend ``base`` (None: only the methods over the
    Trend model), with the hyperparameters ``picked``; the volume x density methods with their
    population ``priors`` (one without a prior is left out). `trendid spread` runs a few.
    """
    static_cfg = replace(cfg.tracker, static=True)
    tuned = replace(cfg.tracker, noise_scale=picked.noise_scale)
    unit = model.model.config.time_unit_s

    def gain(name: str, make: MethodFactory, learn_shots: bool = True) -> MethodFactory:
        g = picked.gain.get(name, GainConfig())
        return lambda u: GainAdapter(make(u), g, unit, learn_shots)

    def density(prior: DensityPrior, dc: DensityConfig) -> MethodFactory:
        return lambda u: VolumeDensityAdapter.for_inputs(u, prior, dc, unit)

    out: dict[str, MethodFactory] = {
        'trend': lambda _u: TrendAdapter(model, cfg.tracker),
        'trend_tuned': lambda _u: TrendAdapter(model, tuned),
        'trend_ekf': lambda _u: TrendGainAdapter(model, picked.joint['trend_ekf']),
        'trend_ekf_gain': lambda _u: TrendGainAdapter(model, picked.joint['trend_ekf_gain']),
        'trend_gain': gain('trend_gain', lambda _u: TrendAdapter(model, cfg.tracker), False),
        'static_trend': lambda _u: TrendAdapter(model, static_cfg, online=False),
        'trend_autotune': gain('trend_autotune', lambda _u: PopulationTrendAdapter(model)),
        'context_only': lambda _u: ContextOnlyAdapter(model, picked.context),
    }
    if base is not None:
        b = base
        out['no_trend'] = lambda _u: NoTrendAdapter(b)
        out['finetune'] = lambda _u: FinetuneAdapter(b, picked.finetune)
        out['autotune'] = gain('autotune', lambda _u: NoTrendAdapter(b))
        out['rls_affine'] = lambda _u: RlsAffineAdapter(NoTrendAdapter(b), picked.rls)
    for name, prior in priors.items():
        out[name] = density(prior, picked.density.get(name, DensityConfig()))
    return {name: out[name] for name in PREQUENTIAL_METHODS if name in out}


def mae_by_depth(
    sim: SimConfig, sessions: Sequence[Session], parts: Sequence[Predictions]
) -> list[float]:
    """MAE (g) in each of `DEPTH_BINS` equal bins of the depth range (NaN: no grasp).

    ``parts``: one session's predictions each.
    """
    edges = np.linspace(sim.depth_min_mm, sim.depth_max_mm, DEPTH_BINS + 1)
    depth = np.concatenate([s.depths_mm[p.index] for s, p in zip(sessions, parts, strict=True)])
    err = np.concatenate([np.abs(p.y - p.mu) for p in parts])
    k = np.clip(np.searchsorted(edges, depth, side='right') - 1, 0, DEPTH_BINS - 1)
    return [
        float(err[k == b].mean()) if np.any(k == b) else float('nan') for b in range(DEPTH_BINS)
    ]


def runs_closed_loop(cfg: EvalConfig, split: int) -> bool:
    """True if split ``split`` (0-based) runs the closed loop (`EvalConfig.closed_loop_splits`)."""
    return cfg.closed_loop_splits is None or split < cfg.closed_loop_splits


def with_closed_loop(results: Sequence[SplitResult]) -> list[SplitResult]:
    """The splits that ran the closed loop (all but those past `closed_loop_splits`)."""
    return [r for r in results if r.closed_loop]


def plant_metrics(weights_g: FloatArray, target_g: float, tol_g: float) -> dict[str, float]:
    """What a food plant reads off its checkweigher, over delivered weights w (n,).

    cv = std(w) / mean(w), give-away = mean(max(w - target, 0)) g (product given above the
    target, averaged over all grasps), under-fill rate = mean(1[w < target - tol]).
    """
    w = np.asarray(weights_g, dtype=np.float64)
    return {
        'cv': float(w.std() / w.mean()),
        'giveaway_g': float(np.maximum(w - target_g, 0.0).mean()),
        'underfill_rate': float(np.mean(w < target_g - tol_g)),
    }


def _closed_loop_inputs(index: int, calibration: CellCalibration | None) -> Unlabelled:
    """What a method knows of a closed-loop environment before it starts: name, calibration.

    The calibration (camera scale, floor, footprint) is what the cell's parameters say.
    """
    empty = np.zeros(0)
    return Unlabelled(
        f'closed_loop_{index}',
        {},
        np.zeros((0, 1, 1), np.float32),
        empty,
        empty,
        None,
        None,
        calibration,
    )


def _adapter(
    name: str, factories: dict[str, MethodFactory], unlabelled: Unlabelled, cell: Cell
) -> Adapter:
    """Method ``name``'s adapter in a closed-loop cell: the cell's own oracle for the oracle."""
    if name == 'physics_oracle':
        return CellOracle(cast(OracleCell, cell))
    return factories[name](unlabelled)


def _given(adapter: Adapter) -> MethodFactory:
    """A factory that hands out this one adapter."""
    return lambda _inputs: adapter


def _after(parts: Sequence[Predictions], shots: int) -> Predictions:
    """The predictions of grasps i >= shots of each session, pooled."""
    kept = []
    for p in parts:
        sel = p.index >= shots
        kept.append(Predictions(p.index[sel], p.y[sel], p.mu[sel], p.sigma[sel]))
    return Predictions.concat(kept)


DIVERGED_NOTE = (
    'diverged: labelled grasps whose Trend update or fit was refused (it diverged or left the '
    'trained range; the method predicted from its last good posterior) / grasps offered'
)
"""What the tables' ``diverged`` column counts."""


def refusal_key(row: str) -> str:
    """The `SplitResult.rejected` key of a table row (``abl:<name>`` -> ``ablation.<name>``)."""
    return f'ablation.{row[4:]}' if row.startswith('abl:') else row


def diverged_cell(results: Sequence[SplitResult], row: str) -> str:
    """``refused/offered`` over the splits that ran the row, '' when nothing was refused."""
    key = refusal_key(row)
    refused = sum(r.rejected.get(key, 0) for r in results)
    offered = sum(r.labelled.get(key, 0) for r in results)
    return f'{refused}/{offered}' if refused else ''


def _pm_or_value(values: list[float]) -> str:
    """``mean +- std`` over several splits, the value of one."""
    return format_pm(values) if len(values) > 1 else f'{values[0]:.3f}'


def _score_cells(
    scores: Sequence[Scores], cell: Callable[[list[float]], str] = format_pm
) -> list[str]:
    """The MAE, NLL and coverage90 cells of a row over ``scores`` (one per split)."""
    return [cell([getattr(x, k) for x in scores]) for k in ('mae_g', 'nll', 'coverage90')]


def print_split(result: SplitResult, shots: int, out: TextIO) -> None:
    """One split's rows: the methods at M = shots, ablations, closed loop, forgetting."""
    s = result.split
    table = Table(
        f'split {s.index} (unseen sessions {list(s.unseen)}, seed {s.seed}), M = {shots}',
        ('MAE g', 'NLL', 'cover90', 'diverged'),
        out,
        width=12,
    )
    rows = [*result.scores[shots].items(), *((f'abl:{k}', v) for k, v in result.ablation.items())]
    for name, sc in rows:
        table.row(name, [*_score_cells([sc], _pm_or_value), diverged_cell([result], name)])
    if any(result.rejected.values()):
        print(DIVERGED_NOTE, file=out)
    print_inputs({k: [v] for k, v in result.inputs.items()}, result.inputs_train_s, out)
    if result.selection is not None:
        print(f'model inputs: {result.selection.summary()}', file=out)
    cl = '  '.join(f'{k} {v:.3f}' for k, v in result.closed_loop.items())
    print(f'closed-loop success: {cl}', file=out)
    print(
        f'forgetting: trend max |change| {result.trend_max_abs_change_g:.3g} g, '
        f'finetune train MAE change {result.finetune_train_mae_change_g:+.3f} g',
        file=out,
    )
    print(f'seconds: {seconds_line(result.seconds)}', file=out, flush=True)


def print_inputs(
    rows: dict[str, list[dict[str, Scores]]], train_s: dict[str, float], out: TextIO
) -> None:
    """The model-inputs ablation: online trend and hindsight per model input.

    Mean +- std over splits where there are several.
    """
    if not rows:
        return
    table = Table(
        'model inputs (the Trend model seeing cnn: F(x), volume: V(a_k), both; auto: picked on '
        'held-out training sessions), M = shots',
        ('online MAE g', 'online NLL', 'cover90', 'hindsight MAE g', 'train s'),
        out,
        width=22,
    )

    for name, got in rows.items():
        on, hs = [g['online'] for g in got], [g['hindsight'] for g in got]
        cells = [*_score_cells(on, _pm_or_value), _pm_or_value([x.mae_g for x in hs])]
        table.row(f'in:{name}', [*cells, f'{train_s[name]:.1f}'])


def print_summary(results: Sequence[SplitResult], shots: int, out: TextIO) -> None:
    """Mean +- std over splits of every method, ablation and closed-loop policy."""
    table = Table(
        f'summary over {len(results)} split(s), M = {shots} (mean +- std over splits)',
        ('MAE g', 'NLL', 'cover90', 'diverged'),
        out,
        width=22,
    )
    for name in METHODS:
        sc = [r.scores[shots][name] for r in results]
        table.row(name, [*_score_cells(sc), diverged_cell(results, name)])
    for name in results[0].ablation:
        got = [r for r in results if name in r.ablation]
        sc = [r.ablation[name] for r in got]
        table.row(f'abl:{name}', [*_score_cells(sc), diverged_cell(got, f'abl:{name}')])
    if any(any(r.rejected.values()) for r in results):
        print(DIVERGED_NOTE, file=out)
    rows = {
        name: [r.inputs[name] for r in results if name in r.inputs] for name in results[0].inputs
    }
    train_s = {
        name: float(np.mean([r.inputs_train_s[name] for r in results if name in r.inputs]))
        for name in rows
    }
    print_inputs(rows, train_s, out)
    closed = with_closed_loop(results)
    if not closed:
        print('\nclosed loop: not run (closed_loop_splits 0)', file=out, flush=True)
        return
    cl = Table(
        'closed loop (grasps after the shots; plant: cv = std/mean, give-away = mean g above '
        'target, under-fill = fraction below target - tol)',
        ('success rate', '|w - target| g', 'cv', 'give-away g', 'under-fill'),
        out,
        width=16,
    )
    for name in POLICIES:
        plant = [r.plant[name] for r in closed]
        cl.row(
            name,
            [
                format_pm([r.closed_loop[name] for r in closed]),
                format_pm([r.closed_loop_mae_to_target_g[name] for r in closed]),
                f'{np.mean([p["cv"] for p in plant]):.3f}',
                f'{np.mean([p["giveaway_g"] for p in plant]):.3f}',
                f'{np.mean([p["underfill_rate"] for p in plant]):.3f}',
            ],
        )
