"""`trendid evaluate-lots`: lot changes and recurring lots on held-out simulated environments.

Per split of `trendid evaluate` (same splits, seeds and training): train the Trend model on
the split's training sessions; its held-out environments are the split's unseen sessions plus
extra recurring and novel ones (`lot_envs`), each played offline for ``grasps`` grasps at
uniform random depths (with the split's features).

1. Lot changes: the lots are paired back to back (the second starts ``gap_s`` after the first
   ends, stamps continuing, a different factory and material where possible) and played
   through a `LotTracker` per mode (`MODES`): ``announced`` (new_lot at the change, today's
   ~/reset_trend), ``no_reset`` (today's node, nobody resets), ``detect`` (the detector,
   population prior), ``detect_library`` (detector + library seeded by the training
   sessions), ``announced_library``. Every grasp is predicted before it is learnt
   (prequential); the MAE over the new lot's grasps j >= ``skip`` is pooled over pairs.
   Detection delay = the new lot's grasps weighed when the detector fires (1 = its first).
2. False alarms: every lot alone (ordinary drift, no lot change) through the detector modes;
   alarms per 1000 grasps. The ``sensitivity`` sweep repeats 1 and 2 for detect_library over
   ``thresholds``.
3. Recurrence: each environment in closed loop from its first grasp (M = 0, no shots), the
   node's policy (max P(|w - target| <= tol) over K candidates), a `LotTracker` from the
   population prior (``population``: today's cold start) or from the mixture over the
   training library (``library``); success rate and prediction MAE |w - mu(chosen depth)|
   over the first ``skip`` grasps vs after them, for recurring and unseen (novel)
   environments separately.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any, TextIO

import numpy as np

from trendid_ros.core.lots import (
    LotConfig,
    LotLibrary,
    LotRecord,
    LotTracker,
    library_from_model,
)
from trendid_ros.core.model import GraspModel
from trendid_ros.core.model.errors import TrendDivergedError
from trendid_ros.core.policy import choose_depth
from trendid_ros.evaluation.closed_loop import Cell
from trendid_ros.evaluation.config import EvalConfig
from trendid_ros.evaluation.harness import Fold, Harness, Split
from trendid_ros.evaluation.lot_envs import (
    Environment,
    LotData,
    pair_up,
    play_offline,
    split_environments,
)
from trendid_ros.evaluation.report import (
    Table,
    machine_info,
    print_targets,
    seconds_line,
    timed,
)

MODES = ('announced', 'no_reset', 'detect', 'detect_library', 'announced_library')
"""Lot-change rows: (announce at the change, detect, library)."""
_MODE = {
    'announced': (True, False, False),
    'no_reset': (False, False, False),
    'detect': (False, True, False),
    'detect_library': (False, True, True),
    'announced_library': (True, False, True),
}
COSTLY = 1.2
"""A lot change is *costly* when not resetting makes the new lot's MAE after its first grasps
at least this many times the announced reset's (the pair's no_reset vs announced rows)."""
DETECTORS = ('detect', 'detect_library')
"""Modes with the detector on (false alarms)."""
POLICIES = ('population', 'library', 'library_local')
"""Closed-loop starts of a new lot: the population prior, the training library, the training
library plus one earlier lot of the same kind (factory, material, condition) in this cell."""
SMOKE_NOTE = 'SMOKE RUN (--quick): checks that the evaluation runs; its figures are not results.'


@dataclass(frozen=True)
class LotEvalConfig:
    """Every option of the lot evaluation."""

    eval: EvalConfig = field(default_factory=EvalConfig)
    """Dataset, splits, seeds, training, tracker, closed-loop target (as `trendid evaluate`)."""
    lots: LotConfig = field(default_factory=LotConfig)
    """The detector and the mixture prior under test."""
    recurring: int = 4
    """Extra recurring environments per split."""
    novel: int = 6
    """Extra environments of a novel condition per split."""
    grasps: int = 45
    """Grasps per lot (offline and closed loop)."""
    gap_s: float = 60.0
    """Time from the end of a lot to the start of the next, s."""
    skip: int = 5
    """The new lot's first grasps, reported apart (MAE after them is the lot-change score)."""
    thresholds: tuple[float, ...] = (4.0, 5.0, 6.0, 8.0, 12.0)
    """Detector thresholds of the sensitivity sweep (detect_library)."""
    smoke: bool = False
    """A smoke run: its figures are not results."""

    def quick(self) -> LotEvalConfig:
        """The smoke variant: `EvalConfig.quick`, one extra environment of each kind."""
        return replace(
            self,
            eval=self.eval.quick(),
            recurring=1,
            novel=1,
            grasps=20,
            thresholds=(self.lots.threshold,),
            smoke=True,
        )


