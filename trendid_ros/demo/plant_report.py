"""What the plant demo measured: per cell, before and after the decision; table, JSON, figure.

For grasp i of a lot: success s_i = [|w_i - target| <= tol]; error e_i = |w_i - mu_i| with
mu_i the node's predicted mean at the executed depth, before the weight was known. Per cell:
``before`` pools the lots it met before validate's decision (the shift and the held-out lot,
on the current model), ``after`` those it met after it, on the model in force (``model_after``:
the candidate after PROMOTE and its swap, the current model after KEEP: what keeping gave);
these are different lots, so they are no comparison of the two models. ``held_out`` is
`trendid validate`'s figures on the cell's held-out lot (the same lot scored under both
models: prequential MAE and its closed-loop success estimate, ``success_est``), which are.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from trendid_ros.demo.fleet_report import errors_and_success, mean
from trendid_ros.demo.fleet_report import write as write  # the same JSON writer

NOTE = (
    'one small live show (a few lots of a few cells, one seed): a measurement of this one run, '
    'not an evaluation; before and after the decision are different lots (validate compares the '
    'two models on the same held-out lots); `trendid evaluate` gives the measured figures'
)


def scored(lot: dict[str, Any], target_g: float, tol_g: float) -> dict[str, Any]:
    """The lot with its errors, successes, MAE and success rate."""
    errors, success = errors_and_success(lot['weight_g'], lot['mean_g'], target_g, tol_g)
    return {
        **lot,
        'error_g': errors,
        'success': success,
        'mae_g': mean(errors),
        'success_rate': mean(success),
    }


def _pool(lots: Sequence[dict[str, Any]]) -> dict[str, Any]:
    return {
        'lots': [lot['label'] for lot in lots],
        'grasps': sum(len(lot['weight_g']) for lot in lots),
        'mae_g': mean([e for lot in lots for e in lot['error_g']]),
        'success_rate': mean([s for lot in lots for s in lot['success']]),
    }


def _held_out(cell: str, fresh: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Validate's figures on ``cell``'s fresh lot (its journal's sessions: ``<cell>-lot...``)."""
    mine = [lot for lot in fresh if lot['name'].startswith(f'{cell}-lot')]
    if not mine:
        return {}
    lot = mine[-1]
    return {
        'name': lot['name'],
        'grasps': lot['grasps'],
        'observed_success': lot['observed_success'],
        **{m: lot[m] for m in ('candidate', 'current')},
    }


def build(
    config: dict[str, Any],
    found: dict[str, Any],
    journals: dict[str, dict[str, Any]],
    machine: dict[str, Any],
    seconds: float,
) -> dict[str, Any]:
    """The JSON summary (keys in docs/INTERFACE.md "Reports")."""
    target, tol = config['target_g'], config['tolerance_g']
    lots = [scored(lot, target, tol) for lot in found['lots']]
    v = found['validate']
    fresh = v['report']['fresh']['lots']
    after = 'candidate' if v['decision'] == 'promote' else 'current'
    cells = {}
    for cell in config['cells']:
        mine = [lot for lot in lots if lot['cell'] == cell]
        cells[cell] = {
            'factory': config['factories'][cell],
            'before': _pool([lot for lot in mine if lot['phase'] != 'after']),
            'after': _pool([lot for lot in mine if lot['phase'] == 'after']),
            'held_out': _held_out(cell, fresh),
            'grasps_made': found['grasps_made'][cell],
            'journal': journals[cell],
        }
        if cell in found['swaps']:
            cells[cell]['swap'] = found['swaps'][cell]
    rule = v['report']['rule']
    return {
        'note': NOTE,
        'config': config,
        'model_after': after,
        'cells': cells,
        'all': {
            'before': _pool([lot for lot in lots if lot['phase'] != 'after']),
            'after': _pool([lot for lot in lots if lot['phase'] == 'after']),
        },
        'validate': {
            'decision': v['decision'],
            'exit_code': v['exit_code'],
            'rule': rule,
            'fresh_all': v['report']['fresh'].get('all', {}),
            'trained_all': v['report']['trained'].get('all', {}),
            'command': v['command'],
            'seconds': v['seconds'],
            'table': v['table'],
        },
        'train': found['train'],
        'fingerprints': {
            'current': found['current_fingerprint'],
            'candidate': found['candidate_fingerprint'],
        },
        'lots': lots,
        'machine': machine,
        'seconds': seconds,
    }


def _f(x: Any, fmt: str) -> str:
    return 'n/a' if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)


