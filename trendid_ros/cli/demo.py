"""`trendid demo`: the Trend model vs the no-Trend model in closed loop on unseen cells.

Uses the shipped checkpoints (models/, ``make model``) or trains them, starts one
``grasp_weight_node`` per model and a ``sim_cell`` per environment over DDS on loopback (the
environments follow each other unannounced: the Trend node must detect the lot changes), prints
a line per grasp and per detected lot change, then the table, the lot table and the paths of
the JSON summary and the figures. ``--cells N``: the fleet demo (`demo.fleet_show`);
``--plant``: the plant demo, shift, train, validate, swap (`demo.plant_show`). Every
child is stopped on the way out (also on Ctrl-C, SIGTERM or an error).
"""

from __future__ import annotations

import argparse
import signal
from collections.abc import Callable
from pathlib import Path
from types import FrameType

from trendid_ros.cli.errors import failed, usage
from trendid_ros.demo.config import ENVIRONMENTS, DemoConfig, DemoError
from trendid_ros.demo.fleet_show import (
    FLEET_LOTS,
    MIN_GRASPS,
    FleetDemoConfig,
    FleetDemoResult,
    run_fleet_demo,
)
from trendid_ros.demo.plant_show import PlantDemoConfig, run_plant_demo
from trendid_ros.demo.run import DemoOutcome, run_demo

HELP = 'closed-loop demo: Trend vs no-Trend node and the simulated cell over DDS on loopback'

_CFG = DemoConfig()
_FLEET = FleetDemoConfig()
_PLANT = PlantDemoConfig()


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
    parser.add_argument(
        '--out',
        type=Path,
        default=Path('out/demo'),
        metavar='DIR',
        help='directory for trained models, logs, demo.json and figures (default %(default)s)',
    )
    parser.add_argument(
        '--environments',
        type=int,
        metavar='N',
        help=f'unseen environments, 1..{len(ENVIRONMENTS)} (default {_CFG.environments}); '
        f'with --cells: lots, 1..{len(FLEET_LOTS)} (default {_FLEET.lots}); with --plant: '
        f'lots of the shift per cell, the last held out, >= 2 (default {_PLANT.lots})',
    )
    parser.add_argument(
        '--grasps',
        type=int,
        metavar='N',
        help=f'grasps per environment and model (default {_CFG.grasps}); with --cells: per '
        f'lot and cell, >= {MIN_GRASPS} (default {_FLEET.grasps}); with --plant: per lot and '
        f'cell (default {_PLANT.grasps})',
    )
    parser.add_argument(
        '--period',
        type=float,
        default=_CFG.period_s,
        metavar='S',
        help='wall seconds between a weight and the next image (default %(default)s)',
    )
    parser.add_argument(
        '--cells',
        type=int,
        metavar='N',
        help='instead: the fleet demo over DDS, N simulated cells, the last meeting the lots '
        'the others closed, against a cell that heard nothing (trendid_ros/demo/fleet_show.py); '
        f"with --plant: the plant's cells, >= 2 (default {_PLANT.cells})",
    )
    parser.add_argument(
        '--plant',
        action='store_true',
        help='instead: the plant demo over DDS: the cells run a shift on the model, their '
        'journals train a candidate, trendid validate compares it on held-out lots, the '
        'candidate is swapped into the running cells (~/load_model) and they go on '
        '(trendid_ros/demo/plant_show.py)',
    )
    parser.add_argument(
        '--after',
        type=int,
        metavar='N',
        help=f'with --plant: lots per cell after the swap (default {_PLANT.after})',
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
        help=f'seed of the first environment; the k-th uses N + k (default {_CFG.seed}; with '
        f"--cells: of the first lot, default {_FLEET.seed}; with --plant: of cell 1's first "
        f'lot, default {_PLANT.seed})',
    )


def _terminate(signum: int, frame: FrameType | None) -> None:
    """SIGTERM: leave through the same clean-up as Ctrl-C (exit status 128 + signal)."""
    raise SystemExit(128 + signum)


def run(args: argparse.Namespace) -> int:
    """Run `trendid demo`."""
    if args.plant:
        return _plant(args)
    if args.after is not None or args.quick_train:
        raise usage('--after and --quick-train go with --plant')
    if args.cells is not None:
        return _fleet(args)

    def demo() -> DemoOutcome:
        cfg = DemoConfig(
            environments=_CFG.environments if args.environments is None else args.environments,
            grasps=_CFG.grasps if args.grasps is None else args.grasps,
            period_s=args.period,
            seed=_CFG.seed if args.seed is None else args.seed,
        )
        return run_demo(cfg, args.out, print, args.model, args.no_trend_model)

    return _guarded(demo, 'demo')


def _fleet(args: argparse.Namespace) -> int:
    """`trendid demo --cells N` (the fleet demo over DDS)."""
    if args.cells < 2:
        raise usage(f'--cells needs at least 2, got {args.cells}')

    def demo() -> FleetDemoResult:
        cfg = FleetDemoConfig(
            cells=args.cells,
            seed=_FLEET.seed if args.seed is None else args.seed,
            lots=_FLEET.lots if args.environments is None else args.environments,
            grasps=_FLEET.grasps if args.grasps is None else args.grasps,
            period_s=args.period,
        )
        return run_fleet_demo(cfg, args.out, print, args.model)

    return _guarded(demo, 'fleet demo')


def _plant(args: argparse.Namespace) -> int:
    """`trendid demo --plant` (the plant demo over DDS)."""
    if args.no_trend_model is not None:
        raise usage('--no-trend-model does not go with --plant')

    def demo() -> FleetDemoResult:
        cfg = PlantDemoConfig(
            cells=_PLANT.cells if args.cells is None else args.cells,
            lots=_PLANT.lots if args.environments is None else args.environments,
            after=_PLANT.after if args.after is None else args.after,
            grasps=_PLANT.grasps if args.grasps is None else args.grasps,
            quick_train=args.quick_train,
            period_s=args.period,
            seed=_PLANT.seed if args.seed is None else args.seed,
        )
        return run_plant_demo(cfg, args.out, print, args.model)

    return _guarded(demo, 'plant demo')


def _guarded(demo: Callable[[], DemoOutcome | FleetDemoResult], what: str) -> int:
    """Run ``demo`` with SIGTERM as Ctrl-C; print its table and files (a DemoError fails)."""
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
