"""`run_spread`: how much the ranking depends on the training seed, and a shape-shift test.

Two experiments on the simulator, cheaper than `trendid evaluate` (only the strongest
competitors, only their grids):

``seeds``: the same held-out splits as `trendid evaluate` (same dataset, `make_splits`
seeds); per split the competitors' grids are picked once on its inner split of the training
sessions (as `tuning` does, inner model seed = split seed + 1000); then the Trend model is
trained with ``train_seeds`` seeds (split seed + 100 k, k = 0.. : k = 0 is the evaluation's
own model) and ``trend``, ``trend_autotune`` and ``context_only`` are scored by the
prequential protocol at M = shots on the split's unseen sessions. Per seed k the scores are
pooled per split and averaged over splits; the spread is the population std over seeds of
those averages (``*_seed_std``), beside the std over splits (``*_split_std``, mean over
seeds) for scale.

``shape``: a new end effector, the midpoint of the training grippers' span in every
parameter (`shape_gripper`: footprint, capture efficiency eta_f and capacity C_f). The
capacity sets where the weight saturates with depth, E[w] = rho eta C (1 - exp(-V(a) / C)),
so the change is a change of the curve's shape over depth, which a gain on the prediction
cannot express. The models train on the whole default dataset (the three factories'
grippers); unseen: sessions of another simulator seed with factories f1..f3 and f4 (the new
gripper) dealt in balanced rounds; ``f4`` scores the new gripper's sessions, ``known`` the
others of the same draw (the control); ``draws.<sim seed>.f4``: the new gripper's sessions
of ``shape_draws`` draws (simulator seeds shape_sim_seed + 0, 1, ..), the same models.
Methods: ``trend``, ``trend_autotune``, ``autotune``,
``context_only``, ``no_trend``; grids picked on an inner split of the training sessions;
``train_seeds`` training seeds; MAE by executed depth (``by_depth``, as the evaluation's).

Nothing here is tuned on unseen sessions, and the new gripper is fixed by the rule above
before any run.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import TextIO

import numpy as np

from trendid_ros.core.metrics import Scores
from trendid_ros.core.model import TrainConfig
from trendid_ros.core.session import Session
from trendid_ros.core.sim import GRIPPERS, GripperSpec, SimConfig
from trendid_ros.evaluation.adapters import FeatureCache, NoTrendAdapter
from trendid_ros.evaluation.competitors import PopulationTrendAdapter
from trendid_ros.evaluation.config import EvalConfig
from trendid_ros.evaluation.experiment import mae_by_depth, method_factories
from trendid_ros.evaluation.harness import Fold, Harness, Split
from trendid_ros.evaluation.prequential import MethodFactory, Predictions, run_prequential
from trendid_ros.evaluation.report import JsonValue, machine_info
from trendid_ros.evaluation.tuning import Picked, pick_context, pick_gains

SEED_METHODS = ('trend', 'trend_autotune', 'context_only')
"""Methods of the seed spread: ours and the two strongest competitors of the evaluation."""
SHAPE_METHODS = ('trend', 'trend_autotune', 'autotune', 'context_only', 'no_trend')
"""Methods of the shape-shift test."""
SEED_STEP = 100
"""Training seed k of a split is split seed + SEED_STEP k."""


@dataclass(frozen=True)
class SpreadConfig:
    """Options of `run_spread`."""

    eval: EvalConfig = field(default_factory=EvalConfig)
    """Dataset, splits, shots, training, tracker: the evaluation's (same splits)."""
    train_seeds: int = 3
    """Training seeds per split (and of the shape test)."""
    seed_splits: int = 5
    """Splits of the seed spread (the evaluation's first ones)."""
    shape_sim_seed: int = 11
    """Simulator seed of the shape test's unseen sessions."""
    shape_sessions_per_material: int = 16
    """Unseen sessions per material of the shape test (factories dealt in rounds of 4: a quarter
    are the new gripper's)."""
    shape_draws: int = 3
    """Draws of the shape test's unseen sessions: simulator seeds shape_sim_seed + 0, 1, ..
    (the first also scores the known grippers and the depth bins)."""
    smoke: bool = False
    """A smoke run (`quick`): its figures are not results."""

    def __post_init__(self) -> None:
        if self.train_seeds < 1 or not 1 <= self.seed_splits <= self.eval.splits:
            raise ValueError(
                f'need train_seeds >= 1 and 1 <= seed_splits <= {self.eval.splits}, got '
                f'{self.train_seeds}, {self.seed_splits}'
            )
        if self.shape_draws < 1:
            raise ValueError(f'shape_draws must be >= 1, got {self.shape_draws}')
        if self.shape_sessions_per_material < 4:
            raise ValueError('shape_sessions_per_material must be >= 4 (one round of f1..f4)')

    def quick(self) -> SpreadConfig:
        """Smoke variant: the evaluation's quick data, 2 seeds, 1 split."""
        ev = self.eval.quick()
        return replace(
            self,
            eval=ev,
            train_seeds=2,
            seed_splits=1,
            shape_sessions_per_material=4,
            shape_draws=2,
            smoke=True,
        )