def table(report: dict[str, Any]) -> str:
    """Per cell: before the decision, after it (the model in force), validate's held-out lot."""
    held = report['config']['held_out']
    after = (
        'after the swap (candidate)'
        if report['model_after'] == 'candidate'
        else 'after: kept (current)'
    )
    lines = [
        f'{"":<15}{"before (current)":^28} {after:^28} '
        f'{f"validate, held-out {held}: cand / cur":^32}',
        f'{"cell":<6} {"factory":<7} {"lots":>4} {"grasps":>6} {"MAE g":>7} {"success":>8} '
        f'{"lots":>5} {"grasps":>6} {"MAE g":>7} {"success":>8}  {"MAE g":^15} '
        f'{"success~":^13}  {"swap s":>6}',
    ]

    def row(name: str, factory: str, c: dict[str, Any]) -> str:
        b, a, h = c['before'], c['after'], c.get('held_out', {})
        text = (
            f'{name:<6} {factory:<7} {len(b["lots"]):>4} {b["grasps"]:>6} '
            f'{_f(b["mae_g"], ".3f"):>7} {_f(b["success_rate"], ".2f"):>8} '
            f'{len(a["lots"]):>5} {a["grasps"]:>6} {_f(a["mae_g"], ".3f"):>7} '
            f'{_f(a["success_rate"], ".2f"):>8}  '
        )
        if h:
            cand, cur = h['candidate'], h['current']
            text += (
                f'{_f(cand["mae_g"], ".3f"):>6} / {_f(cur["mae_g"], "<6.3f")}  '
                f'{_f(cand["success_est"], ".2f"):>5} / {_f(cur["success_est"], "<5.2f")}'
            )
        else:
            text += f'{"":<30}'
        if 'swap' in c:
            text += f'  {_f(c["swap"]["swap_s"], ".3f"):>6}'
        return text

    for name, c in report['cells'].items():
        lines.append(row(name, c['factory'], c))
    v = report['validate']
    everything = {**report['all']}
    fresh = v['fresh_all']
    if fresh:
        everything['held_out'] = {'candidate': fresh['candidate'], 'current': fresh['current']}
    lines.append(row('all', '', everything))
    trained = v['trained_all']
    if trained:
        lines.append(
            f"validate on the {trained['grasps']} grasps of the current model's training "
            f'sessions: MAE cand / cur {trained["candidate"]["mae_g"]:.3f} / '
            f'{trained["current"]["mae_g"]:.3f} g'
        )
    rule = v['rule']
    lines.append(
        f'validate: {rule["decision"].upper()} (clause {rule["clause"]}): {rule["reason"]}'
    )
    lines.append(f'candidate trained with {report["train"]["schedule"]} schedule')
    lines.append(f'({NOTE})')
    return '\n'.join(line.rstrip() for line in lines)


def plot(report: dict[str, Any], path: Path) -> None:
    """Per cell: MAE and success before and after the decision, and validate's held-out ones."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    cells = list(report['cells'])
    x = np.arange(len(cells))
    width = 0.2
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8))
    kept = report['model_after'] == 'current'
    bars = (
        ('before the decision (current model, its lots)', 'tab:gray', 'before', ''),
        (
            'after KEEP (current model, its lots)'
            if kept
            else 'after the swap (candidate, its lots)',
            'tab:blue',
            'after',
            '',
        ),
        ('validate on the held-out lot: current model', 'tab:olive', 'held_out', 'current'),
        ('validate on the held-out lot: candidate', 'tab:cyan', 'held_out', 'candidate'),
    )
    for ax, live, est, ylabel in (
        (axes[0], 'mae_g', 'mae_g', 'error |w - mu(executed)|, g'),
        (axes[1], 'success_rate', 'success_est', 'success rate (|w - target| <= tol)'),
    ):
        for j, (label, color, part, model) in enumerate(bars):
            values = []
            for c in cells:
                block = report['cells'][c][part]
                if model:
                    value = block.get(model, {}).get(est) if block else None
                else:
                    value = block[live]
                values.append(math.nan if value is None else float(value))
            shown = label + (' (prequential MAE; success estimated)' if model else '')
            ax.bar(x + (j - 1.5) * width, values, width, color=color, label=shown)
        ax.set_xticks(x, [f'{c} ({report["cells"][c]["factory"]})' for c in cells])
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3, axis='y')
    axes[1].set_ylim(0, 1.05)
    handles, labels = axes[1].get_legend_handles_labels()
    fig.legend(handles, labels, loc='lower center', ncol=2, fontsize=8)
    decision = report['validate']['decision'].upper()
    what = 'kept the current model in' if kept else 'swapped the candidate into'
    fig.suptitle(
        f'trendid demo --plant: validate said {decision}, the plant {what} {len(cells)} running '
        'cells over DDS\none small show, a measurement of this one run, not an '
        'evaluation; before and after are different lots',
        fontsize=9,
    )
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
