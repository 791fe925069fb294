"""Model-free baselines: the physics oracle and the best fixed depth.

- physics oracle: N(E[w], s(E[w])^2) with the simulator's expected weight at the true latent
  state and its true noise std s = noise_floor_g + noise_rel * E[w] (the floor of any method);
- fixed depth: the candidate depth a* = argmax_k (1/|S_k|) sum_{i in S_k} 1[|w_i - target| <= tol]
  over the training grasps S_k whose executed depth is nearest to candidate k.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np

from trendid_ros.core.metrics import FloatArray
from trendid_ros.core.session import Grasp, Session
from trendid_ros.evaluation.prequential import Query, Unlabelled

NoiseStd = Callable[[FloatArray], FloatArray]
"""Expected weight (g) -> true noise std (g) of the simulator."""


class SessionOracle:
    """Physics oracle on a recorded simulated session: its per-grasp expected weight."""

    def __init__(self, inputs: Unlabelled, noise_std: NoiseStd) -> None:
        if inputs.expected_g is None:
            raise ValueError(f'session {inputs.name} has no expected weights (not simulated?)')
        self._mu = np.asarray(inputs.expected_g, dtype=np.float64)
        self._sigma = np.asarray(noise_std(self._mu), dtype=np.float64)

    def predict(self, query: Query) -> tuple[FloatArray, FloatArray]:
        """E[w] and its noise std for grasp ``query.index`` at its executed depth."""
        i = query.index
        return self._mu[i : i + 1], self._sigma[i : i + 1]

    def learn(self, grasps: Sequence[Grasp]) -> None:
        """The oracle knows everything already."""


class OracleCell(Protocol):
    """A simulated cell that reveals its physics for the last observed image."""

    def expected_weight(self, depths_mm: FloatArray) -> FloatArray:
        """(K,) expected weight, g."""
        ...

    def noise_std(self, depths_mm: FloatArray) -> FloatArray:
        """(K,) noise std, g."""
        ...


class CellOracle:
    """Physics oracle in the closed loop: the cell's own expected weight and noise."""

    def __init__(self, cell: OracleCell) -> None:
        self._cell = cell

    def predict(self, query: Query) -> tuple[FloatArray, FloatArray]:
        """The cell's E[w] and noise std at every candidate depth of the current image."""
        depths = query.depths_mm
        return (
            np.asarray(self._cell.expected_weight(depths), dtype=np.float64),
            np.asarray(self._cell.noise_std(depths), dtype=np.float64),
        )

    def learn(self, grasps: Sequence[Grasp]) -> None:
        """The oracle knows everything already."""


def best_fixed_depth(
    sessions: Sequence[Session],
    candidates_mm: FloatArray,
    target_g: float,
    tol_g: float,
    min_count: int = 5,
) -> int:
    """Index of the candidate depth with the highest in-tolerance rate on training grasps.

    Each training grasp counts for the candidate nearest its executed depth; candidates with
    fewer than `min_count` grasps are skipped (ties: the first).
    """
    depths = np.concatenate([s.depths_mm for s in sessions])
    weights = np.concatenate([s.weights_g for s in sessions])
    nearest = np.argmin(np.abs(depths[:, None] - candidates_mm[None, :]), axis=1)
    hit = np.abs(weights - target_g) <= tol_g
    rate = np.full(len(candidates_mm), -1.0)
    for k in range(len(candidates_mm)):
        sel = nearest == k
        if sel.sum() >= min_count:
            rate[k] = float(hit[sel].mean())
    if np.all(rate < 0):
        raise ValueError(
            f'no candidate depth has {min_count} training grasps near it '
            f'({len(depths)} grasps over {len(candidates_mm)} candidates)'
        )
    return int(np.argmax(rate))
