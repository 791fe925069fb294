"""`trendid demo`: the Trend model vs the no-Trend model in closed loop on unseen cells.

Uses the shipped checkpoints (models/, ``make model``) or trains them, starts per model a
``fleet_host`` serving one cell and a ``sim_cell`` per environment over DDS on loopback (the
environments follow each other unannounced: the Trend node must detect the lot changes), prints
a line per grasp and per detected lot change, then the table, the lot table and the paths of
the JSON summary and the figures. ``--cells N``: the fleet demo (`demo.fleet_show`);
``--plant``: the plant demo, shift, train, validate and its decision followed
(`demo.plant_show`); all three are scenarios of one driver (`demo.host`). Every
child is stopped on the way out (also on Ctrl-C, SIGTERM or an error).
"""

from __future__ import annotations

import argparse
import signal
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from trendid_ros.cli import options
from trendid_ros.cli.errors import failed, refused, usage

if TYPE_CHECKING:
    from trendid_ros.demo.fleet_show import FleetDemoResult
    from trendid_ros.demo.run import DemoOutcome

HELP = 'closed-loop demo: Trend vs no-Trend node and the simulated cell over DDS on loopback'

DEFAULTS: dict[str, dict[str, float]] = {
    'demo': {'environments': 3, 'of': 4, 'grasps': 45, 'period_s': 0.1, 'seed': 90_000},
    'fleet': {'lots': 4, 'grasps': 25, 'min_grasps': 10, 'seed': 90_500},
    'plant': {'cells': 2, 'lots': 3, 'after': 1, 'grasps': 30, 'seed': 90_700},
}
"""The demo configs' defaults, as the options show them (test/test_cli_options.py checks)."""
_CFG, _FLEET, _PLANT = DEFAULTS['demo'], DEFAULTS['fleet'], DEFAULTS['plant']


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid demo`."""
    parser.add_argument(
        '--model',
        type=Path,
        metavar='FILE',
        help='Trend checkpoint (default: models/default.pt if it loads, else train one)',
    )
    parser.add_argument(
        '--no-trend-model',
        type=Path,
        metavar='FILE',
        help='no-Trend checkpoint, trend_dim 0 (default: models/no_trend.pt if it loads and '
        "shares the Trend model's CNN, else train one on it)",
    )
    options.add_out(
        parser,
        'directory for trained models, logs, demo.json and figures',
        'DIR',
        Path('out/demo'),
    )
    parser.add_argument(
        '--environments',
        type=int,
        metavar='N',
        help=f'unseen environments, 1..{_CFG["of"]} (default {_CFG["environments"]}); '
        f'with --cells: lots, 1..{_FLEET["lots"]} (default {_FLEET["lots"]}); with --plant: '
        f'lots of the shift per cell, the last held out, >= 2 (default {_PLANT["lots"]})',
    )
    parser.add_argument(
        '--grasps',
        type=int,
        metavar='N',
        help=f'grasps per environment and model (default {_CFG["grasps"]}); with --cells: per '
        f'lot and cell, >= {_FLEET["min_grasps"]} (default {_FLEET["grasps"]}); with --plant: '
        f'per lot and cell (default {_PLANT["grasps"]})',
    )
    parser.add_argument(
        '--period',
        type=float,
        default=_CFG['period_s'],
        metavar='S',
        help='wall seconds between a weight and the next image (default %(default)s)',
    )
    parser.add_argument(
        '--cells',
        type=int,
        metavar='N',
        help='instead: the fleet demo over DDS, N simulated cells, the last meeting the lots '
        'the others closed, against a cell that heard nothing (trendid_ros/demo/fleet_show.py); '
        f"with --plant: the plant's cells, >= 2 (default {_PLANT['cells']})",
    )
    parser.add_argument(
        '--plant',
        action='store_true',
        help='instead: the plant demo over DDS: the cells run a shift on the model, their '
        'journals train a candidate, trendid validate compares it on held-out lots and the '
        'cells follow its decision (PROMOTE: the candidate is swapped into the running cells, '
        '~/load_model; KEEP: they keep the current model) and go on '
        '(trendid_ros/demo/plant_show.py)',
    )
    parser.add_argument(
        '--after',
        type=int,
        metavar='N',
        help=f"with --plant: lots per cell after validate's decision (default {_PLANT['after']})",
    )
    parser.add_argument(
        '--quick-train',
        action='store_true',
        help='with --plant: train the candidate with trendid train --quick (a few epochs, for '
        'smoke runs; default: the default schedule, a few seconds on this data)',
    )
    parser.add_argument(
        '--seed',
        type=int,
        metavar='N',
        help=f'seed of the first environment; the k-th uses N + k (default {_CFG["seed"]}; with '
        f"--cells: of the first lot, default {_FLEET['seed']}; with --plant: of cell 1's first "
        f'lot, default {_PLANT["seed"]})',
    )
    options.add_world(
        parser,
        "the cells the nodes grasp in, and the models' training data when they are trained "
        '(not with --cells or --plant)',
    )


def _terminate(signum: int, frame: FrameType | None) -> None:
    """SIGTERM: leave through the same clean-up as Ctrl-C (exit status 128 + signal)."""
    raise SystemExit(128 + signum)


def _given(**fields: Any) -> dict[str, Any]:
    """The fields the options set (None: the config's default)."""
    return {k: v for k, v in fields.items() if v is not None}


def run(args: argparse.Namespace) -> int:
    """Run `trendid demo`."""
    if args.world is not None and (args.plant or args.cells is not None):
        raise usage(
            '--world goes with the two-model demo only: the fleet and plant demos run the '
            'closed-form cells (their lots are its condition tables)'
        )
    if args.plant:
        return _plant(args)
    if args.after is not None or args.quick_train:
        raise usage('--after and --quick-train go with --plant')
    if args.cells is not None:
        return _fleet(args)
    if args.jobs < 1:
        raise usage('--jobs must be >= 1')

    def demo() -> DemoOutcome:
        from trendid_ros.demo.config import WORLD_GRASP_TIMEOUT_S, DemoConfig
        from trendid_ros.demo.run import run_demo

        given: dict[str, Any] = _given(
            environments=args.environments, grasps=args.grasps, seed=args.seed
        )
        load = None
        if args.world is not None:
            from trendid_ros.core.sim import SimConfig, SimConfigError
            from trendid_ros.core.world import WorldFileError, load_world
            from trendid_ros.demo.models import world_sessions
            from trendid_ros.evaluation.world_backend import world_sim

            with refused(WorldFileError, SimConfigError):
                world = load_world(args.world)
                sim = world_sim(world, SimConfig())
            given.update(world=world, sim=sim, grasp_timeout_s=WORLD_GRASP_TIMEOUT_S)
            load = world_sessions(world, args.jobs, args.cache)
        cfg = DemoConfig(period_s=args.period, **given)
        return run_demo(cfg, args.out, print, args.model, args.no_trend_model, load)

    return _guarded(demo, 'demo')


def _fleet(args: argparse.Namespace) -> int:
    """`trendid demo --cells N` (the fleet demo over DDS)."""
    if args.cells < 2:
        raise usage(f'--cells needs at least 2, got {args.cells}')

    def demo() -> FleetDemoResult:
        from trendid_ros.demo.fleet_show import FleetDemoConfig, run_fleet_demo

        given = _given(seed=args.seed, lots=args.environments, grasps=args.grasps)
        cfg = FleetDemoConfig(cells=args.cells, period_s=args.period, **given)
        return run_fleet_demo(cfg, args.out, print, args.model)

    return _guarded(demo, 'fleet demo')


def _plant(args: argparse.Namespace) -> int:
    """`trendid demo --plant` (the plant demo over DDS)."""
    if args.no_trend_model is not None:
        raise usage('--no-trend-model does not go with --plant')

    def demo() -> FleetDemoResult:
        from trendid_ros.demo.plant_show import PlantDemoConfig, run_plant_demo

        given = _given(
            cells=args.cells,
            lots=args.environments,
            after=args.after,
            grasps=args.grasps,
            seed=args.seed,
        )
        cfg = PlantDemoConfig(quick_train=args.quick_train, period_s=args.period, **given)
        return run_plant_demo(cfg, args.out, print, args.model)

    return _guarded(demo, 'plant demo')


def _guarded(demo: Callable[[], DemoOutcome | FleetDemoResult], what: str) -> int:
    """Run ``demo`` with SIGTERM as Ctrl-C; print its table and files (a DemoError fails)."""
    from trendid_ros.demo.config import DemoError

    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        with failed(DemoError):
            result = demo()
    finally:
        signal.signal(signal.SIGTERM, previous)
    print()
    print(result.table)
    print()
    for role, path in result.files.items():
        print(f'{role}: {path}')
    print(f'{what} done in {result.seconds:.0f} s; no process left running')
    return 0