def shape_gripper(grippers: Sequence[GripperSpec] = GRIPPERS) -> GripperSpec:
    """The midpoint of the grippers' span in every parameter (module docstring)."""

    def mid(values: Sequence[float]) -> float:
        return 0.5 * (min(values) + max(values))

    return GripperSpec(
        length_mm=mid([g.length_mm for g in grippers]),
        width_mm=mid([g.width_mm for g in grippers]),
        efficiency=mid([g.efficiency for g in grippers]),
        capacity_mm3=mid([g.capacity_mm3 for g in grippers]),
    )


def _pick(
    trend: FeatureCache, base: FeatureCache | None, sessions: Sequence[Session], shots: int
) -> Picked:
    """The gain grids (replayed, as `tuning.pick`) and the context window, by inner NLL."""
    bases: dict[str, tuple[MethodFactory, bool]] = {
        'trend_autotune': (lambda _u: PopulationTrendAdapter(trend), True),
    }
    if base is not None:
        bases['autotune'] = (lambda _u: NoTrendAdapter(base), True)
    gains, _ = pick_gains(bases, sessions, shots, trend.model.config.time_unit_s)
    return Picked(gains, context=pick_context(trend, sessions, shots)[0])


def _factories(
    cfg: EvalConfig, trend: FeatureCache, base: FeatureCache | None, picked: Picked
) -> dict[str, MethodFactory]:
    """The evaluation's `SEED_METHODS` and (with ``base``) `SHAPE_METHODS`."""
    made = method_factories(cfg, trend, base, picked, {})
    return {m: made[m] for m in dict.fromkeys((*SEED_METHODS, *SHAPE_METHODS)) if m in made}


def _tuned(fold: Fold, tc: TrainConfig, cfg: EvalConfig, with_base: bool) -> Picked:
    """Grids picked on an inner split of the training sessions (`Fold.inner`)."""
    model, base, _, held = fold.inner(tc, cfg.tune_unseen, with_base)
    return _pick(
        FeatureCache.of(model, held),
        None if base is None else FeatureCache.of(base, held),
        held,
        cfg.shots,
    )


def _scores(parts: Sequence[Predictions]) -> dict[str, float]:
    sc: Scores = Predictions.concat(parts).scores()
    return {'mae_g': sc.mae_g, 'nll': sc.nll, 'coverage90': sc.coverage90}


def _row(
    methods: dict[str, MethodFactory],
    sessions: Sequence[Session],
    shots: int,
    out: TextIO,
    label: str,
    by_depth: tuple[SimConfig, dict[str, list[list[float]]]] | None = None,
) -> dict[str, dict[str, float]]:
    """Each method's pooled prequential scores on ``sessions``, printed as one progress line.

    ``by_depth`` (sim, bins): each method's `mae_by_depth` appended to ``bins[method]``.
    """
    row = {}
    for name, f in methods.items():
        parts = [run_prequential(f, s, shots) for s in sessions]
        row[name] = _scores(parts)
        if by_depth is not None:
            by_depth[1].setdefault(name, []).append(mae_by_depth(by_depth[0], sessions, parts))
    cells = '  '.join(f'{m} {row[m]["mae_g"]:.3f}/{row[m]["nll"]:.3f}' for m in row)
    print(f'  {label}: {cells}', file=out, flush=True)
    return row


