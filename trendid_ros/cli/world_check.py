"""`trendid world-check`: measure a world file's cell against what it states, with figures.

Runs `core.world.check.check_world` (bulk density, held mass vs depth with the noise floor,
monotone, the closed-form law's fit residual, energy and penetration bounds, the target's
place in the depth range, cost per grasp), writes its JSON report and, with ``--picture``, a
PNG of the patch and the gripper before, during and after one grasp, drawn from the ray-cast
depth and the bodies' positions (matplotlib, headless: no OpenGL needed).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from trendid_ros.cli.errors import refused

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


def run(args: argparse.Namespace) -> int:
    """Run `trendid world-check`."""
    import json
    import sys
    from dataclasses import replace

    from trendid_ros.core.machine import load_average
    from trendid_ros.core.world import WorldCell, WorldFileError, load_world
    from trendid_ros.core.world.check import CheckConfig, check_world
    from trendid_ros.evaluation.world_figure import draw_grasp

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
