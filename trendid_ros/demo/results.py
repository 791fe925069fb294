"""What the demo measured: one `Run` per (environment, model), scores, the table, the JSON.

For grasp i of a run: success s_i = [|w_i - target| <= tol]; error e_i = |w_i - mu_i| with
mu_i the node's predicted mean at the executed depth (before the weight was known). The
table pools the first ``shots`` grasps of every environment ("first") and the rest ("after").
The lot table lists, for each environment after the first (an unannounced lot change), the
Trend node's `LotChange` s within it: detected at which grasp, and the library component the
new lot started from (for a recurring lot: whether it is the lot of the earlier environment).
The pack table judges each run by the average-quantity rules (the e-mark:
`core.average_quantity.compliance`, the node's own rule): the demo's nodes fill one grasp a
pack (``pack_max_topups`` 0), Qn the target, T1 from Annex I; give-away = mean - Qn in % of Qn.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from trendid_ros.core.average_quantity import Compliance, compliance, tolerable_negative_error
from trendid_ros.core.session import FloatArray
from trendid_ros.demo.config import LABELS, METHODS, DemoError, Environment
from trendid_ros.evaluation.report import plain

GRASP_FIELDS = ('chosen_mm', 'depth_mm', 'mean_g', 'std_g', 'weight_g', 'expected_g', 'trend_z')
"""The per-grasp arrays of a `Run` (the JSON summary lists each)."""


@dataclass(frozen=True)
class Run:
    """One model's closed loop on one environment, grasp by grasp."""

    env: Environment
    """The environment."""
    method: str
    """``trend`` or ``no_trend``."""
    chosen_mm: FloatArray
    """(n,) depth the node chose, mm."""
    depth_mm: FloatArray
    """(n,) depth the cell executed, mm."""
    mean_g: FloatArray
    """(n,) predicted mean at the executed depth, g."""
    std_g: FloatArray
    """(n,) predicted std at the executed depth, g."""
    weight_g: FloatArray
    """(n,) weighed result, g."""
    expected_g: FloatArray
    """(n,) the simulator's expected weight at the executed depth (physics oracle), g."""
    trend_z: FloatArray
    """(m, d) Trend z after each of the node's updates (m = n unless one was rolled back;
    (0, 0) for the no-Trend model)."""
    lots: tuple[LotNote, ...] = ()
    """The node's lot changes stamped with one of this run's images, in order."""

    def __len__(self) -> int:
        return len(self.weight_g)


@dataclass(frozen=True)
class LotNote:
    """One ``trend/lot_change`` of a run."""

    grasp: int
    """Grasp of the environment whose weight fired it, 1-based."""
    reason: str
    """``detected`` or ``announced``."""
    score: float
    """The detector's score, nats."""
    onset: int
    """Grasps before it moved into the new lot."""
    ended_lot: str
    """lot_id of the lot that ended."""
    component: str
    """Where the new lot started: a library lot_id or ``population``."""


@dataclass(frozen=True)
class Scores:
    """Success rate and MAE of some runs, over the first grasps, the rest and all."""

    grasps: int
    """Grasps scored."""
    success_first: float
    """Fraction within tolerance among each run's first ``shots`` grasps."""
    success_after: float
    """... among the grasps after them (NaN if none)."""
    success: float
    """... among all grasps."""
    mae_first_g: float
    """Mean |w - mu| over the first ``shots`` grasps, g."""
    mae_after_g: float
    """... over the grasps after them, g (NaN if none)."""
    oracle_mae_g: float
    """Mean |w - E[w]| of the physics oracle on the same grasps (the noise floor), g."""

    @staticmethod
    def of(runs: Sequence[Run], target_g: float, tol_g: float, shots: int) -> Scores:
        """Pooled scores of ``runs`` (module docstring)."""
        if not runs or not sum(len(r) for r in runs):
            raise DemoError('no grasps to score')
        ok = [np.abs(r.weight_g - target_g) <= tol_g for r in runs]
        err = [np.abs(r.weight_g - r.mean_g) for r in runs]
        return Scores(
            grasps=sum(len(r) for r in runs),
            success_first=_pooled([o[:shots] for o in ok]),
            success_after=_pooled([o[shots:] for o in ok]),
            success=_pooled(ok),
            mae_first_g=_pooled([e[:shots] for e in err]),
            mae_after_g=_pooled([e[shots:] for e in err]),
            oracle_mae_g=_pooled([np.abs(r.weight_g - r.expected_g) for r in runs]),
        )