@dataclass
class PairRun:
    """One back-to-back pair under one mode."""

    errors: list[float]
    """|w - mu| of the new lot's grasps, in order."""
    delay: int | None
    """New-lot grasps weighed when the detector first fired in it (None: not detected)."""
    false_alarms: int
    """Detections in the first lot, or after the first in the new lot."""
    components: list[str]
    """Component of the new lot after each of its grasps."""


@dataclass
class LoopRun:
    """One closed-loop lot from its first grasp."""

    success: list[bool]
    """|w - target| <= tol per grasp."""
    errors: list[float]
    """|w - mu(chosen depth)| per grasp."""
    component: str
    """The component the lot ended up starting from."""


@dataclass
class SplitLots:
    """Everything one split measured."""

    split: Split
    envs: list[Environment]
    pairs: dict[str, list[PairRun]] = field(default_factory=dict)
    drift: dict[str, tuple[int, int]] = field(default_factory=dict)
    """mode -> (alarms, grasps) over the lots played alone."""
    sweep: dict[float, dict[str, Any]] = field(default_factory=dict)
    """threshold -> {'runs': pair summary, 'alarms': alarms alone} (detect_library)."""
    loops: dict[str, list[tuple[Environment, LoopRun]]] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)


def tracker_for(
    model: GraspModel, cfg: LotEvalConfig, mode: str, library: LotLibrary, threshold: float
) -> LotTracker:
    """A fresh LotTracker for a mode (the library copied: each run starts from the seeds)."""
    _, detect, lib = _MODE[mode]
    lc = replace(cfg.lots, detect=detect, library=lib, threshold=threshold)
    fresh = LotLibrary(library.fingerprint, library.records) if lib else None
    return LotTracker(model, cfg.eval.tracker, lc, fresh, cell='eval')


def _step(tracker: LotTracker, lot: LotData, i: int) -> tuple[float, bool, str]:
    """Predict grasp i, learn it: (|w - mu|, whether a detection fired, component)."""
    post = tracker.posterior
    mu, _ = post.predict(tracker.model, lot.feats[i], lot.depths_mm[i : i + 1], lot.times_s[i])
    err = abs(float(lot.weights_g[i]) - float(mu[0]))
    try:
        step = tracker.add(lot.feats[i], lot.depths_mm[i], lot.weights_g[i], lot.times_s[i])
    except TrendDivergedError:
        return err, False, tracker.component
    return err, step.change is not None, step.component


def run_pair(
    model: GraspModel,
    cfg: LotEvalConfig,
    mode: str,
    library: LotLibrary,
    first: LotData,
    second: LotData,
    threshold: float,
) -> PairRun:
    """Play ``first`` then ``second`` (gap_s later) under one mode."""
    tracker = tracker_for(model, cfg, mode, library, threshold)
    alarms = 0
    for i in range(len(first)):
        alarms += _step(tracker, first, i)[1]
    second = second.shifted(float(first.times_s[-1]) + cfg.gap_s)
    if _MODE[mode][0]:
        tracker.new_lot('announced', float(second.times_s[0]))
    errors, comps, delay = [], [], None
    for j in range(len(second)):
        err, fired, comp = _step(tracker, second, j)
        errors.append(err)
        comps.append(comp)
        if fired and delay is None:
            delay = j + 1
        elif fired:
            alarms += 1
    return PairRun(errors, delay, alarms, comps)


