"""Held-out environments of the lot evaluation: the split's unseen sessions plus extra ones.

Per split (seeded by the split's seed): the split's unseen dataset sessions, ``recurring``
extra environments of a (material, condition) that some training session has (new cell
seeds, random factory), and ``novel`` extra environments whose condition is in no table: a
start latent drawn uniformly in the box of the material's prototypes widened by 25 % per
side, kept only if it is at least ``NOVEL_MIN_DIST`` from every prototype (distance in
units of the box's side per dimension), with a random prototype's drift rates. An
environment is *recurring* when its (material, condition) appears among the training
sessions' facts.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from trendid_ros.core.model import GraspModel
from trendid_ros.core.session import FloatArray, Session
from trendid_ros.core.sim import Condition, SessionPlan, SimCell, SimConfig, session_plans
from trendid_ros.evaluation.closed_loop import Cell

NOVEL_MIN_DIST = 0.3
"""Least distance of a novel start latent from every prototype, box-side units (max norm)."""
LOT_DATE = '2026-06-01'
"""Date of the extra environments (their stamps; no training session falls on it)."""


@dataclass(frozen=True)
class Environment:
    """One held-out environment (a lot): factory, material and condition of a cell."""

    name: str
    """Unique name within the split."""
    factory: str
    """Factory ``f1``..."""
    material: str
    """Material name."""
    condition: int
    """Index into the material's conditions (-1: a novel condition, `prototype`)."""
    seed: int
    """The cell's seed."""
    date: str
    """ISO date of the cell (its start stamp)."""
    recurring: bool
    """Whether (material, condition) appears among the training sessions."""
    prototype: Condition | None = None
    """The novel condition (None: the material's table entry)."""

    def cell(self, cfg: SimConfig) -> SimCell:
        """A fresh cell of this environment."""
        cond = max(self.condition, 0)
        return SimCell(
            cfg, self.factory, self.material, self.seed, cond, self.date, self.prototype
        )


@dataclass(frozen=True)
class LotData:
    """An environment played offline with uniform random depths (as the dataset is)."""

    env: Environment
    """The environment."""
    feats: FloatArray
    """(n, Df) features under the split's model."""
    depths_mm: FloatArray
    """(n,) executed depths, mm."""
    weights_g: FloatArray
    """(n,) weighed results, g."""
    times_s: FloatArray
    """(n,) stamps, s."""

    def __len__(self) -> int:
        return len(self.times_s)

    def shifted(self, start_s: float) -> LotData:
        """The same grasps with stamps moved to begin at start_s."""
        t = self.times_s - self.times_s[0] + start_s
        return LotData(self.env, self.feats, self.depths_mm, self.weights_g, t)


def groups(sessions: Sequence[Session]) -> set[tuple[str, int]]:
    """(material, condition) of every session whose facts have them."""
    out = set()
    for s in sessions:
        if 'material' in s.facts and 'condition' in s.facts:
            out.add((s.facts['material'], int(s.facts['condition'])))
    return out


def novel_condition(cfg: SimConfig, material: str, rng: np.random.Generator) -> Condition:
    """A condition of ``material`` away from all its prototypes (module docstring)."""
    protos = cfg.material(material).conditions
    starts = np.array([c.start for c in protos])
    lo, hi = starts.min(0), starts.max(0)
    side = np.maximum(hi - lo, 1e-9)
    for _ in range(1000):
        x = rng.uniform(lo - 0.25 * side, hi + 0.25 * side)
        if np.min(np.max(np.abs(starts - x) / side, axis=1)) >= NOVEL_MIN_DIST:
            rates = protos[int(rng.integers(len(protos)))].rate_per_h
            return Condition((float(x[0]), float(x[1]), float(x[2])), rates)
    raise RuntimeError(f'no novel condition of {material} found')  # pragma: no cover


def split_environments(
    cfg: SimConfig,
    train: Sequence[Session],
    unseen_indices: Sequence[int],
    recurring: int,
    novel: int,
    seed: int,
) -> list[Environment]:
    """The split's unseen sessions, then the recurring and the novel extras (module doc)."""
    known = groups(train)
    plans = session_plans(cfg)
    envs = [
        plan_environment(plans[i], (plans[i].material, plans[i].condition) in known)
        for i in unseen_indices
    ]
    rng = np.random.default_rng([seed, 13])
    pool = sorted(known)
    for k in range(recurring):
        material, condition = pool[int(rng.integers(len(pool)))]
        factory = cfg.factories[int(rng.integers(len(cfg.factories)))]
        name = f'{factory}_{material}_c{condition}_r{k}'
        envs.append(Environment(name, factory, material, condition, _seed(rng), LOT_DATE, True))
    for k in range(novel):
        material = cfg.materials[int(rng.integers(len(cfg.materials)))]
        factory = cfg.factories[int(rng.integers(len(cfg.factories)))]
        proto = novel_condition(cfg, material, rng)
        name = f'{factory}_{material}_novel{k}'
        envs.append(Environment(name, factory, material, -1, _seed(rng), LOT_DATE, False, proto))
    return envs


def plan_environment(plan: SessionPlan, recurring: bool = False) -> Environment:
    """The environment of a dataset session's plan (its cell's factory, material, seed)."""
    return Environment(
        plan.name, plan.factory, plan.material, plan.condition, plan.seed, plan.date, recurring
    )


def _seed(rng: np.random.Generator) -> int:
    return int(rng.integers(1, 2**31 - 1))


def play_offline(
    cfg: SimConfig, env: Environment, cell: Cell, model: GraspModel, n: int
) -> LotData:
    """N grasps of the environment (in ``cell``, fresh) at uniform random depths, with features."""
    rng = np.random.default_rng([env.seed, 1])
    px = cfg.image_px
    images = np.empty((n, px, px), dtype=np.float32)
    depths = rng.uniform(cfg.depth_min_mm, cfg.depth_max_mm, size=n)
    weights, times = np.empty(n), np.empty(n)
    for j in range(n):
        images[j], times[j] = cell.observe()
        weights[j] = cell.grasp(float(depths[j]))
    feats = np.asarray(model.features(images, cfg.calibration(env.factory)), dtype=np.float64)
    return LotData(env, feats, depths, weights, times)


def pair_up(lots: Sequence[LotData]) -> list[tuple[LotData, LotData]]:
    """Disjoint back-to-back pairs, preferring a different factory and material, then one.

    Greedy in order: each unpaired lot takes the first later one that differs in both,
    else in either, else any.
    """
    left = list(range(len(lots)))
    pairs = []
    while len(left) >= 2:
        a = left.pop(0)
        ea = lots[a].env

        def rank(b: int, ea: Environment = ea) -> int:
            eb = lots[b].env
            return (eb.factory == ea.factory) + (eb.material == ea.material)

        b = min(left, key=lambda i: (rank(i), left.index(i)))
        left.remove(b)
        pairs.append((lots[a], lots[b]))
    return pairs
