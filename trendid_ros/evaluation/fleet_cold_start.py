"""The cold start of a cell that heard the fleet: lots other cells closed, met again.

Per split (the lot evaluation's splits, seeds, training and held-out environments,
`lot_envs.split_environments`: unseen, recurring and novel lots): ``senders`` cells meet the
environments first (environment i goes to sender i mod senders), each announced with its
batch code (the environment's name: the code on the crate) and played in closed loop from its
first grasp (`LotTracker` with the training library, the node's policy) for ``grasps``
grasps, and close the lot: its `LotRecord` is what ``/fleet/lots`` carries. The receiving
cell then meets every environment again (a new cell seed: another cell, the same material
condition), in closed loop from its first grasp, as ``run_loop`` of the lot evaluation plays
it, with one of the libraries (`POLICIES`):

- ``fleet``: the training library plus every record the senders closed, the lot announced
  with its batch code (a cell that heard the fleet; the node after ``lot/start``);
- ``fleet_no_batch``: the same library, the lot not announced (``~/reset_trend``): the
  weights alone pick among the lots;
- ``alone``: the training library only, the lot announced with its batch code (a cell that
  heard nothing: no record has the code, so issue 13's node; the strongest simple thing
  without sharing);
- ``population``: no library (the population prior).

Scores over each lot's first ``first`` grasps and after them: success (|w - target| <= tol)
and MAE |w - mu(chosen depth)|, per kind of lot (``novel``: in no training session, so only a
sender's record can help; ``recurring``: the training library holds it already; ``unseen``:
the split's unseen sessions). Targets on the novel lots (the ones another cell adds):
MAE_first(fleet) <= 0.8 x MAE_first(alone) and success_first(fleet) >= success_first(alone)
+ 0.1.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any, TextIO

import numpy as np

from trendid_ros.core.lots import LotLibrary, LotRecord, LotTracker, library_from_model
from trendid_ros.core.model import GraspModel
from trendid_ros.evaluation.closed_loop import Cell
from trendid_ros.evaluation.harness import Fold, Harness
from trendid_ros.evaluation.lot_changes import (
    LoopRun,
    LotEvalConfig,
    mean_or_nan,
    play_loop,
    run_loop,
)
from trendid_ros.evaluation.lot_envs import Environment, split_environments
from trendid_ros.evaluation.report import machine_info, seconds_line, timed

POLICIES = ('fleet', 'fleet_no_batch', 'alone', 'population')
"""The receiving cell's library and announcement (module docstring)."""
KINDS = ('novel', 'recurring', 'unseen')
"""Kinds of lot (module docstring)."""
MAE_RATIO_TARGET = 0.8
SUCCESS_GAIN_TARGET = 0.1


@dataclass(frozen=True)
class FleetEvalConfig:
    """Every option of the fleet evaluation."""

    lots: LotEvalConfig = field(default_factory=LotEvalConfig)
    """Dataset, splits, training, tracker, target, held-out environments, lot length."""
    senders: int = 2
    """Cells that meet the lots first and close them."""
    first: int = 5
    """A lot's first grasps, scored apart (the cold start)."""
    smoke: bool = False
    """A smoke run: its figures are not results."""

    def quick(self) -> FleetEvalConfig:
        """The smoke variant of the lot evaluation's (one split, small data and training)."""
        return replace(self, lots=self.lots.quick(), smoke=True)


@dataclass
class FleetSplit:
    """One split's runs: per environment, the sender's record and the receiver's loops."""

    envs: list[Environment]
    kinds: list[str]
    """``unseen``, ``recurring`` or ``novel`` per environment (split_environments' order)."""
    records: list[LotRecord]
    loops: dict[str, list[LoopRun]]
    seconds: dict[str, float]


