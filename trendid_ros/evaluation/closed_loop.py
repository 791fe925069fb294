"""Closed loop on a simulated cell: a policy picks each insertion depth, the cell weighs it.

Per grasp j: observe the next image, the policy picks one of K candidate depths, the cell
grasps there and returns the weight w_j, the policy learns (image, depth, w_j, t_j). A grasp
succeeds when |w_j - target| <= tol; the success rate counts grasps j >= warm-up.

Packs (`run_packs`): the same cycle under the node's ``average_quantity`` policy and pack rule
(`core.policy`, `core.packs`: one rule, the node's), a lot of packs of one grasp or more, and
the lot's compliance with the average-quantity rules (`core.average_quantity`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from trendid_ros.core.average_quantity import Compliance
from trendid_ros.core.metrics import FloatArray
from trendid_ros.core.packs import PackAccumulator, PackConfig
from trendid_ros.core.policy import choose_depth
from trendid_ros.core.session import Grasp, ImageArray
from trendid_ros.evaluation.prequential import Adapter, Query


class Cell(Protocol):
    """What the loop needs of a cell: an image to grasp from and a scale."""

    def observe(self) -> tuple[ImageArray, float]:
        """Image of the next candidate region (mm) and its time (s)."""
        ...

    def grasp(self, depth_mm: float) -> float:
        """Grasp the last observed region at this depth; the weight in grams."""
        ...


class Policy(Protocol):
    """Picks a candidate depth for each image and learns from the weighed result."""

    def decide(self, query: Query) -> int:
        """Index into ``query.depths_mm`` of the depth to execute."""
        ...

    def learn(self, grasp: Grasp) -> None:
        """The weighed grasp just executed."""
        ...


Chooser = Callable[[FloatArray, FloatArray, FloatArray], int]
"""(depths_mm, mu, sigma) -> index of the depth to execute (e.g. max P(|w - target| <= tol))."""


class PredictivePolicy:
    """Predict N(mu_k, sigma_k^2) for every candidate with an adapter, then choose."""

    def __init__(self, adapter: Adapter, choose: Chooser) -> None:
        self._adapter = adapter
        self._choose = choose

    def decide(self, query: Query) -> int:
        """The chooser's pick under the adapter's predicted distributions."""
        mu, sigma = self._adapter.predict(query)
        return self._choose(query.depths_mm, mu, sigma)

    def learn(self, grasp: Grasp) -> None:
        """Hand the labelled grasp to the adapter (online update)."""
        self._adapter.learn([grasp])


class FixedDepthPolicy:
    """Always the same candidate depth; learns nothing."""

    def __init__(self, index: int) -> None:
        self._index = index

    def decide(self, query: Query) -> int:
        """The fixed index."""
        return self._index

    def learn(self, grasp: Grasp) -> None:
        """Nothing to learn."""


@dataclass(frozen=True)
class ClosedLoopRun:
    """The grasps of one closed-loop run."""

    depths_mm: FloatArray
    """(T,) executed depths, mm."""
    weights_g: FloatArray
    """(T,) weighed results, grams."""
    success: npt.NDArray[np.bool_]
    """(T,) whether |w - target| <= tol."""
    warmup: int
    """Leading grasps not counted in the success rate."""

    @property
    def success_rate(self) -> float:
        """Fraction of grasps j >= warm-up within tolerance."""
        return float(np.mean(self.success[self.warmup :]))

    @staticmethod
    def pooled_rate(runs: Sequence[ClosedLoopRun]) -> float:
        """Success rate over the counted grasps of several runs together."""
        hits = np.concatenate([r.success[r.warmup :] for r in runs])
        return float(np.mean(hits))


def run_closed_loop(
    cell: Cell,
    policy: Policy,
    candidates_mm: FloatArray,
    n_grasps: int,
    target_g: float,
    tol_g: float,
    warmup: int = 0,
) -> ClosedLoopRun:
    """Drive `cell` for `n_grasps` grasps with `policy` over the candidate depths."""
    if not 0 <= warmup < n_grasps:
        raise ValueError(f'warm-up {warmup} must be below the number of grasps {n_grasps}')
    depths, weights = np.empty(n_grasps), np.empty(n_grasps)
    for j in range(n_grasps):
        image, t_s = cell.observe()
        k = policy.decide(Query(j, image, float(t_s), candidates_mm))
        depth = float(candidates_mm[k])
        w = float(cell.grasp(depth))
        depths[j], weights[j] = depth, w
        policy.learn(Grasp(image, depth, w, float(t_s)))
    success = np.abs(weights - target_g) <= tol_g
    return ClosedLoopRun(depths, weights, success, warmup)


@dataclass(frozen=True)
class PackRun:
    """The packs of one lot filled under the average-quantity policy (`run_packs`)."""

    weights_g: FloatArray
    """(P,) weight of each pack of the lot, grams."""
    grasps: npt.NDArray[np.int64]
    """(P,) grasps in each pack (1 + top-ups)."""
    mu_g: FloatArray
    """(G,) predicted mean of each counted grasp at its executed depth, grams."""
    sigma_g: FloatArray
    """(G,) predicted std of each counted grasp, grams."""
    grasp_weights_g: FloatArray
    """(G,) weighed result of each counted grasp, grams."""
    compliance: Compliance
    """The lot's packs against the average-quantity rules."""


def run_packs(
    cell: Cell,
    adapter: Adapter,
    candidates_mm: FloatArray,
    config: PackConfig,
    lot_packs: int,
    warmup: int = 0,
) -> PackRun:
    """Fill `lot_packs` packs from `cell` under the node's ``average_quantity`` policy.

    Each grasp as in the node: the pack accumulator's aim (`PackAccumulator.aim`), the
    adapter's N(mu_k, sigma_k^2) at every candidate, `choose_depth` with that aim; the weight
    goes into the pack (`PackAccumulator.weighed`) and to the adapter as a labelled grasp (a
    top-up too). The first ``warmup`` grasps (the shots) fill packs that are not counted: the
    lot starts at the first new pack after them (`PackAccumulator.new_lot`), its running-mean
    controller from there.
    """
    if lot_packs < 1 or warmup < 0:
        raise ValueError(f'need lot_packs >= 1 and warmup >= 0, got {lot_packs}, {warmup}')
    packs = PackAccumulator(config)
    counted = warmup == 0
    mus: list[float] = []
    sigmas: list[float] = []
    ws: list[float] = []
    j = 0
    while len(packs.lot) < lot_packs or not counted:
        if not counted and j >= warmup and packs.open_pack is None:
            packs.new_lot()
            counted = True
        aim = packs.aim()
        image, t_s = cell.observe()
        mu, sigma = adapter.predict(Query(j, image, float(t_s), candidates_mm))
        k = choose_depth(
            candidates_mm,
            mu,
            sigma,
            aim.target_g,
            config.tolerance.t1_g,
            'average_quantity',
            aim=aim.quantity,
        )
        depth = float(candidates_mm[k])
        w = float(cell.grasp(depth))
        adapter.learn([Grasp(image, depth, w, float(t_s))])
        packs.weighed(w, float(t_s), float(t_s))
        if counted:
            mus.append(float(mu[k]))
            sigmas.append(float(sigma[k]))
            ws.append(w)
        j += 1
    lot = packs.lot
    return PackRun(
        np.array([p.weight_g for p in lot]),
        np.array([p.grasps for p in lot], dtype=np.int64),
        np.array(mus),
        np.array(sigmas),
        np.array(ws),
        packs.compliance(),
    )
