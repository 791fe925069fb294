"""`trendid demo --cells N`: N simulated cells, the last meeting lots the others closed.

Cells 1..N-1 meet the held-out lots of one split first, in closed loop, and close them (the
records a node publishes on ``/fleet/lots``); cell N then meets the same lots (another cell
seed each) with the library the fleet gave it, beside a cell that heard nothing (the
training library only). The table is `core.evaluation.fleet`'s; the figure
``fleet_cold_start.png`` shows success rate and prediction error at each of the first
grasps of a lot, over the lots, for both. In-process (the lots travel as the records
themselves; ``test/test_fleet_lots.py`` carries them over real DDS).
"""

from __future__ import annotations

import io
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from trendid_ros.core.evaluation.fleet import FleetEvalConfig, run_fleet_evaluation, table

LABELS = {'fleet': 'heard the fleet', 'alone': 'heard nothing', 'population': 'no library'}


@dataclass(frozen=True)
class FleetDemoResult:
    """What the demo printed and wrote."""

    table: str
    files: dict[str, Path]
    seconds: float
    report: dict[str, Any]


class _Lines(io.StringIO):
    """A text stream that hands each line to ``log``."""

    def __init__(self, log: Callable[[str], None]) -> None:
        super().__init__()
        self._log = log
        self._buf = ''

    def write(self, s: str) -> int:
        self._buf += s
        *lines, self._buf = self._buf.split('\n')
        for line in lines:
            self._log(line)
        return len(s)

    def flush(self) -> None:
        return None


def plot(report: dict[str, Any], path: Path, cells: int) -> None:
    """Success and MAE per grasp of a lot: the last cell, heard the fleet vs heard nothing."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    kinds = [('novel', '-'), ('recurring', '--')]
    for k, style in kinds:
        for policy in ('fleet', 'alone'):
            c = report['per_grasp'][k][policy]
            x = range(1, len(c['success']) + 1)
            label = f'{k} lots, {LABELS[policy]}'
            color = 'tab:blue' if policy == 'fleet' else 'tab:gray'
            axes[0].plot(x, c['success'], style, color=color, marker='o', label=label)
            axes[1].plot(x, c['mae_g'], style, color=color, marker='o', label=label)
    first = report['config']['first']
    for ax, ylabel in zip(
        axes, ('success rate (|w - target| <= tol)', 'MAE |w - mu|, g'), strict=True
    ):
        ax.axvspan(0.5, first + 0.5, color='tab:orange', alpha=0.08)
        ax.set_xlabel('grasp of the lot')
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(
        f'cell {cells} meets the lots cells 1..{cells - 1} closed: cold start '
        f'(first {first} grasps shaded)'
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_fleet_demo(
    cells: int, out_dir: Path, log: Callable[[str], None], quick: bool = False
) -> FleetDemoResult:
    """Run the demo with ``cells`` cells (>= 2) on one split; write JSON and the figure."""
    if cells < 2:
        raise ValueError(f'--cells needs at least 2 cells (senders and a receiver), got {cells}')
    start = time.perf_counter()
    cfg = FleetEvalConfig(senders=cells - 1)
    if quick:
        cfg = cfg.quick()
    lots = cfg.lots
    cfg = replace(cfg, lots=replace(lots, eval=replace(lots.eval, splits=1)))
    log(
        f'fleet demo: cells 1..{cells - 1} meet the held-out lots and close them; cell {cells} '
        'then meets the same lots, beside a cell that heard nothing'
    )
    report = run_fleet_evaluation(cfg, _Lines(log))
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {'summary': out_dir / 'demo_fleet.json', 'figure': out_dir / 'fleet_cold_start.png'}
    files['summary'].write_text(json.dumps(report, indent=1) + '\n')
    plot(report, files['figure'], cells)
    return FleetDemoResult(table(report), files, time.perf_counter() - start, report)