def close_lot(
    model: GraspModel,
    cfg: LotEvalConfig,
    library: LotLibrary,
    env: Environment,
    cell: Cell,
    name: str,
) -> LotRecord | None:
    """A sender meets ``env`` in closed loop from its first grasp and closes the lot.

    The lot evaluation's loop (`lot_changes.play_loop`, the training library and the lot
    announced with its batch code), then ``LotTracker.close``: the record a node publishes on
    ``/fleet/lots``.
    """
    fresh = LotLibrary(library.fingerprint, library.records)
    tracker = LotTracker(
        model, cfg.eval.tracker, cfg.lots, fresh, cell=name, material=env.material, batch=env.name
    )
    play_loop(cfg, tracker, env, cell)
    return tracker.close()


def receiver_env(env: Environment, split_seed: int) -> Environment:
    """The same environment at another cell: a new cell seed (seeded by the split)."""
    seed = int(np.random.default_rng([env.seed, split_seed, 14]).integers(1, 2**31 - 1))
    return replace(env, seed=seed, name=f'{env.name}_receiver')


def run_split(cfg: FleetEvalConfig, fold: Fold, out: TextIO) -> FleetSplit:
    """Train the split's model, let the senders close every lot, play the receiver."""
    lc, ec, split = cfg.lots, cfg.lots.eval, fold.split
    seconds: dict[str, float] = {}
    with timed(seconds, 'train'):
        model = fold.trend(ec.train)
    seeds = library_from_model(model)
    envs = split_environments(ec.sim, fold.train, split.unseen, lc.recurring, lc.novel, split.seed)
    records = []
    with timed(seconds, 'senders'):
        for i, env in enumerate(envs):
            name = f'cell{i % cfg.senders + 1}:{env.name}'
            rec = close_lot(model, lc, seeds, env, fold.cell(env, ec.sim), name)
            if rec is not None:
                records.append(rec)
    heard = LotLibrary(seeds.fingerprint, [*seeds.records, *records])
    loops: dict[str, list[LoopRun]] = {}
    with timed(seconds, 'receiver'):
        for policy in POLICIES:
            library = heard if policy.startswith('fleet') else seeds
            mode = 'population' if policy == 'population' else 'library'
            loops[policy] = []
            for e in envs:
                there = receiver_env(e, split.seed)
                batch = '' if policy == 'fleet_no_batch' else e.name
                cell = fold.cell(there, ec.sim)
                loops[policy].append(run_loop(model, lc, mode, library, there, cell, batch))
    print(
        f'  split {split.index}: {len(envs)} lots, {len(records)} closed by {cfg.senders} '
        f'senders; seconds: {seconds_line(seconds)}',
        file=out,
        flush=True,
    )
    n_unseen = len(split.unseen)
    kinds = [
        'unseen' if i < n_unseen else 'recurring' if i < n_unseen + lc.recurring else 'novel'
        for i in range(len(envs))
    ]
    return FleetSplit(envs, kinds, records, loops, seconds)


def summary(runs: Sequence[LoopRun], first: int) -> dict[str, float]:
    """Success and MAE over the lots' first ``first`` grasps and after them."""
    return {
        'lots': float(len(runs)),
        'success_first': mean_or_nan([float(s) for r in runs for s in r.success[:first]]),
        'mae_first_g': mean_or_nan([e for r in runs for e in r.errors[:first]]),
        'success_after': mean_or_nan([float(s) for r in runs for s in r.success[first:]]),
        'mae_after_g': mean_or_nan([e for r in runs for e in r.errors[first:]]),
        'library_picked': float(sum(r.component not in ('population', '') for r in runs)),
        'fleet_picked': float(sum(r.component.startswith('cell') for r in runs)),
    }


def per_grasp(runs: Sequence[LoopRun], n: int) -> dict[str, list[float]]:
    """Success rate and MAE at each of the first ``n`` grasps, over the lots (the figure)."""
    return {
        'success': [
            mean_or_nan([float(r.success[j]) for r in runs if len(r.success) > j])
            for j in range(n)
        ],
        'mae_g': [mean_or_nan([r.errors[j] for r in runs if len(r.errors) > j]) for j in range(n)],
    }


