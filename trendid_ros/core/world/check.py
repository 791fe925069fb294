"""The world's own checks, with figures: `trendid world-check` (docs/WORLD.md).

For each factory x material of a world, one cell (seed ``seed``) is poured and measured:

- **bulk density** of the pour: piece mass / (patch area x mean surface height of the
  ray-cast patch), against the material's stated density x packing; the packing it implies
  (bulk / piece density: what a world file's ``pour_packing`` states) and the layer against
  ``layer_mm``;
- **held mass vs depth and the noise floor**: at each depth of ``depths_mm`` the cell is
  observed (a new state of the session), its physics state saved, and the grasp re-run
  ``repeats`` times from that state under small perturbations (every piece moved by
  N(0, pour_jitter_mm) in x and y and re-settled, the gripper placed N(0, placement_jitter_mm)
  off centre): E[w] and the spread per depth; then the session's own grasp goes on;
- **monotone**: E[w] grows from each depth to the next;
- **the closed-form law's fit**: rho C (1 - exp(-V / C)) fitted (C on a grid, rho by least
  squares) to the repeated grasps, V the footprint volume above the tip plane of the
  noise-free heights; its RMS residual of the per-depth means against the noise floor
  (the RMS of the per-depth spreads);
- **energy and penetration bounds**: largest piece speed, deepest penetration, pieces thrown
  out of the patch, MuJoCo warnings over every grasp;
- **target mid-range**: the depth where E[w] crosses the target (linear interpolation) as a
  fraction of [depth_min_mm, depth_max_mm]; mid-range is 0.35..0.65;
- **angle of repose** of a heap poured through a column (`angle_of_repose`), against the
  material's stated value;
- **cost**: CPU and wall seconds per grasp (the session's grasps, re-settle included).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import mujoco
import numpy as np

from trendid_ros.core.session import FloatArray
from trendid_ros.core.world.cell import GraspOutcome, WorldCell
from trendid_ros.core.world.config import WorldConfig

DEPTH_FRACTIONS = (1 / 12, 4 / 12, 7 / 12, 10 / 12)
"""Where in the depth range the check's depths lie by default (8 / 14 / 20 / 26 of 6..30 mm)."""


@dataclass(frozen=True)
class CheckConfig:
    """What `check_world` measures and how often."""

    depths_mm: tuple[float, ...] = ()
    """Insertion depths measured (one saved state each); empty: `DEPTH_FRACTIONS` of the world
    file's depth range."""
    repeats: int = 3
    """Perturbed re-runs per saved state."""
    pour_jitter_mm: float = 0.2
    """Std of the pieces' x/y perturbation before a re-run, mm."""
    placement_jitter_mm: float = 0.5
    """Std of the gripper's placement off centre in a re-run, mm."""
    settle_steps: int = 10
    """Steps re-settled after the pour perturbation."""
    seed: int = 1
    """The cells' seed."""
    mid_range: tuple[float, float] = (0.35, 0.65)
    """Where in the depth range the target must fall to be mid-range."""


def _visible_volume_mm3(
    cell: WorldCell, heights: FloatArray, surface: float, depth: float
) -> float:
    """Footprint volume above the tip plane of noise-free heights, mm^3 (the law's V)."""
    c = cell.world.camera
    g = cell.gripper
    rows, cols = heights.shape
    ys = (np.arange(rows) + 0.5 - rows / 2) * c.mm_per_px
    xs = (np.arange(cols) + 0.5 - cols / 2) * c.mm_per_px
    inside = (np.abs(ys)[:, None] <= g.width_mm / 2) & (np.abs(xs)[None, :] <= g.gap_mm / 2)
    plane = max(surface - depth, 0.0)
    h = np.nan_to_num(heights, nan=plane)
    return float((np.maximum(h - plane, 0.0) * inside).sum() * c.mm_per_px**2)


def fit_law(volume_mm3: FloatArray, weight_g: FloatArray) -> tuple[float, float, FloatArray]:
    """(gain rho g/mm^3, capacity C mm^3, predictions) of w = rho C (1 - exp(-V / C))."""
    best: tuple[float, float, FloatArray] | None = None
    best_sse = np.inf
    for c in np.geomspace(500.0, 1e7, 200):
        basis = c * -np.expm1(-volume_mm3 / c)
        rho = float(basis @ weight_g / max(float(basis @ basis), 1e-12))
        pred = rho * basis
        sse = float(((pred - weight_g) ** 2).sum())
        if sse < best_sse:
            best, best_sse = (rho, float(c), pred), sse
    assert best is not None
    return best


