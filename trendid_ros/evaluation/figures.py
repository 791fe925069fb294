"""Figures of the evaluation (PNG, matplotlib's Agg backend, no display needed).

- Trend space (the paper's Figs. 4 and 5): each training session's trained trajectory
  z_1..z_N, one colour per session (dot = start), with the unseen sessions' online estimates
  overlaid (black, one marker style each, star = the estimate after the shots). With d > 2
  the plane is the first two principal axes of the training points; with d = 1, z is drawn
  against the grasp index.
- Adaptation: MAE (mean +- std over splits) against the number of shots M: pure few-shot
  (adapted on M shots, then frozen; common grasps) and prequential (online after M shots).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use('Agg')

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from trendid_ros.core.metrics import FloatArray
from trendid_ros.evaluation.report import ReportError

Trajectory = tuple[str, FloatArray]
"""A named (N, d) Trend trajectory."""
UNSEEN_STYLES = ('.-', 'x--', '^:', 's-.')
"""Marker and line style of each unseen session's estimate (all black; star = first)."""


def _plane(train: Sequence[Trajectory]) -> tuple[FloatArray, FloatArray]:
    """Centre and (d, 2) basis of the plotting plane: identity for d = 2, else PCA."""
    pts = np.concatenate([z for _, z in train])
    centre = pts.mean(axis=0)
    d = pts.shape[1]
    if d == 2:
        return np.zeros(2), np.eye(2)
    _, _, vt = np.linalg.svd(pts - centre, full_matrices=False)
    return centre, np.asarray(vt[:2].T, dtype=np.float64)


def _save(fig: Figure, path: Path) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=110)
    except OSError as e:
        raise ReportError(f'cannot write the figure {path}: {e.strerror}') from e
    finally:
        plt.close(fig)


def plot_trend_space(
    train: Sequence[Trajectory], unseen: Sequence[Trajectory], path: Path, title: str
) -> None:
    """Training trajectories coloured by session, unseen estimates overlaid in black."""
    fig, ax = plt.subplots(figsize=(7.0, 5.5))
    cmap = plt.get_cmap('tab20')
    d = train[0][1].shape[1]
    if d == 1:
        for k, (name, z) in enumerate(train):
            ax.plot(z[:, 0], color=cmap(k % 20), lw=1.2, label=name)
        for k, (name, z) in enumerate(unseen):
            style = UNSEEN_STYLES[k % len(UNSEEN_STYLES)]
            ax.plot(z[:, 0], style, color='black', lw=1.5, label=f'unseen {name}')
        ax.set_xlabel('grasp index')
        ax.set_ylabel('z')
    else:
        centre, basis = _plane(train)
        for k, (name, z) in enumerate(train):
            p = (z - centre) @ basis
            ax.plot(p[:, 0], p[:, 1], color=cmap(k % 20), lw=1.2, label=name)
            ax.plot(p[:1, 0], p[:1, 1], 'o', color=cmap(k % 20), ms=4)
        for k, (name, z) in enumerate(unseen):
            p = (z - centre) @ basis
            style = UNSEEN_STYLES[k % len(UNSEEN_STYLES)]
            ax.plot(p[:, 0], p[:, 1], style, color='black', lw=1.5, ms=5, label=f'unseen {name}')
            ax.plot(p[:1, 0], p[:1, 1], '*', color='black', ms=11)
        axis = 'z' if d == 2 else 'PC'
        ax.set_xlabel(f'{axis}1')
        ax.set_ylabel(f'{axis}2')
    ax.set_title(title)
    ax.legend(fontsize=6, ncol=2, loc='best', frameon=False)
    fig.tight_layout()
    _save(fig, path)


@dataclass(frozen=True)
class CurvePanel:
    """One panel of the adaptation figure."""

    title: str
    """Panel title."""
    mae: Mapping[str, Sequence[Sequence[float]]]
    """mae[method][j]: per-split MAE at shots[j]."""
    floors: Mapping[str, Sequence[float]]
    """Per-split MAE of reference methods, drawn as horizontal lines."""


def plot_adaptation(shots: Sequence[int], panels: Sequence[CurvePanel], path: Path) -> None:
    """MAE (mean +- std over splits) against the number of shots, one panel each."""
    fig, axes = plt.subplots(1, len(panels), figsize=(6.0 * len(panels), 4.5), squeeze=False)
    x = np.asarray(shots, dtype=np.float64)
    for ax, panel in zip(axes[0], panels, strict=True):
        for name, per_m in panel.mae.items():
            m = np.array([np.mean(v) for v in per_m])
            s = np.array([np.std(v) for v in per_m])
            ax.errorbar(x, m, yerr=s, marker='o', capsize=3, label=name)
        for name, values in panel.floors.items():
            level = float(np.mean(values))
            ax.axhline(level, ls='--', lw=1.0, color='grey')
            ax.annotate(name, (x[-1], level), fontsize=7, va='bottom', ha='right')
        ax.set_title(panel.title, fontsize=10)
        ax.set_xlabel('shots M')
        ax.set_ylabel('MAE (g)')
        ax.set_xticks(x)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)
