"""What `trendid demo` runs: the unseen environments, their length, the cell's pace."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from trendid_ros.core.cell_protocol import GraspCell
from trendid_ros.core.sim import SimCell, SimConfig

if TYPE_CHECKING:
    from trendid_ros.core.world import WorldConfig

UNSEEN_SEED = 90_000
"""Seed of the demo's first environment; far from the 32-bit seeds the training data draws."""

ENVIRONMENTS = (
    ('f1', 'green_onion', -1),
    ('f2', 'chili', -1),
    ('f1', 'green_onion', 0),
    ('f3', 'green_onion', -1),
)
"""(factory, material, recurring) of the demo's environments, in order: one material lot each,
each starting ``CHANGEOVER_S`` after the last grasp of the one before, the cell switching
from one to the next unannounced (no reset: the node must detect the change itself).
``recurring`` >= 0: the same lot as that earlier environment comes back (its factory,
material and latent condition; a new tray and seed)."""

CHANGEOVER_S = 600.0
"""Time between the last grasp of one environment's lot and the first of the next, s."""

WORLD_GRASP_TIMEOUT_S = 60.0
"""`DemoConfig.grasp_timeout_s` on a MuJoCo world: a grasp there is seconds of physics (docs/
WORLD.md: 0.5-3 s wall on this machine under load), a timeout, not a pace."""

METHODS = ('trend', 'no_trend')
"""The models the demo compares: the Trend model, and the same F with a head without Trend."""

LABELS = {'trend': 'Trend', 'no_trend': 'no Trend'}
"""Display name of each method."""


class DemoError(RuntimeError):
    """The demo cannot go on (a child exited, a timeout, an unusable model); says why."""


def make_out_dir(out: Path) -> None:
    """Create the demo's output directory (DemoError naming it if that fails)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise DemoError(f'cannot create {out}: {e.strerror}') from e


@dataclass(frozen=True)
class Environment:
    """One unseen simulated environment (a ``sim_cell`` run)."""

    factory: str
    """Factory (robot and gripper): f1, f2 or f3."""
    material: str
    """Material: green_onion or chili."""
    seed: int
    """Seed of the cell: tray, latent drift, noise and timing."""
    start_s: float = 0.0
    """UNIX time of the cell's first image (``sim_cell`` parameter ``start_s``; 0: the
    simulator's default start)."""
    condition: int = -1
    """Latent condition of the material (-1: drawn from the seed)."""
    recurring: int = -1
    """Index of the earlier environment whose lot this one is again (-1: a new lot)."""

    @property
    def name(self) -> str:
        """``<factory>_<material>_seed<seed>``."""
        return f'{self.factory}_{self.material}_seed{self.seed}'

    def cell(self, sim: SimConfig, world: WorldConfig | None = None) -> GraspCell:
        """The simulated cell of this environment (what ``sim_cell`` runs).

        ``world``: a MuJoCo `WorldCell` of that world (`core.world`) instead of a `SimCell`.
        """
        condition = None if self.condition < 0 else self.condition
        cell: GraspCell
        if world is not None:
            from trendid_ros.core.world import WorldCell  # mujoco only when asked

            cell = WorldCell(world, self.factory, self.material, self.seed, condition)
        else:
            cell = SimCell(sim, self.factory, self.material, self.seed, condition)
        if self.start_s > 0:
            cell.t_s = self.start_s
        return cell

    def next_start_s(
        self, sim: SimConfig, grasps: int, world: WorldConfig | None = None
    ) -> tuple[float, GraspCell]:
        """When the next lot may start (``grasps`` images on, plus `CHANGEOVER_S`); the cell."""
        cell = self.cell(sim, world)
        for _ in range(grasps):
            cell.observe()
        return cell.t_s + CHANGEOVER_S, cell


@dataclass(frozen=True)
class DemoConfig:
    """Options of the demo; the defaults run in about a minute on 2 cores."""

    environments: int = 3
    """Unseen environments to run (1..len(ENVIRONMENTS))."""
    grasps: int = 45
    """Grasps per environment and model (a paper-sized session)."""
    period_s: float = 0.1
    """Wall seconds between a weight and the next image (the node's Trend update, a few ms,
    is done before the next decision, as in a real cell)."""
    shots: int = 5
    """The table splits each environment's grasps into the first ``shots`` and the rest."""
    seed: int = UNSEEN_SEED
    """Seed of the first environment; environment k uses seed + k."""
    sim: SimConfig = field(default_factory=SimConfig)
    """The cell: target weight, tolerance, image size."""
    start_timeout_s: float = 90.0
    """Longest wait for a node to load its model and be discovered, s."""
    settle_timeout_s: float = 30.0
    """Longest wait, after a cell exits, for its last messages and the last Trend update, s."""
    world: WorldConfig | None = None
    """The MuJoCo world (`core.world`) whose cells the demo runs (``trendid demo --world``;
    ``sim`` then states its target, tolerance and image size, `world_sim`); None: the
    closed-form simulator."""
    grasp_timeout_s: float = 2.0
    """Longest a cell may take for one grasp beyond ``period_s`` (a MuJoCo grasp: seconds), s."""

    def __post_init__(self) -> None:
        if not 1 <= self.environments <= len(ENVIRONMENTS):
            raise DemoError(
                f'environments must be 1..{len(ENVIRONMENTS)}, got {self.environments}'
            )
        if self.grasps < 1 or self.shots < 1:
            raise DemoError(f'grasps and shots must be >= 1, got {self.grasps}, {self.shots}')
        if not self.period_s >= 0:
            raise DemoError(f'period must be >= 0 s, got {self.period_s}')

    def envs(self) -> list[Environment]:
        """The environments to run, in order (module docstring of ENVIRONMENTS).

        On a world, those of `ENVIRONMENTS` whose factory and material it has (`world_envs`).
        """
        table = ENVIRONMENTS if self.world is None else world_envs(self.world)
        if self.environments > len(table):
            raise DemoError(
                f'{self.world.where if self.world else "the simulator"} has {len(table)} of '
                f'the demo environments {ENVIRONMENTS}, asked for {self.environments}'
            )
        out: list[Environment] = []
        start = 0.0
        for k, (factory, material, again) in enumerate(table[: self.environments]):
            condition = out[again].cell(self.sim, self.world).condition if again >= 0 else -1
            env = Environment(factory, material, self.seed + k, start, condition, again)
            out.append(env)
            start, _ = env.next_start_s(self.sim, self.grasps, self.world)
        return out


def world_envs(world: WorldConfig) -> tuple[tuple[str, str, int], ...]:
    """`ENVIRONMENTS` restricted to the world's factories and materials, in order.

    A recurring lot whose first environment the world lacks becomes a new lot (-1).
    """
    kept: dict[int, int] = {}
    out: list[tuple[str, str, int]] = []
    for i, (factory, material, again) in enumerate(ENVIRONMENTS):
        if factory in world.factories and material in world.materials:
            kept[i] = len(out)
            out.append((factory, material, kept.get(again, -1)))
    return tuple(out)
