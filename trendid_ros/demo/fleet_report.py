"""What the fleet demo measured: per lot and cell, the cold start; the table, JSON and figure.

For grasp i of a lot: success s_i = [|w_i - target| <= tol]; error e_i = |w_i - mu_i| with
mu_i the node's predicted mean at the chosen (= executed) depth, before the weight was known.
Each lot's first ``first`` grasps are its cold start ("1-5"), the rest "after". The two
cells compared meet the same lots (the same seeds, stamps and announcements): ``receiver``
(heard the fleet) and ``deaf`` (heard nothing).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from trendid_ros.evaluation.report import plain

ROLES = {'receiver': 'heard the fleet', 'deaf': 'heard nothing'}
"""The compared cells and what they are."""
NOTE = (
    'one small live run (a few lots, one seed): a show, not a measurement; '
    '`trendid evaluate-fleet` gives the measured figures (docs/results/fleet_eval.json)'
)


def mean(x: Sequence[float]) -> float:
    """The mean (NaN of nothing)."""
    return float(np.mean(x)) if len(x) else math.nan


def errors_and_success(
    weight_g: Sequence[float], mean_g: Sequence[float], target_g: float, tol_g: float
) -> tuple[list[float], list[float]]:
    """Per grasp: the error |w - mu| and the success [|w - target| <= tol] (module docstring)."""
    w, mu = np.asarray(weight_g, dtype=float), np.asarray(mean_g, dtype=float)
    return np.abs(w - mu).tolist(), (np.abs(w - target_g) <= tol_g).astype(float).tolist()


def cell_lot(
    component: str,
    from_fleet: bool,
    chosen_mm: Sequence[float],
    mean_g: Sequence[float],
    weight_g: Sequence[float],
    target_g: float,
    tol_g: float,
    first: int,
) -> dict[str, Any]:
    """One cell's run of one lot: where it started, every grasp, its scores."""
    errors, success = errors_and_success(weight_g, mean_g, target_g, tol_g)
    return {
        'component': component,
        'from_fleet': from_fleet,
        'chosen_mm': [float(x) for x in chosen_mm],
        'mean_g': [float(x) for x in mean_g],
        'weight_g': [float(x) for x in weight_g],
        'error_g': errors,
        'success': success,
        'mae_first_g': mean(errors[:first]),
        'success_first': mean(success[:first]),
        'mae_after_g': mean(errors[first:]),
        'success_after': mean(success[first:]),
    }


def rows(lots: Sequence[dict[str, Any]], first: int) -> dict[str, dict[str, float]]:
    """Per role, over every lot: first-``first`` and later MAE and success, fleet starts."""
    out = {}
    for role in ROLES:
        runs = [lot['cells'][role] for lot in lots]
        out[role] = {
            'lots': float(len(runs)),
            'mae_first_g': mean([e for r in runs for e in r['error_g'][:first]]),
            'success_first': mean([s for r in runs for s in r['success'][:first]]),
            'mae_after_g': mean([e for r in runs for e in r['error_g'][first:]]),
            'success_after': mean([s for r in runs for s in r['success'][first:]]),
            'fleet_started': float(sum(r['from_fleet'] for r in runs)),
        }
    return out


def per_grasp(lots: Sequence[dict[str, Any]]) -> dict[str, dict[str, list[float]]]:
    """Per role: success rate and MAE at each grasp index of a lot, over the lots."""
    out = {}
    for role in ROLES:
        runs = [lot['cells'][role] for lot in lots]
        n = max((len(r['error_g']) for r in runs), default=0)
        out[role] = {
            key: [mean([r[field][j] for r in runs if len(r[field]) > j]) for j in range(n)]
            for key, field in (('success', 'success'), ('mae_g', 'error_g'))
        }
    return out


def _short(component: str, heard: dict[str, dict[str, Any]]) -> str:
    """``cell1 lot (fleet)`` for a heard record, else the component as is."""
    h = heard.get(component)
    if h is None:
        return component
    return f'{h["cell"].strip("/").split("/")[0]} {h["batch"] or "lot"} (fleet)'