def run_alone(
    model: GraspModel,
    cfg: LotEvalConfig,
    mode: str,
    library: LotLibrary,
    lot: LotData,
    threshold: float,
) -> int:
    """Detections on one lot played alone (ordinary drift): false alarms."""
    tracker = tracker_for(model, cfg, mode, library, threshold)
    return sum(_step(tracker, lot, i)[1] for i in range(len(lot)))


def run_loop(
    model: GraspModel,
    cfg: LotEvalConfig,
    policy: str,
    library: LotLibrary,
    env: Environment,
    cell: Cell,
    batch: str = '',
) -> LoopRun:
    """Closed loop on a fresh cell of the environment from its first grasp (M = 0).

    ``batch``: the lot is announced with this batch code (`LotTracker.new_lot`).
    """
    lc = replace(cfg.lots, library=policy != 'population')
    fresh = LotLibrary(library.fingerprint, library.records)
    tracker = LotTracker(model, cfg.eval.tracker, lc, fresh, cell='eval', batch=batch)
    return play_loop(cfg, tracker, env, cell)


def play_loop(cfg: LotEvalConfig, tracker: LotTracker, env: Environment, cell: Cell) -> LoopRun:
    """``cfg.grasps`` grasps of the node's policy on ``tracker``'s posterior in ``cell``."""
    ec, model = cfg.eval, tracker.model
    candidates = np.linspace(ec.sim.depth_min_mm, ec.sim.depth_max_mm, ec.num_candidates)
    success, errors = [], []
    cal = ec.sim.calibration(env.factory)
    for _ in range(cfg.grasps):
        image, t_s = cell.observe()
        feat = np.asarray(model.features(image[None], cal)[0], dtype=np.float64)
        mu, sigma = tracker.posterior.predict(model, feat, candidates, t_s)
        k = choose_depth(candidates, mu, sigma, ec.target, ec.tolerance, 'max_in_tolerance')
        w = float(cell.grasp(float(candidates[k])))
        success.append(abs(w - ec.target) <= ec.tolerance)
        errors.append(abs(w - float(mu[k])))
        with contextlib.suppress(TrendDivergedError):  # skipped, as the node does
            tracker.add(feat, float(candidates[k]), w, t_s)
    return LoopRun(success, errors, tracker.component)


def earlier_lot(
    fold: Fold, model: GraspModel, cfg: LotEvalConfig, library: LotLibrary, env: Environment
) -> LotRecord:
    """The record of an earlier lot of the same kind as ``env`` (another seed).

    Played offline through a LotTracker in this cell and closed: what the cell's library
    holds when the lot recurs.
    """
    earlier = replace(env, name=f'{env.name}_earlier', seed=env.seed + 7919)
    lot = play_offline(cfg.eval.sim, earlier, fold.cell(earlier, cfg.eval.sim), model, cfg.grasps)
    tracker = tracker_for(model, cfg, 'detect_library', library, cfg.lots.threshold)
    for i in range(len(lot)):
        _step(tracker, lot, i)
    record = tracker.close()
    assert record is not None
    return record


def _library_of(
    fold: Fold,
    model: GraspModel,
    cfg: LotEvalConfig,
    policy: str,
    library: LotLibrary,
    env: Environment,
) -> LotLibrary:
    """The library a closed-loop policy starts with."""
    if policy != 'library_local':
        return library
    out = LotLibrary(library.fingerprint, library.records)
    out.add(earlier_lot(fold, model, cfg, library, env))
    return out