def _summary(per_seed: list[dict[str, dict[str, float]]], methods: Sequence[str]) -> JsonValue:
    """Per method and metric: mean over seeds, std over seeds, each seed's value."""
    out: dict[str, JsonValue] = {}
    for m in methods:
        row: dict[str, JsonValue] = {}
        for key in ('mae_g', 'nll', 'coverage90'):
            v = np.array([s[m][key] for s in per_seed])
            row[key] = float(v.mean())
            row[f'{key}_seed_std'] = float(v.std())
            row[f'{key}_seeds'] = [float(x) for x in v]
        out[m] = row
    return out


def run_seeds(cfg: SpreadConfig, out: TextIO, harness: Harness) -> JsonValue:
    """The ``seeds`` section (module docstring)."""
    ev = cfg.eval
    folds = harness.splits(ev, cfg.seed_splits)
    splits = [f.split for f in folds]
    # scores[k][split][method]
    scores: list[list[dict[str, dict[str, float]]]] = [[] for _ in range(cfg.train_seeds)]
    for fold in folds:
        t0 = time.perf_counter()
        split, unseen = fold.split, fold.unseen
        tc = replace(ev.train, seed=split.seed)
        picked = _tuned(fold, tc, ev, with_base=False)
        for k in range(cfg.train_seeds):
            model = fold.model(replace(tc, seed=split.seed + SEED_STEP * k))
            methods = _factories(ev, FeatureCache.of(model, unseen), None, picked)
            label = f'seeds: split {split.index} seed {k}'
            scores[k].append(_row(methods, unseen, ev.shots, out, label))
        print(f'  seeds: split {split.index} {time.perf_counter() - t0:.0f} s', file=out)
    per_seed = [
        {
            m: {key: float(np.mean([r[m][key] for r in rows])) for key in rows[0][m]}
            for m in rows[0]
        }
        for rows in scores
    ]
    summary = _summary(per_seed, SEED_METHODS)
    assert isinstance(summary, dict)
    for m in SEED_METHODS:
        entry = summary[m]
        assert isinstance(entry, dict)
        for key in ('mae_g', 'nll'):
            entry[f'{key}_split_std'] = float(
                np.mean([np.std([r[m][key] for r in rows]) for rows in scores])
            )
    wins = [
        float(
            np.mean(
                [
                    r['trend']['nll'] < min(r['trend_autotune']['nll'], r['context_only']['nll'])
                    for r in rows
                ]
            )
        )
        for rows in scores
    ]
    return {
        'splits': len(splits),
        'train_seeds': cfg.train_seeds,
        'seed_offsets': [SEED_STEP * k for k in range(cfg.train_seeds)],
        'methods': summary,
        'trend_best_nll_fraction_seeds': wins,
        'per_split': [
            {str(s.index): scores[k][i] for i, s in enumerate(splits)}
            for k in range(cfg.train_seeds)
        ],
    }


def _shape_unseen(
    cfg: SpreadConfig, harness: Harness, gripper: GripperSpec, draw: int = 0
) -> list[Session]:
    sim = replace(
        cfg.eval.sim,
        seed=cfg.shape_sim_seed + draw,
        sessions_per_material=cfg.shape_sessions_per_material,
        grippers=(*GRIPPERS, gripper),
        n_factories=len(GRIPPERS) + 1,
    )
    return harness.dataset(sim)


