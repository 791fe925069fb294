"""World sessions: planned from the world file's seed, run through `WorldCell`, in parallel.

Plans follow `core/sim/dataset.session_plans` (materials in order, dates 1..max_days_between
days apart, factories and conditions dealt in shuffled balanced rounds; session i's seed is
SeedSequence(seed).spawn(n)[i] reduced to 32 bits). The exploration depths are uniform in
[depth_min_mm, depth_max_mm] from a stream of their own. A session is a `Session` like the
closed-form simulator's (``latent`` = moisture, friction, density; no ``expected_g``: there
is no oracle), so bags and training take it unchanged. `generate_world_dataset` runs sessions
in ``jobs`` processes and caches each one on disk under ``cache_dir/<world digest>/``.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.session import Session
from trendid_ros.core.sim.dataset import PlannedSession, deal_sessions
from trendid_ros.core.world.cell import WorldCell
from trendid_ros.core.world.config import WORLD_LATENT_NAMES, WorldConfig


@dataclass(frozen=True)
class WorldSessionPlan(PlannedSession):
    """What defines one world session's environment."""

    def cell(self, world: WorldConfig) -> WorldCell:
        """A fresh cell (poured) for this session's environment."""
        return WorldCell(world, self.factory, self.material, self.seed, self.condition, self.date)

    def facts(self, world: WorldConfig) -> dict[str, str]:
        """Session facts (bag metadata)."""
        return {
            **self._facts(world.session.seed, WORLD_LATENT_NAMES),
            'simulator': 'mujoco_world',
            'world': world.name,
            'world_digest': world.digest[:16],
            'mm_per_px': repr(world.camera.mm_per_px),
        }


def world_session_plans(world: WorldConfig) -> list[WorldSessionPlan]:
    """Every session of the world's data set (module docstring)."""
    s = world.session
    dealt = deal_sessions(
        s.seed,
        list(world.materials),
        s.sessions_per_material,
        world.factories,
        lambda m: len(world.materials[m].conditions),
        s.start_date,
        s.max_days_between,
    )
    return [WorldSessionPlan(*row) for row in dealt]


def run_world_session(world: WorldConfig, plan: WorldSessionPlan) -> Session:
    """Run one planned session with the uniform exploration policy."""
    s = world.session
    cell = plan.cell(world)
    rng = np.random.default_rng([plan.seed, 1])
    n, px = s.grasps_per_session, world.camera.image_px
    depths = rng.uniform(s.depth_min_mm, s.depth_max_mm, size=n)
    images = np.empty((n, px, px), dtype=np.float32)
    weights, times, latent = np.empty(n), np.empty(n), np.empty((n, len(WORLD_LATENT_NAMES)))
    for j in range(n):
        images[j], times[j] = cell.observe()
        latent[j] = cell.latent()
        weights[j] = cell.grasp(float(depths[j]))
    return Session(
        name=plan.name,
        images_mm=images,
        depths_mm=depths,
        weights_g=weights,
        times_s=times,
        facts=plan.facts(world),
        latent=latent,
        expected_g=None,
        calibration=cell.calibration,
    )


def _cache_path(cache_dir: Path, world: WorldConfig, plan: WorldSessionPlan) -> Path:
    s = world.session
    key = f'{world.digest[:16] or world.name}_seed{s.seed}_g{s.grasps_per_session}'
    return cache_dir / key / f'{plan.index:03d}_{plan.name}.npz'


def save_session(session: Session, path: Path) -> None:
    """A session as one .npz (the cache's format)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix('.tmp.npz')
    cal = session.calibration.to_dict() if session.calibration else {}
    np.savez_compressed(
        tmp,
        images_mm=session.images_mm,
        depths_mm=session.depths_mm,
        weights_g=session.weights_g,
        times_s=session.times_s,
        latent=session.latent if session.latent is not None else np.zeros((0, 0)),
        facts=np.array(sorted(session.facts.items()), dtype=str).reshape(-1, 2),
        calibration=np.array(sorted((k, repr(v)) for k, v in cal.items()), dtype=str),
        name=np.array(session.name),
    )
    tmp.replace(path)


def load_session(path: Path) -> Session:
    """A session saved by `save_session`."""
    with np.load(path) as z:
        cal = {str(k): v for k, v in z['calibration']}
        latent = z['latent']
        return Session(
            name=str(z['name']),
            images_mm=z['images_mm'],
            depths_mm=z['depths_mm'],
            weights_g=z['weights_g'],
            times_s=z['times_s'],
            facts={str(k): str(v) for k, v in z['facts']},
            latent=latent if latent.size else None,
            calibration=CellCalibration.from_dict(
                {k: (v.strip("'") if k == 'surface_ref' else float(v)) for k, v in cal.items()},
                str(path),
            )
            if cal
            else None,
        )


def _run_cached(args: tuple[WorldConfig, WorldSessionPlan, Path | None]) -> Session:
    world, plan, cache_dir = args
    if cache_dir is not None:
        path = _cache_path(cache_dir, world, plan)
        if path.exists():
            return load_session(path)
    session = run_world_session(world, plan)
    if cache_dir is not None:
        save_session(session, path)
    return session


def iter_world_sessions(
    world: WorldConfig,
    plans: list[WorldSessionPlan] | None = None,
    jobs: int = 1,
    cache_dir: Path | None = None,
) -> Iterator[Session]:
    """Sessions in plan order, run in ``jobs`` processes (1: here), cached if cache_dir."""
    plans = world_session_plans(world) if plans is None else plans
    work = [(world, p, cache_dir) for p in plans]
    if jobs <= 1 or len(work) <= 1:
        yield from map(_run_cached, work)
        return
    with multiprocessing.get_context('spawn').Pool(min(jobs, len(work))) as pool:
        yield from pool.imap(_run_cached, work)


def generate_world_dataset(
    world: WorldConfig,
    jobs: int = 1,
    cache_dir: Path | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[Session]:
    """Every planned session (as `generate_dataset`), ``progress(done, total)`` after each."""
    plans = world_session_plans(world)
    out = []
    for session in iter_world_sessions(world, plans, jobs, cache_dir):
        out.append(session)
        if progress is not None:
            progress(len(out), len(plans))
    return out
