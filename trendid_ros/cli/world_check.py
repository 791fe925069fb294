"""`trendid world-check`: measure a world file's cell against what it states, with figures.

Runs `core.world.check.check_world` (bulk density, held mass vs depth with the noise floor,
monotone, the closed-form law's fit residual, energy and penetration bounds, the target's
place in the depth range, cost per grasp), writes its JSON report and, with ``--picture``, a
PNG of the patch and the gripper before, during and after one grasp, drawn from the ray-cast
depth and the bodies' positions (matplotlib, headless: no OpenGL needed).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from trendid_ros.cli.errors import refused
from trendid_ros.core.machine import load_average
from trendid_ros.core.world import WorldCell, WorldFileError, load_world
from trendid_ros.core.world.check import CheckConfig, check_world

HELP = 'measure a MuJoCo world file: held mass vs depth, noise floor, bulk, law fit, bounds'


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid world-check`."""
    parser.add_argument('--world', type=Path, required=True, metavar='FILE', help='world file')
    parser.add_argument('--out', type=Path, required=True, metavar='FILE', help='JSON report')
    parser.add_argument('--picture', type=Path, metavar='PNG', help='also draw one grasp')
    parser.add_argument(
        '--quick', action='store_true', help='two depths x two re-runs (a smoke run)'
    )
    parser.add_argument('--factories', nargs='+', metavar='F', help='only these factories')
    parser.add_argument('--materials', nargs='+', metavar='M', help='only these materials')


def _snap(cell: WorldCell) -> dict[str, Any]:
    px = cell.world.patch.size_mm[0]
    return {
        'heights': cell.height_mm(96, 96, px / 96),
        'pieces': cell.piece_pos_mm().copy(),
        'radius': cell.pieces.size_m[:, 0] * 1e3,
        'gripper': cell.gripper_pos_mm(),
    }


def draw_grasp(cell: WorldCell, depth_mm: float, path: Path) -> None:
    """PNG of one grasp: top views (ray-cast heights) and side sections, four phases."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    cell.observe()
    c = cell.world.camera
    surface = cell.surface_ref_mm(cell.height_mm(c.image_px, c.image_px, c.mm_per_px))
    frames = [('before', _snap(cell))]
    out = cell.run_grasp(surface, depth_mm, record=lambda name, x: frames.append((name, _snap(x))))
    px, py = cell.world.patch.size_mm
    g = cell.gripper
    fig, axes = plt.subplots(2, 4, figsize=(14, 7))
    top = max(float(np.nanmax(f['heights'])) for _, f in frames)
    for k, (name, f) in enumerate(frames):
        ax = axes[0, k]
        im = ax.imshow(
            f['heights'],
            extent=(-px / 2, px / 2, -py / 2, py / 2),
            origin='lower',
            vmin=0,
            vmax=top,
            cmap='viridis',
        )
        gx, gy, gz, fl, fr = f['gripper']
        if gz < cell.world.patch.wall_mm:
            for x0 in (gx - g.gap_mm / 2 + fl - g.thickness_mm, gx + g.gap_mm / 2 + fr):
                ax.add_patch(
                    Rectangle(
                        (x0, gy - g.width_mm / 2),
                        g.thickness_mm,
                        g.width_mm,
                        color='red',
                        alpha=0.8,
                    )
                )
        ax.set_title(f'{name}: camera height map', fontsize=9)
        ax.set_xlabel('x (mm)')
        ax.set_ylabel('y (mm)')
        side = axes[1, k]
        p = f['pieces']
        sel = np.abs(p[:, 1] - gy) < 4.0
        for (x, _, z), r in zip(p[sel], f['radius'][sel], strict=True):
            side.add_patch(Circle((x, z), r, color='tan', ec='saddlebrown', lw=0.5))
        if gz < cell.world.patch.wall_mm:
            h = g.finger_height_mm
            lip = g.lip_length_mm
            left = gx - g.gap_mm / 2 + fl
            right = gx + g.gap_mm / 2 + fr
            side.add_patch(Rectangle((left - g.thickness_mm, gz), g.thickness_mm, h, color='red'))
            side.add_patch(Rectangle((right, gz), g.thickness_mm, h, color='red'))
            side.add_patch(Rectangle((left, gz), lip, g.thickness_mm, color='red'))
            side.add_patch(Rectangle((right - lip, gz), lip, g.thickness_mm, color='red'))
        side.axhline(surface, color='k', ls=':', lw=0.8)
        side.set_xlim(-px / 2, px / 2)
        side.set_ylim(0, top + g.lift_clear_mm + 30)
        side.set_aspect('equal')
        side.set_title(f'{name}: section |y| < 4 mm', fontsize=9)
        side.set_xlabel('x (mm)')
        side.set_ylabel('z (mm)')
    fig.colorbar(im, ax=axes[0, :].tolist(), shrink=0.8)
    fig.suptitle(
        f'world {cell.world.name}: {cell.factory} {cell.material}, insertion {depth_mm:g} mm '
        f'below the surface reference (dotted), held {out.held_g:.2f} g '
        f'({len(out.held)} pieces)'
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    """Run `trendid world-check`."""
    with refused(WorldFileError):
        world = load_world(args.world)
        if args.factories:
            world = replace(world, grippers={f: world.gripper(f) for f in args.factories})
        if args.materials:
            world = replace(world, materials={m: world.material(m) for m in args.materials})
    cfg = CheckConfig()
    if args.quick:
        s = world.session
        cfg = replace(cfg, depths_mm=(s.depth_min_mm, s.depth_max_mm), repeats=2)
    load_start = load_average()
    report = check_world(world, cfg, log=lambda line: print(line, file=sys.stderr))
    report['load_average_start'] = load_start
    report['load_average_end'] = load_average()
    if args.picture is not None:
        cell = WorldCell(world, world.factories[0], next(iter(world.materials)), cfg.seed)
        s = world.session
        draw_grasp(cell, 0.5 * (s.depth_min_mm + s.depth_max_mm), args.picture)
        report['picture'] = str(args.picture)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + '\n')
    for c in report['cells']:
        at = ' / '.join(f'{d["depth_mm"]:g}' for d in c['depths'])
        print(
            f'{c["factory"]} {c["material"]}: E[w] '
            + ' / '.join(f'{d["mean_g"]:.2f}' for d in c['depths'])
            + f' g at {at} mm; '
            f'noise floor {c["noise_floor_g"]:.2f} g; law residual '
            f'{c["law_residual_over_noise"]:.1f}x floor; bulk {c["bulk_density_g_cm3"]:.2f} '
            f'(stated {c["stated_bulk_density_g_cm3"]:.2f}) g/cm^3; target at '
            f'{c["target_fraction_of_range"]:.2f} of the range; {c["grasp_cpu_s"]:.2f} s CPU '
            f'a grasp'
        )
    print(f'report: {args.out}')
    return 0
