"""What `trendid bench` measures and how often: one dataclass, the full run's defaults.

`BenchConfig.quick` is the small variant the test runs end to end (few repetitions, small
training); its figures are not the ones to report.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from trendid_ros.evaluation.adapters import FinetuneConfig


@dataclass(frozen=True)
class BenchConfig:
    """Sizes, repetitions and seeds of every benchmark."""

    train_sessions_per_material: int = 10
    """Training data: sessions per material of the simulator (2 materials: 20 x 45 grasps)."""
    train_quick: bool = False
    """Train with `TrainConfig.quick` (few epochs) instead of the full schedule."""
    train_threads: int = 1
    """torch threads while training: 1, what `trendid train` uses by default (on 2 cores the
    small convolutions gain nothing from a second thread)."""
    test_seed: int = 7
    """Simulator seed of the unseen sessions used by decision, update and replay."""
    test_sessions_per_material: int = 2
    """Unseen sessions per material (45 grasps each) for the update benchmark."""
    node_threads: int = 1
    """torch threads of the decision and update benchmarks (what the node sets)."""
    num_candidates: int = 64
    """K, candidate depths per decision."""
    decision_warmup: int = 50
    """Untimed decisions before timing."""
    decision_reps: int = 2000
    """Timed decisions through the node's image callback (and through `engine.decide`)."""
    naive_reps: int = 150
    """Timed naive decisions (one model pass per candidate)."""
    large_image: tuple[int, int] = (480, 640)
    """(height, width) of the second image size timed, px."""
    update_repeats: int = 3
    """Passes over the unseen sessions for the update timing (a fresh tracker each session)."""
    finetune_sessions: int = 2
    """Unseen sessions over which the fine-tuning baseline runs (after every labelled grasp)."""
    finetune_max_steps: int = 2000
    """Adam steps at most per update of the fine-tuning baseline."""
    warm_finetune: FinetuneConfig = field(
        default_factory=lambda: FinetuneConfig(lr=1e-3, shot_steps=60, update_steps=5)
    )
    """The warm-started fine-tuning competitor (`trendid evaluate`'s default `finetune`; its
    tuning picks 2 or 5 steps per grasp)."""
    shots: int = 5
    """M: labelled grasps fitted before the warm-started fine-tune's timed updates."""
    replay_loops: int = 2
    """Passes over the replayed bag (the first one warms the node up; all are timed)."""
    fleet_cells: int = 8
    """Cells of the many-cell ``fleet_host`` run (bench/fleet_host_load.py; the baseline has 1)."""
    fleet_rate_hz: float = 2.0
    """Grasp cycles per second of each cell in the fleet runs."""
    fleet_seconds: float = 60.0
    """Drive of each fleet run, s (after every cell answered its first image)."""
    help_reps: int = 5
    """Timed runs of each ``trendid [COMMAND] --help`` (bench/cli_help.py)."""
    world_file: str = ''
    """World file of the MuJoCo cost row (bench/world.py; '': config/worlds/default.yaml)."""
    world_grasps: int = 12
    """Timed grasps of the MuJoCo world (after an untimed pour)."""
    sim_grasps: int = 300
    """Timed grasps of the closed-form simulator in the same row."""

    def __post_init__(self) -> None:
        counts = (
            self.train_sessions_per_material,
            self.test_sessions_per_material,
            self.train_threads,
            self.node_threads,
            self.num_candidates,
            self.decision_reps,
            self.naive_reps,
            self.update_repeats,
            self.finetune_sessions,
            self.finetune_max_steps,
            self.replay_loops,
            self.help_reps,
            self.world_grasps,
            self.sim_grasps,
        )
        if min(counts) < 1 or self.decision_warmup < 0 or self.fleet_cells < 1:
            raise ValueError('bench sizes and repetitions must be >= 1 (warm-up >= 0)')
        if self.finetune_sessions > 2 * self.test_sessions_per_material:
            raise ValueError('finetune_sessions exceeds the unseen sessions')
        if not (self.fleet_rate_hz > 0 and self.fleet_seconds > 0):
            raise ValueError('fleet_rate_hz and fleet_seconds must be > 0')
        if min(self.large_image) < 8:
            raise ValueError(f'large_image {self.large_image} is too small')

    def quick(self) -> BenchConfig:
        """The small variant: minutes, not the figures to report."""
        return replace(
            self,
            train_sessions_per_material=2,
            train_quick=True,
            test_sessions_per_material=1,
            decision_warmup=5,
            decision_reps=40,
            naive_reps=5,
            update_repeats=1,
            finetune_sessions=1,
            finetune_max_steps=200,
            replay_loops=1,
            fleet_cells=3,
            fleet_seconds=5.0,
            help_reps=1,
            world_grasps=2,
            sim_grasps=20,
        )
