"""The demo's environment replayed in-process on the depths a run executed.

`SimCell` is deterministic given its seed and the depths it is sent (times, regions and drift
do not depend on the depths), so replaying ``observe(); grasp(depth_i)`` reproduces every
weight ``sim_cell`` published: a check that the topics were joined grasp by grasp without a
slip, and the physics oracle's E[w] at each executed depth (the MAE's noise floor);
`oracle_success`: the oracle's own closed loop on the environment (the success floor). A MuJoCo
world's cell (``world``) is deterministic the same way (one thread, same seed and depths) but
has no E[w]: its expected weights are NaN.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from trendid_ros.core.policy import choose_depth
from trendid_ros.core.session import FloatArray
from trendid_ros.core.sim import SimCell, SimConfig
from trendid_ros.demo.config import Environment
from trendid_ros.evaluation.baselines import CellOracle
from trendid_ros.evaluation.closed_loop import PredictivePolicy, run_closed_loop
from trendid_ros.nodes import ros_messages

if TYPE_CHECKING:
    from trendid_ros.core.world import WorldConfig

WEIGHT_ATOL_G = 1e-9
"""Largest difference between a published and a replayed weight that counts as equal, g."""


def replay(
    env: Environment, sim: SimConfig, depths_mm: FloatArray, world: WorldConfig | None = None
) -> tuple[FloatArray, FloatArray]:
    """(weights, expected weights) (n,) of the environment grasped at ``depths_mm``.

    ``world``: the environment's MuJoCo cell (expected weights NaN: no E[w] there).
    """
    cell = env.cell(sim, world)
    weights, expected = np.empty(len(depths_mm)), np.full(len(depths_mm), np.nan)
    for i, depth in enumerate(depths_mm):
        cell.observe()
        if isinstance(cell, SimCell):
            expected[i] = cell.expected_weight([depth])[0]
        weights[i] = cell.grasp(float(depth))
    return weights, expected


def oracle_success(
    env: Environment, sim: SimConfig, grasps: int, candidates: int
) -> npt.NDArray[np.bool_]:
    """(grasps,) whether each grasp of the physics oracle's own closed loop lands in tolerance.

    The evaluation's closed loop (`run_closed_loop`, `CellOracle`) on the environment's cell
    from its start, each depth chosen by the node's default policy (`max_in_tolerance`,
    ``candidates`` depths over the simulator's range) on the cell's true E[w] and noise std:
    the success the node's models are measured against in the demo's table (no learning, no
    lag: what the best predictor of this environment achieves).
    """
    cell = env.cell(sim)
    assert isinstance(cell, SimCell), 'the physics oracle needs the closed-form simulator'
    depths = np.linspace(sim.depth_min_mm, sim.depth_max_mm, candidates)
    target, tol = sim.target_weight_g, sim.tolerance_g

    def choose(d: FloatArray, mu: FloatArray, sd: FloatArray) -> int:
        return choose_depth(d, mu, sd, target, tol, 'max_in_tolerance')

    policy = PredictivePolicy(CellOracle(cell), choose)
    return run_closed_loop(cell, policy, depths, grasps, target, tol).success


def stamps(
    env: Environment, sim: SimConfig, n: int, world: WorldConfig | None = None
) -> FloatArray:
    """(n,) image stamps of the environment's first n grasps, as sent on the wire, s."""
    cell = env.cell(sim, world)
    return np.array(
        [ros_messages.stamp_to_s(ros_messages.s_to_stamp(cell.observe()[1])) for _ in range(n)]
    )


def first_mismatch(published_g: FloatArray, replayed_g: FloatArray) -> int | None:
    """Index of the first grasp whose published weight is not the replayed one (None: all)."""
    bad = np.flatnonzero(np.abs(published_g - replayed_g) > WEIGHT_ATOL_G)
    return int(bad[0]) if len(bad) else None