def perturb(cell: WorldCell, cfg: CheckConfig, rng: np.random.Generator) -> None:
    """Jitter a restored state as a re-run of the same grasp would meet it (the noise floor).

    Every piece moves N(0, ``cfg.pour_jitter_mm``) in x and y, then ``cfg.settle_steps``
    re-settle it; world-check and the evaluation's noise floor both call this one function.
    """
    q = cell.data.qpos
    for a in cell._qadr:
        q[a : a + 2] += rng.normal(0.0, cfg.pour_jitter_mm * 1e-3, size=2)
    mujoco.mj_forward(cell.model, cell.data)
    cell._run(cfg.settle_steps)


def rerun(
    cell: WorldCell, cfg: CheckConfig, rng: np.random.Generator, surface_mm: float, depth_mm: float
) -> list[GraspOutcome]:
    """``cfg.repeats`` re-runs of one grasp from the cell's state now, the state restored after.

    Each re-run is `perturb`ed and the gripper placed N(0, placement_jitter_mm) off centre.
    """
    state = cell.snapshot()
    out = []
    for _ in range(cfg.repeats):
        cell.restore(state)
        perturb(cell, cfg, rng)
        off = rng.normal(0.0, cfg.placement_jitter_mm, size=2)
        out.append(cell.run_grasp(surface_mm, depth_mm, (float(off[0]), float(off[1]))))
    cell.restore(state)
    return out


def angle_of_repose(world: WorldConfig, material: str, seed: int) -> dict[str, Any]:
    """The angle of repose of a heap of the material's patch pieces, degrees.

    The patch's pieces are poured through a centred 24 mm column onto a floor 3x as wide
    (walls far away; the moisture a session of seed ``seed`` starts with), the heap ray-cast on a
    1 mm grid, its height h(r) averaged in 1 mm rings around the column's axis, and the angle is
    atan of minus the slope of a line fitted to the flank where 0.2 h_max < h(r) < 0.8 h_max.
    """
    px, py = world.patch.size_mm
    wide = replace(
        world,
        patch=replace(world.patch, size_mm=(3 * px, 3 * py), layer_mm=world.patch.layer_mm / 9.0),
        session=replace(world.session, depth_min_mm=0.0, depth_max_mm=world.patch.layer_mm / 18),
    )
    cell = WorldCell(wide, wide.factories[0], material, seed)
    cell.pour_heap(24.0, np.random.default_rng([seed, 11]))
    n = int(3 * px)
    h = np.nan_to_num(cell.height_mm(n, n, 3 * px / n), nan=0.0)
    yy, xx = np.indices(h.shape)
    r = np.hypot(yy + 0.5 - n / 2, xx + 0.5 - n / 2) * (3 * px / n)
    ring = np.round(r).astype(int)
    prof = np.bincount(ring.ravel(), h.ravel()) / np.maximum(np.bincount(ring.ravel()), 1)
    hmax = float(prof[:3].max())
    flank = np.flatnonzero((prof > 0.2 * hmax) & (prof < 0.8 * hmax))
    if len(flank) < 2:
        angle = float('nan')
    else:
        slope = float(np.polyfit(flank.astype(float), prof[flank], 1)[0])
        angle = float(np.degrees(np.arctan(-slope)))
    return {
        'material': material,
        'repose_deg': angle,
        'stated_repose_deg': world.material(material).repose_deg,
        'heap_height_mm': hmax,
        'pieces': len(cell.pieces),
        'ejected': cell.ejected(),
    }


def check_depths(world: WorldConfig, cfg: CheckConfig) -> tuple[float, ...]:
    """The depths the check measures: ``cfg.depths_mm``, or `DEPTH_FRACTIONS` of the range."""
    if cfg.depths_mm:
        return cfg.depths_mm
    s = world.session
    span = s.depth_max_mm - s.depth_min_mm
    return tuple(round(s.depth_min_mm + f * span, 3) for f in DEPTH_FRACTIONS)


