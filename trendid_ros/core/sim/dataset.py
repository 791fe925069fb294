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
from dataclasses import dataclass

import numpy as np

from trendid_ros.core.session import Session
from trendid_ros.core.sim.cell import SimCell
from trendid_ros.core.sim.config import LATENT_NAMES, SimConfig


@dataclass(frozen=True)
class SessionPlan:
    """What defines one simulated session's environment."""

    index: int
    """Position in the dataset."""
    factory: str
    """Factory name, ``f1``..."""
    material: str
    """Material name."""
    date: str
    """ISO date."""
    condition: int
    """Index of the material's prototype condition."""
    seed: int
    """The cell's seed (32 bits)."""
    dataset_seed: int
    """The master seed of the dataset (`SimConfig.seed`)."""

    @property
    def name(self) -> str:
        """Session name ``<factory>_<material>_<date>``."""
        return f'{self.factory}_{self.material}_{self.date}'

    def cell(self, cfg: SimConfig) -> SimCell:
        """A fresh cell for this session's environment."""
        return SimCell(cfg, self.factory, self.material, self.seed, self.condition, self.date)

    def facts(self) -> dict[str, str]:
        """Session facts (strings, for bag metadata)."""
        return {
            'factory': self.factory,
            'material': self.material,
            'date': self.date,
            'seed': str(self.seed),
            'dataset_seed': str(self.dataset_seed),
            'session_index': str(self.index),
            'condition': str(self.condition),
            'latent_names': ','.join(LATENT_NAMES),
            'simulated': 'true',
        }


def _balanced(n: int, k: int, rng: np.random.Generator) -> list[int]:
    """The first n labels of shuffled rounds, each a permutation of 0..k-1."""
    out: list[int] = []
    while len(out) < n:
        out.extend(int(i) for i in rng.permutation(k))
    return out[:n]


def session_plans(cfg: SimConfig) -> list[SessionPlan]:
    """The plan of every session of the dataset (module docstring)."""
    n = len(cfg.materials) * cfg.sessions_per_material
    root = np.random.SeedSequence(cfg.seed)
    children = root.spawn(n + 1)
    rng = np.random.default_rng(children[n])
    start = dt.date.fromisoformat(cfg.start_date)
    plans: list[SessionPlan] = []
    for material in cfg.materials:
        k = cfg.sessions_per_material
        factories = _balanced(k, cfg.n_factories, rng)
        conditions = _balanced(k, len(cfg.material(material).conditions), rng)
        days = np.cumsum(rng.integers(1, cfg.max_days_between + 1, size=k)) - 1
        for j in range(k):
            i = len(plans)
            plans.append(
                SessionPlan(
                    index=i,
                    factory=cfg.factories[factories[j]],
                    material=material,
                    date=(start + dt.timedelta(days=int(days[j]))).isoformat(),
                    condition=conditions[j],
                    seed=int(children[i].generate_state(1)[0]),
                    dataset_seed=cfg.seed,
                )
            )
    return plans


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
