"""The demo's figures, drawn by the evaluation's plotting functions.

- ``trend_space.png``: the Trend model's training sessions' trajectories in the learned Trend
  space, with the z the node published after each grasp of every demo environment overlaid.
- ``lots.png``: the lots. Left: the Trend node's z after every grasp of all environments in
  the order played, the cell's (unannounced) lot switches as dashed lines, the node's
  detections as red triangles. Right: the lot library in the Trend space after the demo
  (each lot's start state, the component a new lot may start from: the training sessions'
  in grey, the lots the node closed as numbered stars) with the node's trajectory.
- ``adaptation.png``: MAE of grasps M+1..M+B (B = the table's ``shots``) against M, the
  labelled grasps the node had seen, mean +- std over the environments, Trend vs no Trend,
  with the physics oracle's MAE as the floor.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from trendid_ros.core.lots import LotLibrary
from trendid_ros.core.model import GraspModel
from trendid_ros.demo.config import LABELS, METHODS
from trendid_ros.demo.results import Run
from trendid_ros.evaluation.figures import CurvePanel, plot_adaptation, plot_trend_space
from trendid_ros.evaluation.report import ReportError


def trend_space(model: GraspModel, runs: Sequence[Run], path: Path) -> bool:
    """Draw the Trend space figure; False (nothing drawn) without a Trend or trajectories."""
    d = model.trend_dim
    train = [(s.name, s.states[:, :d]) for s in model.sessions]
    unseen = [(r.env.name, r.trend_z) for r in runs if r.method == 'trend' and len(r.trend_z)]
    if d == 0 or not train or not unseen:
        return False
    plot_trend_space(
        train,
        unseen,
        path,
        f'Trend space: {len(train)} training sessions (colour),\n'
        f'the node estimates in {len(unseen)} unseen demo environments (black, star = grasp 1)',
    )
    return True


def adaptation(runs: Sequence[Run], block: int, path: Path) -> None:
    """Draw the adaptation curve (module docstring)."""
    n = min(len(r) for r in runs)
    starts = list(range(0, n, block))
    envs = list(dict.fromkeys(r.env for r in runs))

    def err(r: Run) -> np.ndarray:
        return np.abs(r.weight_g - r.mean_g)

    mae = {
        LABELS[m]: [
            [float(err(r)[m0 : m0 + block].mean()) for r in runs if r.method == m] for m0 in starts
        ]
        for m in METHODS
    }
    oracle = [
        float(np.abs(r.weight_g - r.expected_g)[:n].mean()) for r in runs if r.method == 'trend'
    ]
    panel = CurvePanel(
        f'closed loop on {len(envs)} unseen environments (mean +- std):\n'
        f'MAE of grasps M+1..M+{block}, the node online after M labelled grasps',
        mae,
        {'physics oracle': oracle},
    )
    plot_adaptation(starts, [panel], path)


def lots(runs: Sequence[Run], library: LotLibrary | None, path: Path) -> bool:
    """Draw the lot figure (module docstring); False (nothing drawn) without a Trend."""
    import matplotlib.pyplot as plt

    trend = [r for r in runs if r.method == 'trend' and len(r.trend_z)]
    if not trend or trend[0].trend_z.shape[1] < 1:
        return False
    fig, (left, right) = plt.subplots(1, 2, figsize=(12.0, 4.8))
    z = np.concatenate([r.trend_z for r in trend])
    d = z.shape[1]
    x = np.arange(1, len(z) + 1)
    for j in range(min(d, 2)):
        left.plot(x, z[:, j], lw=1.2, label=f'z{j + 1}')
    at = 0
    for k, r in enumerate(trend):
        if k:
            left.axvline(at + 0.5, color='grey', ls='--', lw=1.0)
        again = f' = env {r.env.recurring + 1}' if r.env.recurring >= 0 else ''
        left.text(at + 1, z.max(), f'env {k + 1}{again}', fontsize=7, va='top')
        for n in r.lots:
            left.plot(at + n.grasp, z[at + n.grasp - 1, 0], 'v', color='red', ms=9)
        at += len(r.trend_z)
    left.plot([], [], 'v', color='red', label='lot change detected')
    left.plot([], [], '--', color='grey', label='the cell switched lots')
    left.set_xlabel('grasp (all environments, in order)')
    left.set_ylabel('Trend z')
    left.set_title('the Trend node online: unannounced lot changes')
    left.legend(fontsize=7, frameon=False)
    if library is not None and d >= 2:
        for rec in library.records:
            zf = rec.start_state[:d]
            if rec.source == 'training':
                right.plot(zf[0], zf[1], 'o', color='lightgrey', ms=5)
        local = [rec for rec in library.records if rec.source == 'local']
        for k, rec in enumerate(local):
            zf = rec.start_state[:d]
            right.plot(zf[0], zf[1], '*', color='C3', ms=13)
            right.annotate(f'lot {k + 1} ({rec.grasps} grasps)', zf[:2], fontsize=7)
        right.plot([], [], 'o', color='lightgrey', label='library: training sessions')
        right.plot([], [], '*', color='C3', label='library: lots the node closed')
        right.plot(z[:, 0], z[:, 1], '.-', color='black', lw=0.8, ms=3, label='node z')
        right.set_xlabel('z1')
        right.set_ylabel('z2')
        right.set_title(f'lot library after the demo ({len(library.records)} lots): start states')
        right.legend(fontsize=7, frameon=False)
    else:
        right.set_axis_off()
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=110)
    except OSError as e:
        raise ReportError(f'cannot write the figure {path}: {e.strerror}') from e
    finally:
        plt.close(fig)
    return True