def run_shape(cfg: SpreadConfig, out: TextIO, harness: Harness) -> JsonValue:
    """The ``shape`` section (module docstring)."""
    ev = cfg.eval
    gripper = shape_gripper()
    seed = ev.seed * 1000 + 500
    everything = tuple(range(len(harness.dataset(ev.sim))))
    fold = harness.fold(ev.sim, Split(0, everything, (), seed))
    train = fold.train
    unseen = _shape_unseen(cfg, harness, gripper)
    new = f'f{len(GRIPPERS) + 1}'
    groups: dict[str, list[Session]] = {
        'f4': [s for s in unseen if s.name.startswith(f'{new}_')],
        'known': [s for s in unseen if not s.name.startswith(f'{new}_')],
    }
    tc = replace(ev.train, seed=seed)
    picked = _tuned(fold, tc, ev, with_base=True)
    extra = {
        cfg.shape_sim_seed + i: [
            s for s in _shape_unseen(cfg, harness, gripper, i) if s.name.startswith(f'{new}_')
        ]
        for i in range(1, cfg.shape_draws)
    }
    per_seed: dict[str, list[dict[str, dict[str, float]]]] = {g: [] for g in groups}
    draws = {cfg.shape_sim_seed: per_seed['f4'], **{k: [] for k in extra}}
    depth: dict[str, dict[str, list[list[float]]]] = {g: {} for g in groups}
    for k in range(cfg.train_seeds):
        t0 = time.perf_counter()
        model = fold.model(replace(tc, seed=seed + SEED_STEP * k))
        base = fold.base(replace(tc, seed=seed + SEED_STEP * k), model)
        for g, sessions in groups.items():
            caches = FeatureCache.of(model, sessions), FeatureCache.of(base, sessions)
            methods = _factories(ev, *caches, picked)
            label = f'shape: {g} seed {k}'
            binned = (ev.sim, depth[g])
            per_seed[g].append(_row(methods, sessions, ev.shots, out, label, binned))
        for sim_seed, sessions in extra.items():
            caches = FeatureCache.of(model, sessions), FeatureCache.of(base, sessions)
            methods = _factories(ev, *caches, picked)
            label = f'shape: f4 of draw {sim_seed} seed {k}'
            draws[sim_seed].append(_row(methods, sessions, ev.shots, out, label))
        print(f'  shape: seed {k} {time.perf_counter() - t0:.0f} s', file=out)
    edges = np.linspace(ev.sim.depth_min_mm, ev.sim.depth_max_mm, 4)
    return {
        'gripper': {
            'length_mm': gripper.length_mm,
            'width_mm': gripper.width_mm,
            'efficiency': gripper.efficiency,
            'capacity_mm3': gripper.capacity_mm3,
        },
        'sim_seed': cfg.shape_sim_seed,
        'sessions': {g: len(s) for g, s in groups.items()},
        'train_sessions': len(train),
        'train_seeds': cfg.train_seeds,
        'picked': {
            **{n: {'q_v': c.q_v, 'q_g': c.q_g, 'p0': c.p0} for n, c in picked.gain.items()},
            'context_only': {'window': float(picked.context.window)},
        },
        **{g: _summary(per_seed[g], SHAPE_METHODS) for g in groups},
        'draws': {
            str(k): {
                'f4_sessions': len(extra.get(k, groups['f4'])),
                'f4': _summary(v, SHAPE_METHODS),
            }
            for k, v in draws.items()
        },
        'by_depth': {
            'edges_mm': [float(e) for e in edges],
            **{
                g: {m: [float(x) for x in np.nanmean(v, axis=0)] for m, v in d.items()}
                for g, d in depth.items()
            },
        },
    }


SMOKE_NOTE = 'SMOKE RUN (--quick): checks that it runs; its figures are not results'
"""Stored in a smoke run's report (``smoke_run``)."""


def run_spread(
    cfg: SpreadConfig,
    out: TextIO,
    sections: Sequence[str] = ('seeds', 'shape'),
    harness: Harness | None = None,
) -> dict[str, JsonValue]:
    """The report: ``seeds`` and ``shape`` (module docstring), machine, timings."""
    harness = harness or Harness()
    runs: dict[str, Callable[[SpreadConfig, TextIO, Harness], JsonValue]] = {
        'seeds': run_seeds,
        'shape': run_shape,
    }
    report: dict[str, JsonValue] = {'smoke_run': SMOKE_NOTE if cfg.smoke else ''}
    report['machine'] = machine_info()
    timings: dict[str, JsonValue] = {}
    for name in sections:
        t0 = time.perf_counter()
        print(f'{name}:', file=out, flush=True)
        report[name] = runs[name](cfg, out, harness)
        timings[f'{name}_s'] = time.perf_counter() - t0
    report['timings'] = timings
    return report
