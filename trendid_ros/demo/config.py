"""What `trendid demo` runs: the unseen environments, their length, the cell's pace."""

from __future__ import annotations

from dataclasses import dataclass, field

from trendid_ros.core.sim import SimConfig

UNSEEN_SEED = 90_000
"""Seed of the demo's first environment; far from the 32-bit seeds the training data draws."""

ENVIRONMENTS = (('f1', 'green_onion'), ('f2', 'chili'), ('f3', 'green_onion'), ('f1', 'chili'))
"""(factory, material) of the demo's environments, in order."""

METHODS = ('trend', 'no_trend')
"""The models the demo compares: the Trend model, and the same F with a head without Trend."""

LABELS = {'trend': 'Trend', 'no_trend': 'no Trend'}
"""Display name of each method."""


class DemoError(RuntimeError):
    """The demo cannot go on (a child exited, a timeout, an unusable model); says why."""


@dataclass(frozen=True)
class Environment:
    """One unseen simulated environment (a ``sim_cell`` run)."""

    factory: str
    """Factory (robot and gripper): f1, f2 or f3."""
    material: str
    """Material: green_onion or chili."""
    seed: int
    """Seed of the cell: tray, latent drift, noise and timing."""

    @property
    def name(self) -> str:
        """``<factory>_<material>_seed<seed>``."""
        return f'{self.factory}_{self.material}_seed{self.seed}'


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
    settle_timeout_s: float = 5.0
    """Longest wait, after a cell exits, for its last messages and the last Trend update, s."""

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
        """The environments to run, in order."""
        return [
            Environment(factory, material, self.seed + k)
            for k, (factory, material) in enumerate(ENVIRONMENTS[: self.environments])
        ]