def table(
    runs: Sequence[Run],
    target_g: float,
    tol_g: float,
    shots: int,
    oracle: Mapping[str, npt.NDArray[np.bool_]] | None = None,
) -> str:
    """Per environment and pooled: success rate and MAE, first grasps and after, per model.

    ``oracle``: per environment name, the physics oracle's own closed loop (in tolerance per
    grasp, `sim_check.oracle_success`), a row of success rates under each environment's models.
    """
    envs = list(dict.fromkeys(r.env for r in runs))
    n = max(len(r) for r in runs)
    first, after = f'1-{shots}', f'{shots + 1}-{n}' if n > shots else '-'
    width = 2 + max([len(e.name) for e in envs] + [len(f'all {len(envs)} environments')])
    lines = [
        f'{"":{width}s}{"":10s}   {"success rate":-^22s}     {"MAE (g)":-^23s}',
        f'{"environment":{width}s}{"model":10s}{first:>8s}{after:>9s}{"all":>8s}  '
        f'{first:>8s}{after:>9s}{"oracle":>9s}',
    ]
    groups = [(e.name, [r for r in runs if r.env == e]) for e in envs]
    if len(envs) > 1:
        groups.append((f'all {len(envs)} environments', list(runs)))
    for title, group in groups:
        for k, method in enumerate(METHODS):
            chosen = [r for r in group if r.method == method]
            if not chosen:
                continue
            s = Scores.of(chosen, target_g, tol_g, shots)
            lines.append(
                f'{title if k == 0 else "":{width}s}{LABELS[method]:10s}'
                f'{s.success_first:8.2f}{s.success_after:9.2f}{s.success:8.2f}  '
                f'{s.mae_first_g:8.2f}{s.mae_after_g:9.2f}{s.oracle_mae_g:9.2f}'
            )
        names = [r.env.name for r in group if r.method == METHODS[0]]
        if oracle is not None and names and all(n in oracle for n in names):
            first_ok, after_ok, every = _split_success([oracle[n] for n in names], shots)
            lines.append(f'{"":{width}s}{"oracle":10s}{first_ok:8.2f}{after_ok:9.2f}{every:8.2f}')
    lines += [
        f'success: weighed within {target_g:g} +- {tol_g:g} g.  MAE: |weighed - predicted mean|,',
        'predicted before the weighing.  oracle: MAE of the true expected weight (noise floor);',
        "its row: the success of the physics oracle's own closed loop on the environment.",
    ]
    return '\n'.join(lines)


def _pooled(parts: Sequence[npt.NDArray[Any]]) -> float:
    """Mean over the concatenated parts (NaN if they hold nothing)."""
    flat = np.concatenate(parts)
    return float(flat.mean()) if len(flat) else math.nan


def _split_success(
    parts: Sequence[npt.NDArray[np.bool_]], shots: int
) -> tuple[float, float, float]:
    """Success over the first ``shots`` grasps of each part, the rest, and all (NaN: none)."""
    first, after = [p[:shots] for p in parts], [p[shots:] for p in parts]
    return _pooled(first), _pooled(after), _pooled(parts)


def run_compliance(r: Run, target_g: float) -> Compliance:
    """A run's grasps as packs of one against the average-quantity rules (module docstring)."""
    t1 = tolerable_negative_error(target_g).t1_g
    return compliance(np.asarray(r.weight_g, dtype=np.float64).tolist(), target_g, t1)


def pack_table(runs: Sequence[Run], target_g: float, tol_g: float) -> str:
    """Per environment and model: success rate beside the packs, give-away and the verdict."""
    t1 = tolerable_negative_error(target_g).t1_g
    width = 2 + max(len(r.env.name) for r in runs)
    lines = [
        f'packs (one grasp a pack; Qn {target_g:g} g, T1 {t1:g} g, T2 {2 * t1:g} g by Annex I '
        'of Directive 76/211/EEC):',
        f'{"environment":{width}s}{"model":10s}{"success":>8s}{"packs":>7s}{"< Qn-T1":>9s}'
        f'{"< Qn-T2":>9s}{"mean g":>8s}{"give-away":>11s}  verdict',
    ]
    envs = list(dict.fromkeys(r.env for r in runs))
    for e in envs:
        for k, method in enumerate(METHODS):
            for r in (x for x in runs if x.env == e and x.method == method):
                c = run_compliance(r, target_g)
                ok = float(np.mean(np.abs(r.weight_g - target_g) <= tol_g)) if len(r) else math.nan
                lines.append(
                    f'{e.name if k == 0 else "":{width}s}{LABELS[method]:10s}{ok:8.2f}'
                    f'{c.packs:7d}{c.below_t1:9d}{c.rejects:9d}{c.mean_g:8.2f}'
                    f'{c.giveaway_pct:10.1f}%  {c.verdict}'
                )
    lines.append(
        'complies: mean >= Qn, at most 2.5 % of packs below Qn - T1, none below Qn - T2 '
        '(a reject). give-away: (mean - Qn) / Qn.'
    )
    return '\n'.join(lines)


