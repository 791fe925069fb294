"""The simulated dataset: sessions planned from the master seed and run through `SimCell`.

Sessions are listed material by material (all of ``materials[0]`` first), each material's
in date order. Per material, dates advance 1..``max_days_between`` days from ``start_date``;
factories are dealt in shuffled balanced rounds (f1..fn each round) and conditions likewise,
so every condition recurs on several dates and usually in several factories. Session i's
seed is SeedSequence(cfg.seed).spawn(n)[i] reduced to 32 bits, written into its facts
together with the condition, so `session_cell` or `cell_from_facts` rebuild its environment.
The exploration policy draws depths uniformly in [depth_min_mm, depth_max_mm] from a stream
of its own.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from trendid_ros.core.session import Session
from trendid_ros.core.sim.cell import SimCell
from trendid_ros.core.sim.config import LATENT_NAMES, SimConfig


@dataclass(frozen=True)
class PlannedSession:
    """What defines one planned session's environment (`SessionPlan`, the world's plan)."""

    index: int
    """Position in the dataset."""
    factory: str
    """Factory name, ``f1``..."""
    material: str
    """Material name."""
    date: str
    """ISO date."""
    condition: int
    """Index of the material's condition (the simulator's prototype condition)."""
    seed: int
    """The cell's seed (32 bits)."""

    @property
    def name(self) -> str:
        """Session name ``<factory>_<material>_<date>``."""
        return f'{self.factory}_{self.material}_{self.date}'

    def _facts(self, dataset_seed: int, latent_names: Sequence[str]) -> dict[str, str]:
        """The facts every planned session records (strings, for bag metadata)."""
        return {
            'factory': self.factory,
            'material': self.material,
            'date': self.date,
            'seed': str(self.seed),
            'dataset_seed': str(dataset_seed),
            'session_index': str(self.index),
            'condition': str(self.condition),
            'latent_names': ','.join(latent_names),
            'simulated': 'true',
        }


@dataclass(frozen=True)
class SessionPlan(PlannedSession):
    """What defines one simulated session's environment."""

    dataset_seed: int
    """The master seed of the dataset (`SimConfig.seed`)."""

    def cell(self, cfg: SimConfig) -> SimCell:
        """A fresh cell for this session's environment."""
        return SimCell(cfg, self.factory, self.material, self.seed, self.condition, self.date)

    def facts(self) -> dict[str, str]:
        """Session facts (strings, for bag metadata)."""
        return self._facts(self.dataset_seed, LATENT_NAMES)


def _balanced(n: int, k: int, rng: np.random.Generator) -> list[int]:
    """The first n labels of shuffled rounds, each a permutation of 0..k-1."""
    out: list[int] = []
    while len(out) < n:
        out.extend(int(i) for i in rng.permutation(k))
    return out[:n]


def deal_sessions(
    seed: int,
    materials: Sequence[str],
    per_material: int,
    factories: Sequence[str],
    conditions: Callable[[str], int],
    start_date: str,
    max_days_between: int,
) -> list[tuple[int, str, str, str, int, int]]:
    """(index, factory, material, date, condition, cell seed) of every session (module doc).

    ``conditions(material)``: how many conditions the material has. The world's data set
    (`core.world.dataset`) deals its sessions with this same rule.
    """
    children = np.random.SeedSequence(seed).spawn(len(materials) * per_material + 1)
    rng = np.random.default_rng(children[-1])
    start = dt.date.fromisoformat(start_date)
    out: list[tuple[int, str, str, str, int, int]] = []
    for material in materials:
        dealt = _balanced(per_material, len(factories), rng)
        kinds = _balanced(per_material, conditions(material), rng)
        days = np.cumsum(rng.integers(1, max_days_between + 1, size=per_material)) - 1
        for j in range(per_material):
            i = len(out)
            date = (start + dt.timedelta(days=int(days[j]))).isoformat()
            seed_i = int(children[i].generate_state(1)[0])
            out.append((i, factories[dealt[j]], material, date, kinds[j], seed_i))
    return out


def session_plans(cfg: SimConfig) -> list[SessionPlan]:
    """The plan of every session of the dataset (module docstring)."""
    dealt = deal_sessions(
        cfg.seed,
        cfg.materials,
        cfg.sessions_per_material,
        cfg.factories,
        lambda m: len(cfg.material(m).conditions),
        cfg.start_date,
        cfg.max_days_between,
    )
    return [SessionPlan(*row, dataset_seed=cfg.seed) for row in dealt]


def session_cell(cfg: SimConfig, index: int) -> SimCell:
    """A fresh cell with the environment of dataset session ``index``."""
    plans = session_plans(cfg)
    if not 0 <= index < len(plans):
        raise IndexError(f'session index must be 0..{len(plans) - 1}, got {index}')
    return plans[index].cell(cfg)


def cell_from_facts(cfg: SimConfig, facts: dict[str, str]) -> SimCell:
    """A fresh cell with the environment a simulated session's facts describe."""
    try:
        return SimCell(
            cfg,
            facts['factory'],
            facts['material'],
            int(facts['seed']),
            int(facts['condition']),
            facts['date'],
        )
    except KeyError as e:
        raise ValueError(f'session facts lack {e.args[0]!r}: not a simulated session?') from e


def variant_facts(cfg: SimConfig) -> dict[str, str]:
    """``{'physics_variant': name}`` for a physics variant, {} for ``base`` (facts unchanged)."""
    return {} if cfg.physics_variant == 'base' else {'physics_variant': cfg.physics_variant}


def run_session(cfg: SimConfig, plan: SessionPlan) -> Session:
    """Run one planned session with the uniform exploration policy."""
    cell = plan.cell(cfg)
    rng = np.random.default_rng([plan.seed, 1])
    n, px = cfg.grasps_per_session, cfg.image_px
    images = np.empty((n, px, px), dtype=np.float32)
    depths = rng.uniform(cfg.depth_min_mm, cfg.depth_max_mm, size=n)
    weights = np.empty(n)
    times = np.empty(n)
    latent = np.empty((n, 3))
    expected = np.empty(n)
    for j in range(n):
        images[j], times[j] = cell.observe()
        latent[j] = cell.latent()
        expected[j] = cell.expected_weight(depths[j : j + 1])[0]
        weights[j] = cell.grasp(float(depths[j]))
    return Session(
        name=plan.name,
        images_mm=images,
        depths_mm=depths,
        weights_g=weights,
        times_s=times,
        facts={**plan.facts(), 'mm_per_px': repr(cfg.mm_per_px), **variant_facts(cfg)},
        latent=latent,
        expected_g=expected,
        calibration=cfg.calibration(plan.factory),
    )


def generate_dataset(cfg: SimConfig) -> list[Session]:
    """Every planned session, in plan order (default 20 sessions x 45 grasps)."""
    return [run_session(cfg, plan) for plan in session_plans(cfg)]