def run_split(cfg: LotEvalConfig, fold: Fold, out: TextIO) -> SplitLots:
    """Train the split's model and run the three parts (module docstring)."""
    ec, split = cfg.eval, fold.split
    result = SplitLots(split, [])
    with timed(result.seconds, 'train'):
        model = fold.trend(ec.train)
    library = library_from_model(model)
    result.envs = split_environments(
        ec.sim, fold.train, split.unseen, cfg.recurring, cfg.novel, split.seed
    )
    with timed(result.seconds, 'simulate'):
        envs = result.envs
        lots = [play_offline(ec.sim, e, fold.cell(e, ec.sim), model, cfg.grasps) for e in envs]
        pairs = pair_up(lots)
    h = cfg.lots.threshold
    with timed(result.seconds, 'lot_changes'):
        for mode in MODES:
            result.pairs[mode] = [run_pair(model, cfg, mode, library, a, b, h) for a, b in pairs]
        for mode in DETECTORS:
            alarms = sum(run_alone(model, cfg, mode, library, lot, h) for lot in lots)
            result.drift[mode] = (alarms, sum(len(lot) for lot in lots))
    with timed(result.seconds, 'sensitivity'):
        for th in cfg.thresholds:
            if th == h:
                runs, alarms = result.pairs['detect_library'], result.drift['detect_library'][0]
            else:
                runs = [
                    run_pair(model, cfg, 'detect_library', library, a, b, th) for a, b in pairs
                ]
                alarms = sum(run_alone(model, cfg, 'detect_library', library, x, th) for x in lots)
            result.sweep[th] = {'runs': _pair_summary(runs, cfg.skip), 'alarms': alarms}
    with timed(result.seconds, 'closed_loop'):
        for policy in POLICIES:
            result.loops[policy] = []
            for e in result.envs:
                lib = _library_of(fold, model, cfg, policy, library, e)
                run = run_loop(model, cfg, policy, lib, e, fold.cell(e, ec.sim))
                result.loops[policy].append((e, run))
    print(
        f'  split {split.index}: {len(lots)} lots, {len(pairs)} pairs; seconds: '
        f'{seconds_line(result.seconds)}',
        file=out,
        flush=True,
    )
    return result


def mean_or_nan(values: Sequence[float]) -> float:
    """The mean (NaN: no value)."""
    return float(np.mean(values)) if len(values) else math.nan


def _pair_summary(runs: Sequence[PairRun], skip: int) -> dict[str, Any]:
    """Pooled MAE first/after skip, detection delays and false alarms of pair runs."""
    delays = [r.delay for r in runs if r.delay is not None]
    return {
        'pairs': len(runs),
        'mae_after_g': mean_or_nan([e for r in runs for e in r.errors[skip:]]),
        'mae_first_g': mean_or_nan([e for r in runs for e in r.errors[:skip]]),
        'detected': len(delays),
        'within_3': sum(d <= 3 for d in delays),
        'delay_median': float(np.median(delays)) if delays else math.nan,
        'delay_max': float(max(delays)) if delays else math.nan,
        'false_alarms': sum(r.false_alarms for r in runs),
    }


def _loop_summary(runs: Sequence[LoopRun], skip: int) -> dict[str, Any]:
    first = [s for r in runs for s in r.success[:skip]]
    after = [s for r in runs for s in r.success[skip:]]
    sf, sa = float(np.mean(first)), float(np.mean(after))
    mf = mean_or_nan([e for r in runs for e in r.errors[:skip]])
    m2 = mean_or_nan([e for r in runs for e in r.errors[1:skip]])
    ma = mean_or_nan([e for r in runs for e in r.errors[skip:]])
    return {
        'envs': len(runs),
        'success_first': sf,
        'success_after': sa,
        'success_ratio': sf / sa if sa > 0 else math.nan,
        'mae_first_g': mf,
        'mae_after_g': ma,
        'mae_ratio': mf / ma if ma > 0 else math.nan,
        'mae_first_from_2_g': m2,
        'mae_ratio_from_2': m2 / ma if ma > 0 else math.nan,
        'library_picked': sum(r.component != 'population' for r in runs),
        'local_picked': sum(not r.component.startswith(('population', 'training:')) for r in runs),
    }


