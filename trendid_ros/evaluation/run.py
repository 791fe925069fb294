"""`run_evaluation`: the whole experiment, printed as it goes, as one report dict.

Report keys (the interface contract, then extensions; numbers are plain floats):

- ``methods.<name>.{mae_g, nll, coverage90}`` at M = ``shots``, mean over ``splits`` splits,
  with ``*_std`` (population std over splits) beside each; for the methods of `REFUSING`
  also ``{rejected_updates, refused_fraction, diverged}`` (`refusals`);
- ``forgetting.{trend_max_abs_change_g, finetune_train_mae_change_g}``;
- ``closed_loop.<policy>.success_rate`` (+ ``success_rate_std``, ``mae_to_target_g`` and
  the plant metrics ``cv``, ``giveaway_g``, ``underfill_rate``, means over the
  ``closed_loop_splits`` splits that ran it: `EvalConfig.closed_loop_splits`; a policy not
  run, `EvalConfig.closed_loop_policies` or no oracle, is null);
- ``tuning.<split>.<method>``: the hyperparameters picked on the inner split of the training
  sessions (and their inner NLL); for the volume x density methods also their population
  prior from the split's training sessions (`DensityPrior.describe`);
- ``sweep.<M>.<method>.{mae_g, nll, coverage90}`` (prequential after M shots);
  ``few_shot.<M>.<method>...``: adapted on M shots then frozen, scored on grasps i >=
  ``few_shot.scored_from_grasp`` (= max sweep) so that every M scores the same grasps;
- ``ablation.<name>.{mae_g, nll, coverage90, splits, rejected_updates, refused_fraction,
  diverged}`` (over the first ``ablation_splits`` splits; ``diverged``: some Trend update of
  the row was refused, so its figures are those of the posteriors kept, not of the fit);
- ``inputs.<auto|both|volume|cnn|law>.{mae_g, nll, coverage90, hindsight_mae_g, hindsight_nll,
  hindsight_coverage90}`` (each with ``_std``) and ``train_s``, ``splits``,
  ``rejected_updates``: the Trend model per model input (`ModelConfig.inputs`; ``auto``: the
  main model, its inputs picked on the split's training sessions), online (``trend``) and in
  hindsight at M = shots, over the first ``ablation_splits`` splits;
- ``selection.<split>``: how the main model's inputs were picked on the split's training
  sessions (`ModelSelection.to_dict`: ``rule``, ``chosen``, ``held_out``, ``inner_sessions``,
  ``shots``, ``seconds``, ``candidates`` with their held-out scores); absent when given;
- ``latent_r2.{train, unseen, unseen_refit}.<factor>``: how well z explains each true latent
  factor of the world (`experiment` docstring; the simulator's moisture, packing and
  particle_mm, the MuJoCo world's moisture, friction and density_kg_m3);
- ``train_fit.{trend, no_trend}``: the same scores on the training grasps (generalisation gap);
- ``targets``: each acceptance target with its measured value and whether it is met
  (``<method>_vs_competitors.*`` for trend and trend_gain against the best of `COMPETITORS`);
- ``by_depth``: prequential MAE at M = shots per method in equal bins of the executed depth
  (``edges_mm``), mean over splits: where a method's errors sit;
- ``average_quantity``: the node's ``average_quantity`` policy and pack rule in the closed
  loop (`packs_report`): ``rule`` (Qn, T1, tail bound, top-ups, lot size, K) and
  ``<no_topup|topup>.<method>`` per `PACK_METHODS` method (``null`` where the world has no
  oracle): ``lots``, ``lots_comply``, ``failed`` (lots failing each rule), ``packs``,
  ``mean_g``, ``giveaway_g``, ``giveaway_pct`` (with ``giveaway_pct_min``/``_max`` over
  lots), ``below_t1_fraction``, ``rejects``, ``grasps_per_pack``, ``lower_tail_coverage``
  (observed P(w < q_0.025) of each counted grasp's predictive distribution; calibrated:
  0.025); issue 26's targets in ``targets.average_quantity.*``;
- ``smoke_run``: the smoke-run note for ``--quick`` (empty for a real run);
- ``machine``, ``timings``, ``config``, ``split_sessions``, ``figures``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO, cast

import numpy as np

from trendid_ros.core.average_quantity import RULES, compliance
from trendid_ros.core.metrics import FloatArray, Scores, mean_std
from trendid_ros.core.policy import choose_depth
from trendid_ros.core.sim import LATENT_NAMES
from trendid_ros.evaluation.closed_loop import Chooser
from trendid_ros.evaluation.config import EvalConfig
from trendid_ros.evaluation.experiment import (
    COMPETITORS,
    DEPTH_BINS,
    METHODS,
    PACK_METHODS,
    PACK_MODES,
    POLICIES,
    PREQUENTIAL_METHODS,
    SplitResult,
    SplitRunner,
    print_split,
    print_summary,
    runs_closed_loop,
    with_closed_loop,
)
from trendid_ros.evaluation.figures import CurvePanel, plot_adaptation, plot_trend_space
from trendid_ros.evaluation.harness import SIMULATOR, Harness
from trendid_ros.evaluation.report import (
    JsonValue,
    Table,
    goal,
    machine_info,
    plain,
    print_targets,
)

OURS = ('trend', 'trend_tuned', 'trend_ekf', 'trend_ekf_gain', 'trend_gain')
"""Our method (``trend``, the paper's form, which the node runs) and its variants."""
CURVE = (
    'trend',
    'trend_ekf_gain',
    'no_trend',
    'finetune',
    'autotune',
    'context_only',
    'volume_density',
)
"""Methods drawn in the adaptation curves."""
FLOORS = ('hindsight_trend', 'physics_oracle')
"""Reference methods drawn as horizontal lines (at M = shots)."""


SMOKE_NOTE = (
    'SMOKE RUN (--quick: few sessions and grasps, 1 split, short training): it checks that '
    'everything runs; its figures and the ordering of the methods are not those of the full '
    'run, and its targets mean nothing'
)
"""Printed before and after a smoke run, and stored in its report (``smoke_run``)."""


def max_in_tolerance(target_g: float, tol_g: float) -> Chooser:
    """The node's policy: the candidate maximising P(|w - target| <= tol) (`choose_depth`)."""

    def choose(depths: FloatArray, mu: FloatArray, sigma: FloatArray) -> int:
        return choose_depth(depths, mu, sigma, target_g, tol_g, 'max_in_tolerance')

    return choose


def _scores(values: Sequence[Scores]) -> dict[str, float]:
    out: dict[str, float] = {}
    for key in ('mae_g', 'nll', 'coverage90'):
        m, s = mean_std([getattr(v, key) for v in values])
        out[key], out[f'{key}_std'] = m, s
    return out


def _mean(values: Sequence[float]) -> tuple[float, float]:
    finite = [v for v in values if math.isfinite(v)]
    return mean_std(finite) if finite else (float('nan'), float('nan'))


def _or_nan(values: list[float]) -> tuple[float, float]:
    """`mean_std`, or NaN twice where no split ran it (``closed_loop_splits`` 0)."""
    return mean_std(values) if values else (float('nan'), float('nan'))


def _r2(results: Sequence[SplitResult], attr: str, names: Sequence[str]) -> dict[str, float]:
    rows = [getattr(r, attr) for r in results if len(getattr(r, attr))]
    if not rows:
        return {}
    mean = np.nanmean(np.stack(rows), axis=0)
    return {name: float(v) for name, v in zip(names, mean, strict=True)}


def build_report(
    cfg: EvalConfig,
    results: Sequence[SplitResult],
    seconds: float,
    figures: dict[str, str] | None = None,
    latent_names: Sequence[str] = LATENT_NAMES,
) -> dict[str, JsonValue]:
    """The report dict of the finished splits (module docstring).

    ``latent_names``: the world's latent factors, in its sessions' column order
    (`World.latent_names`).
    """
    m = cfg.shots
    methods = {name: _scores([r.scores[m][name] for r in results]) for name in METHODS}
    sweep = {
        str(k): {name: _scores([r.scores[k][name] for r in results]) for name in METHODS}
        for k in cfg.sweep
    }
    few_shot: dict[str, JsonValue] = {
        str(k): {name: _scores([r.few_shot[k][name] for r in results]) for name in METHODS}
        for k in cfg.sweep
    }
    few_shot['scored_from_grasp'] = max(cfg.sweep)
    ablation: dict[str, JsonValue] = {}
    for name in cfg.ablations:
        got = [r for r in results if name in r.ablation]
        if got:
            ablation[name] = {
                **_scores([r.ablation[name] for r in got]),
                'splits': len(got),
                **refusals(got, f'ablation.{name}'),
            }
    inputs: dict[str, JsonValue] = {}
    for name in cfg.inputs_ablation:
        got = [r for r in results if name in r.inputs]
        if got:
            hindsight = _scores([r.inputs[name]['hindsight'] for r in got])
            inputs[name] = {
                **_scores([r.inputs[name]['online'] for r in got]),
                **{f'hindsight_{k}': v for k, v in hindsight.items()},
                'train_s': mean_std([r.inputs_train_s[name] for r in got])[0],
                'splits': len(got),
                'rejected_updates': sum(r.rejected[f'inputs.{name}'] for r in got),
            }
    for name in REFUSING:
        methods[name].update(refusals(results, name))
    looped = with_closed_loop(results)
    rates = {name: _or_nan([r.closed_loop[name] for r in looped]) for name in POLICIES}
    closed: dict[str, dict[str, float]] = {
        name: {
            'success_rate': rates[name][0],
            'success_rate_std': rates[name][1],
            'mae_to_target_g': _or_nan([r.closed_loop_mae_to_target_g[name] for r in looped])[0],
            **{
                key: _or_nan([r.plant[name][key] for r in looped])[0]
                for key in ('cv', 'giveaway_g', 'underfill_rate')
            },
        }
        for name in POLICIES
    }
    closed['fixed_depth']['depth_mm'] = _or_nan([r.fixed_depth_mm for r in looped])[0]
    trend_change = max(r.trend_max_abs_change_g for r in results)
    ft_change, ft_std = _mean([r.finetune_train_mae_change_g for r in results])
    t, nt, hs = methods['trend'], methods['no_trend'], methods['hindsight_trend']
    cl_gain = rates['trend'][0] - rates['no_trend'][0]
    targets: dict[str, JsonValue] = {
        'trend_mae_over_hindsight': goal(
            t['mae_g'] / hs['mae_g'], t['mae_g'] <= 1.15 * hs['mae_g'], at_most=1.15
        ),
        'trend_mae_over_no_trend': goal(
            t['mae_g'] / nt['mae_g'], t['mae_g'] <= 0.6 * nt['mae_g'], at_most=0.6
        ),
        'trend_coverage90': goal(
            t['coverage90'], 0.85 <= t['coverage90'] <= 0.95, within=[0.85, 0.95]
        ),
        'closed_loop_trend_minus_no_trend': goal(cl_gain, cl_gain >= 0.2, at_least=0.2),
    }
    for name in OURS:
        targets.update(competitor_targets(name, methods, closed))
    packs = packs_report(cfg, results)
    targets.update(pack_targets(packs))
    timings: dict[str, float] = {'total_s': seconds}
    for r in results:
        for phase, s in r.seconds.items():
            timings[f'{phase}_s'] = timings.get(f'{phase}_s', 0.0) + s
    return {
        'methods': methods,
        'forgetting': {
            'trend_max_abs_change_g': trend_change,
            'finetune_train_mae_change_g': ft_change,
            'finetune_train_mae_change_g_std': ft_std,
        },
        'closed_loop': closed,
        'average_quantity': packs,
        'closed_loop_splits': len(looped),
        'splits': len(results),
        'shots': m,
        'sweep': sweep,
        'few_shot': few_shot,
        'ablation': ablation,
        'inputs': inputs,
        'train_fit': {
            name: _scores([r.train_fit[name] for r in results]) for name in ('trend', 'no_trend')
        },
        'latent_r2': {
            'train': _r2(results, 'latent_r2_train', latent_names),
            'unseen': _r2(results, 'latent_r2_unseen', latent_names),
            'unseen_refit': _r2(results, 'latent_r2_unseen_refit', latent_names),
        },
        'targets': targets,
        'by_depth': by_depth(cfg, results),
        'smoke_run': SMOKE_NOTE if cfg.smoke else '',
        'tuning': {str(r.split.index): tuning_report(r) for r in results},
        'selection': {
            str(r.split.index): r.selection.to_dict() for r in results if r.selection is not None
        },
        'split_sessions': [
            {'unseen': [int(i) for i in r.split.unseen], 'seed': r.split.seed} for r in results
        ],
        'machine': machine_info(),
        'timings': timings,
        'config': plain(dataclasses.asdict(cfg)),
        'figures': figures or {},
    }


LOWER_TAIL_Z = 1.959963984540054
"""q_0.025 of N(mu, sigma^2) is mu - LOWER_TAIL_Z sigma."""


def packs_report(cfg: EvalConfig, results: Sequence[SplitResult]) -> dict[str, JsonValue]:
    """The ``average_quantity`` section: each mode and method pooled over every lot."""
    rule = cfg.pack_config(topups=True)
    tol = rule.tolerance
    out: dict[str, JsonValue] = {
        'rule': {
            'nominal_g': tol.nominal_g,
            't1_g': tol.t1_g,
            't1_source': tol.source,
            'tail_bound': rule.tail_bound,
            'topups': cfg.pack_topups,
            'topup_below_g': rule.threshold_g,
            'lot_packs': cfg.lot_packs,
            'warmup_grasps': cfg.shots,
            'candidates': cfg.pack_candidates,
            'lots_per_method': sum(len(r.split.unseen) for r in results),
        }
    }
    for mode in PACK_MODES:
        section: dict[str, JsonValue] = {}
        for name in PACK_METHODS:
            runs = [run for r in results for run in r.packs.get(mode, {}).get(name, [])]
            if not runs:
                section[name] = None
                continue
            lots = [run.compliance for run in runs]
            pooled = compliance(
                np.concatenate([run.weights_g for run in runs]).tolist(),
                tol.nominal_g,
                tol.t1_g,
                np.concatenate([run.grasps for run in runs]).tolist(),
            )
            w = np.concatenate([run.grasp_weights_g for run in runs])
            q = np.concatenate([run.mu_g - LOWER_TAIL_Z * run.sigma_g for run in runs])
            pcts = [c.giveaway_pct for c in lots]
            section[name] = {
                'lots': len(lots),
                'lots_comply': sum(c.complies for c in lots),
                'failed': {rule: sum(rule in c.failed for c in lots) for rule in RULES},
                'packs': pooled.packs,
                'mean_g': pooled.mean_g,
                'giveaway_g': pooled.giveaway_g,
                'giveaway_pct': pooled.giveaway_pct,
                'giveaway_pct_min': min(pcts),
                'giveaway_pct_max': max(pcts),
                'below_t1_fraction': pooled.below_t1_fraction,
                'rejects': pooled.rejects,
                'grasps_per_pack': pooled.grasps_per_pack,
                'lower_tail_coverage': float(np.mean(w < q)),
            }
        out[mode] = section
    return out


def pack_targets(packs: dict[str, JsonValue]) -> dict[str, JsonValue]:
    """Issue 26's targets for ``trend`` on the ``average_quantity`` section.

    With top-up: every lot complies, give-away <= 2 % of Qn, <= 1.3 grasps a pack. Without:
    give-away <= 1.2 x the physics oracle's; in both modes <= 0.9 x ``volume_density_sat``'s;
    a ratio is met only at equal compliance (the trend's lots that comply at least the
    other's).
    """
    sections = cast(dict[str, dict[str, dict[str, float] | None]], packs)
    top = sections['topup']['trend']
    if top is None:
        return {}
    key = 'average_quantity'
    out: dict[str, JsonValue] = {
        f'{key}.topup_lots_comply': goal(
            top['lots_comply'] / top['lots'], top['lots_comply'] == top['lots'], at_least=1.0
        ),
        f'{key}.topup_giveaway_pct': goal(
            top['giveaway_pct'], top['giveaway_pct'] <= 2.0, at_most=2.0
        ),
        f'{key}.topup_grasps_per_pack': goal(
            top['grasps_per_pack'], top['grasps_per_pack'] <= 1.3, at_most=1.3
        ),
    }
    ratios = [('no_topup', 'physics_oracle', 1.2)] + [
        (mode, 'volume_density_sat', 0.9) for mode in PACK_MODES
    ]
    for mode, other, bound in ratios:
        ours, theirs = sections[mode]['trend'], sections[mode][other]
        if ours is None or theirs is None:
            continue
        ratio = ours['giveaway_g'] / theirs['giveaway_g'] if theirs['giveaway_g'] else math.inf
        equal = ours['lots_comply'] >= theirs['lots_comply']
        out[f'{key}.{mode}_giveaway_over_{other}'] = goal(
            ratio,
            ratio <= bound and equal,
            at_most=bound,
            lots_comply=[ours['lots_comply'], theirs['lots_comply']],
        )
    return out


def tuning_report(result: SplitResult) -> dict[str, dict[str, float]]:
    """The split's picked hyperparameters, with each density method's population prior."""
    out = result.picked.describe()
    for name, prior in result.density_priors.items():
        out.setdefault(name, {}).update(prior.describe())
    return out


REFUSING = ('trend', 'context_only', 'hindsight_trend')
"""Methods whose Trend fits may be refused (`SplitResult.rejected`)."""


def refusals(results: Sequence[SplitResult], key: str) -> dict[str, float]:
    """``rejected_updates``, ``refused_fraction`` and the flag ``diverged`` (any refused)."""
    refused = sum(r.rejected.get(key, 0) for r in results)
    offered = sum(r.labelled.get(key, 0) for r in results)
    return {
        'rejected_updates': refused,
        'refused_fraction': refused / offered if offered else 0.0,
        'diverged': refused > 0,
    }


def by_depth(cfg: EvalConfig, results: Sequence[SplitResult]) -> dict[str, JsonValue]:
    """Prequential MAE per executed-depth bin (mean over splits) per method, and the bins."""
    edges = np.linspace(cfg.sim.depth_min_mm, cfg.sim.depth_max_mm, DEPTH_BINS + 1)
    out: dict[str, JsonValue] = {'edges_mm': [float(e) for e in edges]}
    for name in PREQUENTIAL_METHODS:
        rows = np.array([r.by_depth[name] for r in results if name in r.by_depth])
        if len(rows):
            out[name] = [float(v) for v in np.nanmean(rows, axis=0)]
    return out


def competitor_targets(
    name: str, methods: dict[str, dict[str, float]], closed: dict[str, dict[str, float]]
) -> dict[str, JsonValue]:
    """Issue-11 targets of one method against the best competitor (`COMPETITORS`).

    MAE <= 0.9 x the lowest competitor MAE; NLL below every competitor's; coverage90 in
    [0.85, 0.95]; closed-loop success >= the best competitor's + 0.05; give-away no more than
    that best (highest-success) competitor's.
    """
    m, cl = methods[name], closed[name]
    mae = min(methods[c]['mae_g'] for c in COMPETITORS)
    nll = min(methods[c]['nll'] for c in COMPETITORS)
    best = max(COMPETITORS, key=lambda c: closed[c]['success_rate'])
    gap = cl['success_rate'] - closed[best]['success_rate']
    give = cl['giveaway_g'] - closed[best]['giveaway_g']
    key = f'{name}_vs_competitors'
    return {
        f'{key}.mae_over_best': goal(m['mae_g'] / mae, m['mae_g'] <= 0.9 * mae, at_most=0.9),
        f'{key}.nll_minus_best': goal(m['nll'] - nll, m['nll'] < nll, below=0.0),
        f'{key}.coverage90': goal(
            m['coverage90'], 0.85 <= m['coverage90'] <= 0.95, within=[0.85, 0.95]
        ),
        f'{key}.success_minus_best': goal(gap, gap >= 0.05, at_least=0.05, best=best),
        f'{key}.giveaway_minus_best': goal(give, give <= 0.0, at_most=0.0, best=best),
    }


def write_figures(cfg: EvalConfig, results: Sequence[SplitResult], folder: Path) -> dict[str, str]:
    """Trend space of the first split and the adaptation curve; their paths."""
    first = results[0]
    paths: dict[str, str] = {}
    if first.train_trajectories and first.train_trajectories[0][1].shape[1] > 0:
        path = folder / 'trend_space.png'
        plot_trend_space(
            first.train_trajectories,
            first.unseen_trajectories,
            path,
            f'Trend space, split {first.split.index}: training sessions and unseen estimates',
        )
        paths['trend_space'] = str(path)
    path = folder / 'adaptation.png'
    window = max(cfg.sweep)
    panels = [
        CurvePanel(
            f'few-shot: adapted on M shots, then frozen (grasps i >= {window})',
            {n: [[r.few_shot[k][n].mae_g for r in results] for k in cfg.sweep] for n in CURVE},
            {n: [r.few_shot[window][n].mae_g for r in results] for n in FLOORS},
        ),
        CurvePanel(
            'prequential: online after M shots (grasps i >= M)',
            {n: [[r.scores[k][n].mae_g for r in results] for k in cfg.sweep] for n in CURVE},
            {n: [r.scores[cfg.shots][n].mae_g for r in results] for n in FLOORS},
        ),
    ]
    plot_adaptation(list(cfg.sweep), panels, path)
    paths['adaptation'] = str(path)
    return paths


def run_evaluation(
    cfg: EvalConfig,
    out: TextIO,
    figures: Path | None = None,
    progress: bool = False,
    harness: Harness | None = None,
) -> dict[str, JsonValue]:
    """Run every split, print each split's table and the summary, return the report."""
    start = time.perf_counter()
    harness = harness or Harness(progress=progress)
    world = harness.world.name
    if harness.world == SIMULATOR:
        world = f'physics {cfg.sim.physics_variant}'
    folds = harness.splits(cfg)
    n_data = len(harness.dataset(cfg.sim))
    n_train = n_data - cfg.unseen_per_split
    print(
        f'trendid evaluate: {n_data} sessions x {cfg.sim.grasps_per_session} grasps, '
        f'{len(folds)} split(s) of {n_train} train / {cfg.unseen_per_split} unseen, '
        f'M = {cfg.shots}, sweep {list(cfg.sweep)}, closed loop target '
        f'{cfg.target:g} +- {cfg.tolerance:g} g, '
        f'{world} '
        f'({time.perf_counter() - start:.1f} s)',
        file=out,
        flush=True,
    )
    if cfg.smoke:
        print(SMOKE_NOTE, file=out, flush=True)
    choose = max_in_tolerance(cfg.target, cfg.tolerance)
    results = []
    for fold in folds:
        result = SplitRunner(cfg, fold, choose, out).run()
        results.append(result)
        print_split(result, cfg.shots, out)
    print_summary(results, cfg.shots, out)
    paths = write_figures(cfg, results, figures) if figures is not None else {}
    report = build_report(
        cfg, results, time.perf_counter() - start, paths, harness.world.latent_names
    )
    if harness.world != SIMULATOR:
        w = harness.world
        about: dict[str, JsonValue] = {
            'name': w.name,
            'physics_oracle': f'absent: {w.no_oracle}' if w.no_oracle else "the world's own",
        }
        # the sessions the closed loop also ran on (each re-run costs seconds a grasp)
        looped = [f for f in folds if runs_closed_loop(cfg, f.split.index)]
        if w.noise_floor is not None and looped:
            t0 = time.perf_counter()
            unseen = {s.name: s for f in looped for s in f.unseen}
            about['noise_floor'] = floor = w.noise_floor(list(unseen.values()))
            print(
                f'\nnoise floor (in place of the physics oracle): {floor["noise_floor_g"]} g '
                f'over {floor["grasps"]} grasps x {floor["repeats"]} re-runs; mean |w - E[w]| '
                f'{floor["weight_to_mean_mae_g"]} g ({time.perf_counter() - t0:.1f} s)',
                file=out,
                flush=True,
            )
        report['world'] = about
    print_packs(cast(dict[str, JsonValue], report['average_quantity']), out)
    print_targets(
        cast(dict[str, dict[str, JsonValue]], report['targets']), out, 'targets (M = shots)'
    )
    if cfg.smoke:
        print(f'\n{SMOKE_NOTE}', file=out, flush=True)
    return report


def print_packs(packs: dict[str, JsonValue], out: TextIO) -> None:
    """The ``average_quantity`` section as one table per mode."""
    rule = cast(dict[str, float], packs['rule'])
    for mode in PACK_MODES:
        table = Table(
            f'average quantity, {mode} (Qn {rule["nominal_g"]:g} g, T1 {rule["t1_g"]:g} g, '
            f'{rule["lot_packs"]:g} packs a lot, pooled over lots; tail = observed '
            'P(w < q_0.025), 0.025 if calibrated)',
            ('lots comply', 'give-away %', 'below T1', 'rejects', 'grasps/pack', 'tail'),
            out,
            width=14,
        )
        for name, row in cast(dict[str, dict[str, float] | None], packs[mode]).items():
            if row is None:
                table.row(name, ['n/a'] * 6)
                continue
            table.row(
                name,
                [
                    f'{row["lots_comply"]:g}/{row["lots"]:g}',
                    f'{row["giveaway_pct"]:.2f}',
                    f'{row["below_t1_fraction"]:.3f}',
                    f'{row["rejects"]:g}',
                    f'{row["grasps_per_pack"]:.2f}',
                    f'{row["lower_tail_coverage"]:.3f}',
                ],
            )
    out.flush()