def table(report: dict[str, Any]) -> str:
    """Per lot and overall: where each cell started, its cold-start MAE and success."""
    first = report['config']['first']
    heard = {h['lot_id']: h for h in report['records']}
    head = (
        f'{"lot":<4} {"factory":<7} {"material":<12} {"receiver started from":<24} '
        f'{"deaf from":<12} {f"MAE 1-{first} g":^15} {f"success 1-{first}":^13}'
    )
    lines = [head, f'{"":<64}{"recv / deaf":^15} {"recv / deaf":^13}']
    for lot in report['lots']:
        r, d = lot['cells']['receiver'], lot['cells']['deaf']
        lines.append(
            f'{lot["batch"]:<4} {lot["factory"]:<7} {lot["material"]:<12} '
            f'{_short(r["component"], heard)[:24]:<24} {_short(d["component"], heard)[:12]:<12} '
            f'{r["mae_first_g"]:>6.3f} / {d["mae_first_g"]:<6.3f} '
            f'{r["success_first"]:>5.2f} / {d["success_first"]:<5.2f}'
        )
    rw, dw = report['rows']['receiver'], report['rows']['deaf']
    lines.append(
        f'{"all":<64}{rw["mae_first_g"]:>6.3f} / {dw["mae_first_g"]:<6.3f} '
        f'{rw["success_first"]:>5.2f} / {dw["success_first"]:<5.2f}'
    )
    lines.append(
        f'{f"after grasp {first}":<64}{rw["mae_after_g"]:>6.3f} / {dw["mae_after_g"]:<6.3f} '
        f'{rw["success_after"]:>5.2f} / {dw["success_after"]:<5.2f}'
    )
    g = report['gain']
    lines.append(
        f'cold start (first {first} grasps), heard the fleet vs heard nothing: MAE ratio '
        f'{g["mae_first_ratio"]:.2f}, success gain {g["success_first_gain"]:+.2f}; '
        f'{rw["fleet_started"]:.0f} of {rw["lots"]:.0f} lots started from a record heard on '
        '/fleet/lots'
    )
    lines.append(f'({NOTE})')
    return '\n'.join(line.rstrip() for line in lines)


def build(
    config: dict[str, Any],
    lots: list[dict[str, Any]],
    records: list[dict[str, Any]],
    machine: dict[str, Any],
    seconds: float,
) -> dict[str, Any]:
    """The JSON summary (keys in INTERFACE.md "Reports")."""
    first = int(config['first'])
    by_role = rows(lots, first)
    r, d = by_role['receiver'], by_role['deaf']
    return {
        'note': NOTE,
        'config': config,
        'records': records,
        'lots': lots,
        'rows': by_role,
        'gain': {
            'mae_first_ratio': r['mae_first_g'] / d['mae_first_g']
            if d['mae_first_g'] > 0
            else math.nan,
            'success_first_gain': r['success_first'] - d['success_first'],
        },
        'per_grasp': per_grasp(lots),
        'machine': machine,
        'seconds': seconds,
    }


def write(report: dict[str, Any], path: Path) -> None:
    """The report as indented JSON (NaN as null: `evaluation.report.plain`)."""
    path.write_text(json.dumps(plain(report), indent=1) + '\n')


def plot(report: dict[str, Any], path: Path) -> None:
    """Success and MAE per grasp of a lot, over the lots: heard the fleet vs heard nothing."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    cfg = report['config']
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for role, color in (('receiver', 'tab:blue'), ('deaf', 'tab:gray')):
        c = report['per_grasp'][role]
        x = range(1, len(c['success']) + 1)
        label = f'{cfg[role]} ({ROLES[role]})'
        axes[0].plot(x, c['success'], '-', color=color, marker='o', ms=3, label=label)
        axes[1].plot(x, c['mae_g'], '-', color=color, marker='o', ms=3, label=label)
    first = cfg['first']
    for ax, ylabel in zip(
        axes, ('success rate (|w - target| <= tol)', 'error |w - mu(chosen)|, g'), strict=True
    ):
        ax.axvspan(0.5, first + 0.5, color='tab:orange', alpha=0.08)
        ax.set_xlabel('grasp of the lot')
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(
        f'{cfg["receiver"]} meets the {len(report["lots"])} lots {", ".join(cfg["senders"])} '
        f'closed, over DDS: cold start (first {first} grasps shaded; mean over the lots)',
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
