"""The MuJoCo world (`core.world`) as the evaluation's `World`: its data set and its cells.

`trendid evaluate --world FILE` runs the experiment of `trendid evaluate` unchanged on a
world file: the sessions are `generate_world_dataset`'s (cached on disk per world digest,
``jobs`` processes), session i's environment is `world_session_plans`' plan i, and every
closed-loop run grasps in a fresh `WorldCell` of that environment. `world_sim` states the
world's sizes, depth range, target and cycle times as the `SimConfig` the evaluation reads
(its closed-form physics is never used). There is no closed-form oracle in the world (no
E[w], no noise std): ``physics_oracle`` is absent (`World.no_oracle`); in its place
`noise_floor` measures E[w] and the spread by re-running a sample of the unseen sessions'
grasps from their saved physics state under small perturbations (`core.world.check`'s).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from trendid_ros.core.session import Session
from trendid_ros.core.sim import SimConfig, SimConfigError
from trendid_ros.core.sim.config import MATERIALS
from trendid_ros.core.world import (
    WORLD_LATENT_NAMES,
    WorldCell,
    WorldConfig,
    generate_world_dataset,
    world_session_plans,
)
from trendid_ros.core.world.check import CheckConfig, rerun
from trendid_ros.evaluation.harness import World
from trendid_ros.evaluation.lot_envs import Environment
from trendid_ros.evaluation.report import JsonValue

NO_ORACLE = (
    'the MuJoCo world has no closed-form E[w] or noise std; world.noise_floor is measured '
    'instead: grasps of the unseen sessions re-run from their saved state under small '
    'perturbations'
)
"""Why ``physics_oracle`` is absent on a world (the report says it)."""


def world_sim(world: WorldConfig, sim: SimConfig) -> SimConfig:
    """``sim`` with the world file's sizes, depths, target, tolerance, times and image size.

    SimConfigError if a material of the world has no name the evaluation knows (its session
    counts are per `SimConfig.materials`) or it has more factories than `SimConfig`'s.
    """
    s = world.session
    unknown = [m for m in world.materials if m not in MATERIALS]
    if unknown:
        raise SimConfigError(
            f'{world.where}: evaluate --world needs materials named {sorted(MATERIALS)}, got '
            f'{unknown}'
        )
    return replace(
        sim,
        seed=s.seed,
        sessions_per_material=s.sessions_per_material,
        grasps_per_session=s.grasps_per_session,
        depth_min_mm=s.depth_min_mm,
        depth_max_mm=s.depth_max_mm,
        target_weight_g=s.target_weight_g,
        tolerance_g=s.tolerance_g,
        cycle_s=s.cycle_s,
        gap_mean_s=s.gap_mean_s,
        pause_prob=s.pause_prob,
        pause_s=s.pause_s,
        image_px=world.camera.image_px,
        materials=tuple(world.materials),
        n_factories=len(world.factories),
    )


def _world_of(world: WorldConfig, sim: SimConfig) -> WorldConfig:
    """The world file with the data set's sizes and seed of ``sim`` (e.g. `--quick`'s)."""
    return world.with_session(
        seed=sim.seed,
        sessions_per_material=sim.sessions_per_material,
        grasps_per_session=sim.grasps_per_session,
    )


def mujoco_world(
    world: WorldConfig,
    jobs: int = 1,
    cache_dir: Path | None = None,
    progress: Callable[[int, int], None] | None = None,
    floor_grasps: int = 5,
) -> World:
    """The evaluation's `World` of a world file (module docstring).

    ``floor_grasps``: grasps per unseen session re-run for `noise_floor` (0: none).
    """

    def dataset(sim: SimConfig) -> list[Session]:
        return generate_world_dataset(_world_of(world, sim), jobs, cache_dir, progress)

    def environment(sim: SimConfig, index: int) -> Environment:
        plan = world_session_plans(_world_of(world, sim))[index]
        return Environment(
            plan.name, plan.factory, plan.material, plan.condition, plan.seed, plan.date, False
        )

    def cell(env: Environment, sim: SimConfig) -> WorldCell:
        return WorldCell(
            world, env.factory, env.material, env.seed, max(env.condition, 0), env.date
        )

    digest = world.digest[:16]
    return World(
        dataset=dataset,
        cell=cell,
        environment=environment,
        latent_names=WORLD_LATENT_NAMES,
        name=f'MuJoCo world {world.name} ({world.where}, digest {digest})',
        no_oracle=NO_ORACLE,
        noise_floor=(lambda sessions: noise_floor(world, sessions, floor_grasps))
        if floor_grasps > 0
        else None,
    )


def noise_floor(
    world: WorldConfig,
    sessions: Sequence[Session],
    per_session: int = 5,
    check: CheckConfig | None = None,
) -> dict[str, JsonValue]:
    """The measured noise floor on the unseen sessions, in place of the physics oracle.

    Each session is replayed in a fresh `WorldCell` of its environment (its facts) at its own
    depths; at ``per_session`` grasps evenly spread over it the physics state is saved and the
    grasp re-run ``check.repeats`` times from it under `core.world.check`'s perturbations
    (pieces moved N(0, pour_jitter_mm) and re-settled, the gripper placed
    N(0, placement_jitter_mm) off centre), then the session's own grasp goes on. Per sampled
    grasp E[w] (the re-runs' mean) and their spread (std); ``noise_floor_g``: the RMS of the
    spreads; ``weight_to_mean_mae_g``: mean |w - E[w]| of the session's weighed grasps, the
    error of a predictor that knew E[w] (the oracle's MAE, with E[w] estimated).
    """
    cfg = check or CheckConfig()
    rng = np.random.default_rng([cfg.seed, 11])
    mean_g: list[float] = []
    spread_g: list[float] = []
    error_g: list[float] = []
    c = world.camera
    for s in sessions:
        f = s.facts
        cell = WorldCell(
            world, f['factory'], f['material'], int(f['seed']), int(f['condition']), f['date']
        )
        n = len(s)
        sample = set(np.linspace(0, n - 1, min(per_session, n)).round().astype(int).tolist())
        for j in range(n):
            cell.observe()
            depth = float(s.depths_mm[j])
            if j in sample:
                surface = cell.surface_ref_mm(cell.height_mm(c.image_px, c.image_px, c.mm_per_px))
                held = [out.held_g for out in rerun(cell, cfg, rng, surface, depth)]
                mean_g.append(float(np.mean(held)))
                spread_g.append(float(np.std(held, ddof=1)) if len(held) > 1 else 0.0)
                error_g.append(abs(float(s.weights_g[j]) - mean_g[-1]))
            cell.grasp(depth)
    return {
        'sessions': len(sessions),
        'grasps': len(mean_g),
        'repeats': cfg.repeats,
        'pour_jitter_mm': cfg.pour_jitter_mm,
        'placement_jitter_mm': cfg.placement_jitter_mm,
        'noise_floor_g': float(np.sqrt(np.mean(np.square(spread_g)))) if spread_g else None,
        'weight_to_mean_mae_g': float(np.mean(error_g)) if error_g else None,
        'mean_g': list(mean_g),
        'spread_g': list(spread_g),
    }