def build_report(
    cfg: LotEvalConfig, results: Sequence[SplitLots], seconds: float
) -> dict[str, Any]:
    """The JSON report (keys in INTERFACE.md "Reports")."""
    skip = cfg.skip
    rows = {m: _pair_summary([r for s in results for r in s.pairs[m]], skip) for m in MODES}
    base = rows['announced']['mae_after_g']
    for m in MODES:
        mae = rows[m]['mae_after_g']
        rows[m]['mae_ratio_to_announced'] = mae / base
        rows[m]['mae_after_g_per_split'] = [
            _pair_summary(s.pairs[m], skip)['mae_after_g'] for s in results
        ]
    # costly changes: not resetting costs >= COSTLY x the announced reset's MAE (per pair)
    ann = [r for s in results for r in s.pairs['announced']]
    nores = [r for s in results for r in s.pairs['no_reset']]
    costly = [
        mean_or_nan(n.errors[skip:]) >= COSTLY * mean_or_nan(a.errors[skip:])
        for a, n in zip(ann, nores, strict=True)
    ]
    for m in DETECTORS:
        runs = [r for s in results for r in s.pairs[m]]
        hard = [r for r, c in zip(runs, costly, strict=True) if c]
        rows[m]['costly_pairs'] = len(hard)
        rows[m]['costly_within_3'] = sum(r.delay is not None and r.delay <= 3 for r in hard)
        rows[m]['costly_detected'] = sum(r.delay is not None for r in hard)
    grasps = sum(s.drift['detect'][1] for s in results)
    drift: dict[str, Any] = {'grasps': grasps}
    for m in DETECTORS:
        alarms = sum(s.drift[m][0] for s in results)
        drift[m] = {'alarms': alarms, 'per_1000': 1000.0 * alarms / grasps}
    sweep: list[Any] = []
    for th in cfg.thresholds:
        merged = _merge_sweep([s.sweep[th] for s in results])
        merged['threshold'] = th
        merged['false_alarms_per_1000'] = 1000.0 * float(merged.pop('alarms')) / grasps
        sweep.append(merged)
    recurrence: dict[str, Any] = {}
    for kind, want in (('recurring', True), ('unseen', False)):
        recurrence[kind] = {
            p: _loop_summary(
                [run for s in results for e, run in s.loops[p] if e.recurring == want], skip
            )
            for p in POLICIES
        }
    report: dict[str, Any] = {
        'command': 'trendid evaluate-lots',
        'smoke': cfg.smoke,
        'machine': machine_info(),
        'seconds': seconds,
        'config': {
            'splits': cfg.eval.splits,
            'seed': cfg.eval.seed,
            'sim_seed': cfg.eval.sim.seed,
            'recurring_extra': cfg.recurring,
            'novel_extra': cfg.novel,
            'grasps': cfg.grasps,
            'gap_s': cfg.gap_s,
            'skip': skip,
            'target_g': cfg.eval.target,
            'tol_g': cfg.eval.tolerance,
            'lots': {k: v for k, v in asdict(cfg.lots).items()},
        },
        'lot_change': rows,
        'false_alarms': drift,
        'sensitivity': sweep,
        'recurrence': recurrence,
        'seconds_per_split': [dict(s.seconds) for s in results],
    }
    report['targets'] = targets(report)
    return report


