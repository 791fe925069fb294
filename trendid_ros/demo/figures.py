"""The demo's figures, drawn by the evaluation's plotting functions.

- ``trend_space.png``: the Trend model's training sessions' trajectories in the learned Trend
  space, with the z the node published after each grasp of every demo environment overlaid.
- ``adaptation.png``: MAE of grasps M+1..M+B (B = the table's ``shots``) against M, the
  labelled grasps the node had seen, mean +- std over the environments, Trend vs no Trend,
  with the physics oracle's MAE as the floor.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from trendid_ros.core.evaluation.figures import CurvePanel, plot_adaptation, plot_trend_space
from trendid_ros.core.model import GraspModel
from trendid_ros.demo.config import LABELS, METHODS
from trendid_ros.demo.results import Run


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
