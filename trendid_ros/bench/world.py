"""The cost of a simulated grasp: the MuJoCo world's beside the closed-form simulator's.

World: one `WorldCell` of ``world_file`` (factory and material: the file's first), poured
untimed, then ``world_grasps`` cycles of ``observe()`` + ``grasp(depth)`` at depths spread
evenly over the world's depth range, each timed alone (wall and process CPU), re-settle
included. Closed form: ``sim_grasps`` cycles of `SimCell` the same way. ``dataset_min_2_cores``
estimates the 20-session x 45-grasp data set on 2 processes from the measured mean wall time
per grasp and per pour: (20 pours + 900 grasps) / 2.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from trendid_ros.bench.config import BenchConfig
from trendid_ros.core.machine import load_average
from trendid_ros.core.sim import SimCell, SimConfig
from trendid_ros.core.world import WorldCell, load_world

DEFAULT_WORLD = Path(__file__).resolve().parents[2] / 'config' / 'worlds' / 'default.yaml'
"""The shipped world file (a source checkout's)."""


def _time_cycles(cell: WorldCell | SimCell, depths: np.ndarray) -> tuple[list[float], list[float]]:
    wall, cpu = [], []
    for depth in depths:
        t, c = time.perf_counter(), time.process_time()
        cell.observe()
        cell.grasp(float(depth))
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return wall, cpu


def bench_world(cfg: BenchConfig) -> dict[str, Any]:
    """The ``world`` section of the report (module docstring)."""
    world = load_world(cfg.world_file or DEFAULT_WORLD)
    load_start = load_average()
    t, c = time.perf_counter(), time.process_time()
    cell = WorldCell(world, world.factories[0], next(iter(world.materials)), seed=1)
    pour_wall, pour_cpu = time.perf_counter() - t, time.process_time() - c
    s = world.session
    depths = np.linspace(s.depth_min_mm, s.depth_max_mm, cfg.world_grasps)
    wall, cpu = _time_cycles(cell, depths)
    sim = SimCell(SimConfig(), 'f1', 'green_onion', 1)
    sim_cfg = SimConfig()
    sim_depths = np.linspace(sim_cfg.depth_min_mm, sim_cfg.depth_max_mm, cfg.sim_grasps)
    sim_wall, sim_cpu = _time_cycles(sim, sim_depths)
    grasp_wall = float(np.mean(wall))
    return {
        'world_file': world.source,
        'pieces': len(cell.pieces),
        'grasps': len(wall),
        'grasp_wall_s': grasp_wall,
        'grasp_cpu_s': float(np.mean(cpu)),
        'grasp_wall_p90_s': float(np.percentile(wall, 90)),
        'pour_wall_s': pour_wall,
        'pour_cpu_s': pour_cpu,
        'sim_grasp_wall_ms': 1e3 * float(np.mean(sim_wall)),
        'sim_grasp_cpu_ms': 1e3 * float(np.mean(sim_cpu)),
        'world_over_sim_cpu': float(np.mean(cpu)) / max(float(np.mean(sim_cpu)), 1e-9),
        'dataset_min_2_cores': (20 * pour_wall + 900 * grasp_wall) / 2 / 60,
        'load_average_start': load_start,
        'load_average_end': load_average(),
    }