def _merge_sweep(parts: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Sum counts and weight MAEs by pairs over splits' sweep entries."""
    runs = [p['runs'] for p in parts]
    n = sum(int(r['pairs']) for r in runs)
    out: dict[str, Any] = {
        'pairs': n,
        'alarms': sum(int(p['alarms']) for p in parts),
    }
    for key in ('detected', 'within_3', 'false_alarms'):
        out[key] = sum(int(r[key]) for r in runs)
    out['mae_after_g'] = float(
        sum(float(r['mae_after_g']) * int(r['pairs']) for r in runs) / max(n, 1)
    )
    return out


def targets(report: dict[str, Any]) -> dict[str, Any]:
    """The issue's acceptance targets: value, goal, met."""
    rows = report['lot_change']
    fa = report['false_alarms']
    rec = report['recurrence']
    out: dict[str, Any] = {}

    def target(name: str, value: float, op: str, goal: float) -> None:
        met = value <= goal if op == '<=' else value >= goal
        out[name] = {'value': value, op: goal, 'met': bool(met and math.isfinite(value))}

    for m in DETECTORS:
        row = rows[m]
        target(f'{m}.mae_ratio_to_announced', float(row['mae_ratio_to_announced']), '<=', 1.1)
        frac = int(row['within_3']) / max(int(row['pairs']), 1)
        target(f'{m}.detected_within_3_fraction', frac, '>=', 1.0)
        hard = int(row['costly_within_3']) / max(int(row['costly_pairs']), 1)
        target(f'{m}.costly_detected_within_3_fraction', hard, '>=', 1.0)
        f = fa[m]
        target(f'{m}.false_alarms_per_1000', float(f['per_1000']), '<=', 1.0)
    for kind in ('recurring', 'unseen'):
        for policy in POLICIES[1:]:
            v = rec[kind][policy]
            target(f'{policy}.{kind}.success_ratio', float(v['success_ratio']), '>=', 0.9)
            target(f'{policy}.{kind}.mae_ratio', float(v['mae_ratio']), '<=', 1.2)
    return out


def run_lot_evaluation(
    cfg: LotEvalConfig, out: TextIO, harness: Harness | None = None
) -> dict[str, Any]:
    """Run every split, print the tables, return the report."""
    start = time.perf_counter()
    ec, harness = cfg.eval, harness or Harness()
    folds = harness.splits(ec)
    print(
        f'trendid evaluate-lots: {len(harness.dataset(ec.sim))} sessions, {len(folds)} split(s); '
        f'per split '
        f'{ec.unseen_per_split} unseen + {cfg.recurring} recurring + {cfg.novel} novel lots of '
        f'{cfg.grasps} grasps',
        file=out,
        flush=True,
    )
    if cfg.smoke:
        print(SMOKE_NOTE, file=out, flush=True)
    results = [run_split(cfg, fold, out) for fold in folds]
    report = build_report(cfg, results, time.perf_counter() - start)
    print_report(report, out)
    if cfg.smoke:
        print(f'\n{SMOKE_NOTE}', file=out, flush=True)
    return report


def print_report(report: dict[str, Any], out: TextIO) -> None:
    """The report's tables (also the committed .txt)."""
    rows = report['lot_change']
    t = Table(
        'lot changes (back-to-back held-out lots; new lot scored after its first grasps)',
        ('MAE after g', 'x announced', 'MAE first g', 'detected', 'within 3', 'delay med'),
        out,
        width=12,
    )
    for m, r in rows.items():
        t.row(
            m,
            [
                f'{r["mae_after_g"]:.3f}',
                f'{r["mae_ratio_to_announced"]:.3f}',
                f'{r["mae_first_g"]:.3f}',
                f'{r["detected"]}/{r["pairs"]}',
                f'{r["within_3"]}',
                f'{r["delay_median"]:.1f}',
            ],
        )
    for m in DETECTORS:
        r = rows[m]
        print(
            f'{m}: costly changes (no reset >= {COSTLY:g}x the reset MAE) detected '
            f'{r["costly_detected"]}/{r["costly_pairs"]}, within 3 grasps {r["costly_within_3"]}',
            file=out,
        )
    fa = report['false_alarms']
    alarms = '  '.join(
        f'{m} {v["alarms"]} ({v["per_1000"]:.2f}/1000)'
        for m, v in fa.items()
        if isinstance(v, dict)
    )
    print(f'false alarms over {fa["grasps"]} grasps of ordinary drift: {alarms}', file=out)
    sweep = report['sensitivity']
    s = Table('sensitivity (detect_library)', ('FA/1000', 'within 3', 'MAE after g'), out, 12)
    for e in sweep:
        s.row(
            f'threshold {e["threshold"]:g}',
            [
                f'{e["false_alarms_per_1000"]:.2f}',
                f'{e["within_3"]}/{e["pairs"]}',
                f'{e["mae_after_g"]:.3f}',
            ],
        )
    rec = report['recurrence']
    c = Table(
        'recurrence: closed loop from the first grasp (M = 0)',
        ('success 1-5', 'success 6+', 'ratio', 'MAE 1-5 g', 'MAE 6+ g', 'ratio', 'lib'),
        out,
        11,
    )
    for kind, pols in rec.items():
        for p, v in pols.items():
            c.row(
                f'{kind} ({v["envs"]}) {p}',
                [
                    f'{v["success_first"]:.3f}',
                    f'{v["success_after"]:.3f}',
                    f'{v["success_ratio"]:.3f}',
                    f'{v["mae_first_g"]:.3f}',
                    f'{v["mae_after_g"]:.3f}',
                    f'{v["mae_ratio"]:.3f}',
                    f'{v["library_picked"]}',
                ],
            )
    print_targets(report['targets'], out, 'targets', width=40)