def check_cell(
    world: WorldConfig, factory: str, material: str, cfg: CheckConfig
) -> dict[str, Any]:
    """The figures of one factory x material (module docstring)."""
    cfg = replace(cfg, depths_mm=check_depths(world, cfg))
    t0, c0 = time.perf_counter(), time.process_time()
    cell = WorldCell(world, factory, material, cfg.seed)
    pour_wall, pour_cpu = time.perf_counter() - t0, time.process_time() - c0
    px, py = world.patch.size_mm
    n = 96
    heights = cell.height_mm(n, n, px / n)
    mean_h = float(np.nanmean(heights))
    bulk = float(cell.piece_mass_g().sum() / (px * py * mean_h / 1000.0))
    spec = cell.spec
    stated = spec.density_at(cell.latent()[0]) * spec.packing / 1000.0
    rng = np.random.default_rng([cfg.seed, 7])
    rows: list[dict[str, Any]] = []
    outcomes = []
    grasp_wall, grasp_cpu = [], []
    for depth in cfg.depths_mm:
        cell.observe()
        c = world.camera
        true_h = cell.height_mm(c.image_px, c.image_px, c.mm_per_px)
        surface = cell.surface_ref_mm(true_h)
        volume = _visible_volume_mm3(cell, true_h, surface, depth)
        reruns = rerun(cell, cfg, rng, surface, depth)
        held = [out.held_g for out in reruns]
        outcomes += reruns
        t, cpu = time.perf_counter(), time.process_time()
        cell.grasp(depth)
        grasp_wall.append(time.perf_counter() - t)
        grasp_cpu.append(time.process_time() - cpu)
        assert cell.last is not None
        outcomes.append(cell.last)
        rows.append(
            {
                'depth_mm': depth,
                'volume_mm3': volume,
                'held_g': held,
                'mean_g': float(np.mean(held)),
                'std_g': float(np.std(held, ddof=1)) if len(held) > 1 else 0.0,
                'session_grasp_g': cell.last.held_g,
            }
        )
    means = np.array([r['mean_g'] for r in rows])
    stds = np.array([r['std_g'] for r in rows])
    vols = np.repeat([r['volume_mm3'] for r in rows], cfg.repeats)
    ws = np.concatenate([r['held_g'] for r in rows])
    rho, cap, pred = fit_law(vols, ws)
    pred_means = pred.reshape(len(rows), cfg.repeats).mean(axis=1)
    residual = float(np.sqrt(np.mean((pred_means - means) ** 2)))
    floor = float(np.sqrt(np.mean(stds**2)))
    s = world.session
    target = s.target_weight_g
    depths = np.array(cfg.depths_mm)
    cross = float(np.interp(target, means, depths)) if np.all(np.diff(means) > 0) else float('nan')
    if not (means[0] <= target <= means[-1]):
        cross = float('nan')
    frac = (cross - s.depth_min_mm) / (s.depth_max_mm - s.depth_min_mm)
    lo, hi = cfg.mid_range
    return {
        'factory': factory,
        'material': material,
        'pieces': len(cell.pieces),
        'pour_wall_s': pour_wall,
        'pour_cpu_s': pour_cpu,
        'bulk_density_g_cm3': bulk,
        'stated_bulk_density_g_cm3': stated,
        'layer_mm': mean_h,
        'stated_layer_mm': world.patch.layer_mm,
        'measured_packing': bulk * spec.packing / stated,
        'depths': rows,
        'monotone': bool(np.all(np.diff(means) > 0)),
        'noise_floor_g': floor,
        'law_fit': {'rho_g_mm3': rho, 'capacity_mm3': cap, 'rms_residual_g': residual},
        'law_residual_over_noise': residual / floor if floor > 0 else float('inf'),
        'max_speed_m_s': max(o.max_speed_m_s for o in outcomes),
        'max_penetration_mm': max(o.max_penetration_mm for o in outcomes),
        'ejected_max': max(o.ejected for o in outcomes),
        'warnings': sum(o.warnings for o in outcomes),
        'target_depth_mm': cross,
        'target_fraction_of_range': frac,
        'target_mid_range': bool(lo <= frac <= hi),
        'grasp_wall_s': float(np.mean(grasp_wall)),
        'grasp_cpu_s': float(np.mean(grasp_cpu)),
    }


def check_world(
    world: WorldConfig,
    cfg: CheckConfig = CheckConfig(),
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Every factory x material of the world (`check_cell`), into one report."""
    cfg = replace(cfg, depths_mm=check_depths(world, cfg))
    cells = []
    for material in world.materials:
        for factory in world.factories:
            log(f'{factory} {material}: pour, {len(cfg.depths_mm)} depths x {cfg.repeats}')
            cells.append(check_cell(world, factory, material, cfg))
            r = cells[-1]
            log(
                '  means '
                + ' '.join(f'{x["mean_g"]:.2f}' for x in r['depths'])
                + f' g, floor {r["noise_floor_g"]:.2f} g, law residual '
                f'{r["law_residual_over_noise"]:.1f}x, {r["grasp_cpu_s"]:.2f} s CPU a grasp'
            )
    heaps = []
    for material in world.materials:
        log(f'{material}: angle of repose of a poured heap')
        heaps.append(angle_of_repose(world, material, cfg.seed))
        log(f'  {heaps[-1]["repose_deg"]:.1f} deg (stated {heaps[-1]["stated_repose_deg"]:g})')
    return {
        'world': world.name,
        'repose': heaps,
        'world_file': world.source,
        'world_digest': world.digest,
        'config': {
            'depths_mm': list(cfg.depths_mm),
            'repeats': cfg.repeats,
            'pour_jitter_mm': cfg.pour_jitter_mm,
            'placement_jitter_mm': cfg.placement_jitter_mm,
            'seed': cfg.seed,
            'mid_range': list(cfg.mid_range),
        },
        'cells': cells,
        'all_monotone': all(c['monotone'] for c in cells),
        'all_target_mid_range': all(c['target_mid_range'] for c in cells),
        'warnings': sum(c['warnings'] for c in cells),
    }
