"""`trendid simulate`: simulate cell sessions and write one rosbag2 MCAP bag per session."""

from __future__ import annotations

import argparse
from pathlib import Path

from tqdm import tqdm

from trendid_ros.bagio import BagError, write_session
from trendid_ros.cli.errors import CliError, failed, refused
from trendid_ros.core.sim import (
    MATERIALS,
    PHYSICS_VARIANTS,
    SimConfig,
    SimConfigError,
    run_session,
    session_plans,
)

HELP = 'simulate cell sessions of the synthetic SCARA cell and write one bag per session'

_DEFAULTS = SimConfig()


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid simulate`."""
    parser.add_argument(
        '--out', type=Path, required=True, metavar='DIR', help='directory for the bags'
    )
    parser.add_argument(
        '--sessions',
        type=int,
        default=_DEFAULTS.sessions_per_material,
        metavar='N',
        help='sessions (dates) per material (default %(default)s)',
    )
    parser.add_argument(
        '--grasps',
        type=int,
        default=_DEFAULTS.grasps_per_session,
        metavar='N',
        help='labelled grasps per session (default %(default)s)',
    )
    parser.add_argument(
        '--seed',
        type=int,
        default=_DEFAULTS.seed,
        metavar='N',
        help='master seed (default %(default)s)',
    )
    parser.add_argument(
        '--materials',
        nargs='+',
        choices=sorted(MATERIALS),
        default=list(_DEFAULTS.materials),
        help='materials (default: %(default)s)',
    )
    parser.add_argument(
        '--factories',
        type=int,
        default=_DEFAULTS.n_factories,
        metavar='N',
        help='number of factories f1..fN (default %(default)s)',
    )
    parser.add_argument(
        '--image-size',
        type=int,
        default=_DEFAULTS.image_px,
        metavar='PX',
        help='side of the square depth image, pixels (default %(default)s)',
    )
    parser.add_argument(
        '--physics-variant',
        choices=PHYSICS_VARIANTS,
        default=_DEFAULTS.physics_variant,
        help='grasp physics (default %(default)s; the others are cells the calibration does '
        'not describe exactly: rounded jaws, compaction, depth from the highest point)',
    )


def run(args: argparse.Namespace) -> int:
    """Run `trendid simulate`: plan, simulate and write each session with a progress bar."""
    with refused(SimConfigError):
        cfg = SimConfig(
            seed=args.seed,
            n_factories=args.factories,
            materials=tuple(args.materials),
            sessions_per_material=args.sessions,
            grasps_per_session=args.grasps,
            image_px=args.image_size,
            physics_variant=args.physics_variant,
        )
    plans = session_plans(cfg)
    existing = [str(args.out / p.name) for p in plans if (args.out / p.name).exists()]
    if existing:
        raise CliError(f'bags exist already: {", ".join(existing)}')
    with failed(BagError):
        for plan in tqdm(plans, desc='simulate', unit='session'):
            write_session(run_session(cfg, plan), args.out)
    print(f'wrote {len(plans)} bags of {cfg.grasps_per_session} grasps to {args.out}')
    return 0