def lot_table(runs: Sequence[Run]) -> str:
    """The Trend node's lot changes per environment (module docstring); empty if one env."""
    trend = [r for r in runs if r.method == 'trend']
    if len(trend) < 2:
        return ''
    width = 2 + max(len(r.env.name) for r in trend)
    lines = [
        'lot changes (the cell switched lots unannounced; the Trend node detects them):',
        f'{"environment":{width}s}{"lot":22s}change seen by the node',
    ]
    for r in trend[1:]:
        again = r.env.recurring
        kind = f'recurring (env {again + 1})' if again >= 0 else 'new'
        if not r.lots:
            seen = f'not detected in {len(r)} grasps'
        else:
            n = r.lots[0]
            seen = (
                f'{n.reason} at grasp {n.grasp} (score {n.score:.1f}, onset {n.onset}), '
                f'started from {n.component}'
            )
            if again >= 0:  # env `again`'s lot ended at the first change seen after it
                earlier = [x.ended_lot for x in trend[again + 1].lots[:1]]
                if not earlier:
                    seen += f' (the lot of env {again + 1} was never closed on its own)'
                elif n.component == earlier[0]:
                    seen += f': the lot of env {again + 1}, recognised'
                else:
                    seen += f', not the lot of env {again + 1}'
            if len(r.lots) > 1:
                seen += f'; +{len(r.lots) - 1} more in this environment'
        lines.append(f'{r.env.name:{width}s}{kind:22s}{seen}')
    first = trend[0]
    if first.lots:
        lines.append(f'{first.env.name:{width}s}{"first":22s}{len(first.lots)} false alarm(s)')
    return '\n'.join(lines)


def summary(
    runs: Sequence[Run],
    target_g: float,
    tol_g: float,
    shots: int,
    oracle: Mapping[str, npt.NDArray[np.bool_]] | None = None,
) -> dict[str, Any]:
    """Everything the table shows, and every grasp, as plain JSON values.

    ``oracle`` (as `table`): ``oracle_success.<environment>.{first, after, all}``.
    """

    def scores(group: Sequence[Run]) -> dict[str, Any]:
        s = Scores.of(group, target_g, tol_g, shots)
        return {k: plain(v) for k, v in vars(s).items()}

    return {
        'target_weight_g': target_g,
        'tolerance_g': tol_g,
        'shots': shots,
        'methods': {m: scores([r for r in runs if r.method == m]) for m in METHODS},
        'oracle_success': {
            name: dict(
                zip(
                    ('first', 'after', 'all'),
                    map(plain, _split_success([ok], shots)),
                    strict=True,
                )
            )
            for name, ok in (oracle or {}).items()
        },
        'runs': [
            {
                'environment': r.env.name,
                'factory': r.env.factory,
                'material': r.env.material,
                'seed': r.env.seed,
                'start_s': r.env.start_s,
                'condition': r.env.condition,
                'recurring_of': r.env.recurring,
                'method': r.method,
                'lot_changes': [vars(n) for n in r.lots],
                'scores': scores([r]),
                'compliance': {
                    k: plain(v) for k, v in run_compliance(r, target_g).as_dict().items()
                },
                'grasps': {name: np.asarray(getattr(r, name)).tolist() for name in GRASP_FIELDS},
            }
            for r in runs
        ],
    }


def write_summary(path: Path, data: dict[str, Any]) -> None:
    """Write the JSON summary (DemoError naming the file if it cannot)."""
    try:
        path.write_text(json.dumps(data, indent=1) + '\n')
    except OSError as e:
        raise DemoError(f'cannot write {path}: {e.strerror}') from e
