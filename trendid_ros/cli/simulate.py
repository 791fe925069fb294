"""`trendid simulate`: simulate cell sessions and write one rosbag2 MCAP bag per session."""

from __future__ import annotations

import argparse

from trendid_ros.cli import options
from trendid_ros.cli.errors import CliError, failed, refused
from trendid_ros.cli.evaluate import PHYSICS_VARIANTS

HELP = 'simulate cell sessions of the synthetic SCARA cell and write one bag per session'

MATERIALS = ('chili', 'green_onion')
"""`core.sim.MATERIALS`, sorted (test/test_cli_options.py checks)."""
DEFAULTS = {'sessions': 10, 'grasps': 45, 'seed': 0, 'factories': 3, 'image_size': 64}
"""`SimConfig`'s defaults, as the options show them (test/test_cli_options.py checks)."""


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid simulate`."""
    options.add_out(parser, 'directory for the bags', 'DIR')
    parser.add_argument(
        '--sessions',
        type=int,
        default=DEFAULTS['sessions'],
        metavar='N',
        help='sessions (dates) per material (default %(default)s)',
    )
    parser.add_argument(
        '--grasps',
        type=int,
        default=DEFAULTS['grasps'],
        metavar='N',
        help='labelled grasps per session (default %(default)s)',
    )
    options.add_seed(parser, DEFAULTS['seed'], 'the sessions')
    parser.add_argument(
        '--materials',
        nargs='+',
        choices=MATERIALS,
        default=['green_onion', 'chili'],
        help='materials (default: %(default)s)',
    )
    parser.add_argument(
        '--factories',
        type=int,
        default=DEFAULTS['factories'],
        metavar='N',
        help='number of factories f1..fN (default %(default)s)',
    )
    parser.add_argument(
        '--image-size',
        type=int,
        default=DEFAULTS['image_size'],
        metavar='PX',
        help='side of the square depth image, pixels (default %(default)s)',
    )
    parser.add_argument(
        '--physics-variant',
        choices=PHYSICS_VARIANTS,
        default=PHYSICS_VARIANTS[0],
        help='grasp physics (default %(default)s; the others are cells the calibration does '
        'not describe exactly: rounded jaws, compaction, depth from the highest point)',
    )


def run(args: argparse.Namespace) -> int:
    """Run `trendid simulate`: plan, simulate and write each session with a progress bar."""
    from tqdm import tqdm

    from trendid_ros.bagio import BagError, write_session
    from trendid_ros.core.sim import SimConfig, SimConfigError, run_session, session_plans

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
