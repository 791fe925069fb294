"""`trendid simulate`: simulate cell sessions and write one rosbag2 MCAP bag per session.

Without ``--world`` the closed-form simulator (`core/sim`); with ``--world FILE`` the MuJoCo
granular cell that world file describes (`core/world`, docs/WORLD.md), sessions run in
``--jobs`` processes and cached under ``--cache`` (``--sessions``, ``--grasps``, ``--seed``
then override the world file's ``session`` section).
"""

from __future__ import annotations

import argparse

from trendid_ros.cli import options
from trendid_ros.cli.errors import CliError, failed, refused
from trendid_ros.cli.evaluate import PHYSICS_VARIANTS

HELP = 'simulate cell sessions of the synthetic SCARA cell and write one bag per session'

MATERIALS = ('chili', 'green_onion')
"""`core.sim.MATERIALS`, sorted (test/test_cli_options.py checks)."""
DEFAULTS = {'sessions': 10, 'grasps': 45, 'seed': 0, 'factories': 3, 'image_size': 64}
"""`SimConfig`'s defaults, as the options show them (test/test_cli_options.py checks); with
``--world`` the world file's ``session`` section gives ``sessions``, ``grasps`` and ``seed``."""


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid simulate`."""
    options.add_out(parser, 'directory for the bags', 'DIR')
    parser.add_argument(
        '--sessions',
        type=int,
        default=None,
        metavar='N',
        help=f'sessions (dates) per material (default {DEFAULTS["sessions"]}, or the world '
        "file's)",
    )
    parser.add_argument(
        '--grasps',
        type=int,
        default=None,
        metavar='N',
        help=f"labelled grasps per session (default {DEFAULTS['grasps']}, or the world file's)",
    )
    options.add_seed(
        parser, None, f"the sessions (default {DEFAULTS['seed']}, or the world file's)"
    )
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
    options.add_world(
        parser,
        'simulated instead of the closed-form simulator; --materials, --factories, '
        "--image-size and --physics-variant are then the world file's",
    )


def _run_world(args: argparse.Namespace) -> int:
    """`trendid simulate --world FILE`."""
    from tqdm import tqdm

    from trendid_ros.bagio import BagError, write_session
    from trendid_ros.core.world import (
        WorldFileError,
        iter_world_sessions,
        load_world,
        world_session_plans,
    )

    if args.jobs < 1:
        raise CliError('--jobs must be >= 1')
    with refused(WorldFileError):
        world = load_world(args.world)
        changes = {
            key: value
            for key, value in (
                ('sessions_per_material', args.sessions),
                ('grasps_per_session', args.grasps),
                ('seed', args.seed),
            )
            if value is not None
        }
        world = world.with_session(**changes)
    plans = world_session_plans(world)
    existing = [str(args.out / p.name) for p in plans if (args.out / p.name).exists()]
    if existing:
        raise CliError(f'bags exist already: {", ".join(existing)}')
    sessions = iter_world_sessions(world, plans, args.jobs, args.cache)
    with failed(BagError):
        for session in tqdm(sessions, total=len(plans), desc='simulate', unit='session'):
            write_session(session, args.out)
    print(
        f'wrote {len(plans)} bags of {world.session.grasps_per_session} grasps of world '
        f'{world.name} ({args.world}) to {args.out}'
    )
    return 0


def run(args: argparse.Namespace) -> int:
    """Run `trendid simulate`: plan, simulate and write each session with a progress bar."""
    if args.world is not None:
        return _run_world(args)
    from tqdm import tqdm

    from trendid_ros.bagio import BagError, write_session
    from trendid_ros.core.sim import SimConfig, SimConfigError, run_session, session_plans

    def given(value: int | None, key: str) -> int:
        return DEFAULTS[key] if value is None else value

    with refused(SimConfigError):
        cfg = SimConfig(
            seed=given(args.seed, 'seed'),
            n_factories=args.factories,
            materials=tuple(args.materials),
            sessions_per_material=given(args.sessions, 'sessions'),
            grasps_per_session=given(args.grasps, 'grasps'),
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