def build_report(
    cfg: FleetEvalConfig, results: Sequence[FleetSplit], seconds: float
) -> dict[str, Any]:
    """The JSON report: rows per kind and policy, the targets, per-grasp curves."""
    rows: dict[str, dict[str, dict[str, float]]] = {}
    curves: dict[str, dict[str, dict[str, list[float]]]] = {}
    for k in KINDS:
        rows[k], curves[k] = {}, {}
        for p in POLICIES:
            runs = [
                run
                for s in results
                for kd, run in zip(s.kinds, s.loops[p], strict=True)
                if kd == k
            ]
            rows[k][p] = summary(runs, cfg.first)
            curves[k][p] = per_grasp(runs, 2 * cfg.first)
    novel = rows['novel']
    mae_ratio = novel['fleet']['mae_first_g'] / novel['alone']['mae_first_g']
    gain = novel['fleet']['success_first'] - novel['alone']['success_first']
    return {
        'smoke': cfg.smoke,
        'rows': rows,
        'per_grasp': curves,
        'targets': {
            'mae_first_ratio': mae_ratio,
            'mae_first_ratio_target': MAE_RATIO_TARGET,
            'mae_first_ratio_met': bool(mae_ratio <= MAE_RATIO_TARGET),
            'success_first_gain': gain,
            'success_first_gain_target': SUCCESS_GAIN_TARGET,
            'success_first_gain_met': bool(gain >= SUCCESS_GAIN_TARGET),
        },
        'config': {
            'senders': cfg.senders,
            'first': cfg.first,
            'grasps': cfg.lots.grasps,
            'splits': len(results),
            'recurring': cfg.lots.recurring,
            'novel': cfg.lots.novel,
        },
        'records_closed': sum(len(s.records) for s in results),
        'machine': machine_info(),
        'seconds': seconds,
    }


def table(report: dict[str, Any]) -> str:
    """The rows as text: per kind of lot, each policy's first-grasp and later scores."""
    first = report['config']['first']
    lines = [
        f'{"lots":<10} {"receiver":<15} {"n":>3} {"success 1-" + str(first):>12} '
        f'{"MAE 1-" + str(first) + " g":>10} {"success after":>14} {"MAE after g":>12}'
    ]
    for k, by_policy in report['rows'].items():
        for p, r in by_policy.items():
            lines.append(
                f'{k:<10} {p:<15} {r["lots"]:>3.0f} {r["success_first"]:>12.2f} '
                f'{r["mae_first_g"]:>10.3f} {r["success_after"]:>14.2f} {r["mae_after_g"]:>12.3f}'
            )
    t = report['targets']
    lines.append(
        f'novel lots, fleet vs alone: MAE 1-{first} ratio {t["mae_first_ratio"]:.2f} '
        f'(target <= {t["mae_first_ratio_target"]}: '
        f'{"met" if t["mae_first_ratio_met"] else "MISSED"}), success gain '
        f'{t["success_first_gain"]:+.2f} (target >= +{t["success_first_gain_target"]}: '
        f'{"met" if t["success_first_gain_met"] else "MISSED"})'
    )
    return '\n'.join(lines)


def run_fleet_evaluation(
    cfg: FleetEvalConfig, out: TextIO, harness: Harness | None = None
) -> dict[str, Any]:
    """Run every split, print the table, return the report."""
    start = time.perf_counter()
    folds = (harness or Harness()).splits(cfg.lots.eval)
    print(
        f'fleet evaluation: {len(folds)} split(s), {cfg.senders} senders, lots of '
        f'{cfg.lots.grasps} grasps, cold start = the first {cfg.first}',
        file=out,
        flush=True,
    )
    results = [run_split(cfg, fold, out) for fold in folds]
    report = build_report(cfg, results, time.perf_counter() - start)
    print(table(report), file=out, flush=True)
    return report
