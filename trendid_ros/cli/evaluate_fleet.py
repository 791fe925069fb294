"""`trendid evaluate-fleet`: the cold start of a cell on lots other cells closed (issue 14).

Prints the table (also written next to the report as ``<stem>.txt``) and writes the JSON
report (keys in INTERFACE.md "Reports"). Splits, seeds, training and held-out lots as
`trendid evaluate-lots`.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from typing import TYPE_CHECKING

from trendid_ros.cli import options
from trendid_ros.cli.errors import refused
from trendid_ros.cli.evaluate_lots import write_tables

if TYPE_CHECKING:
    from trendid_ros.evaluation.fleet_cold_start import FleetEvalConfig

HELP = (
    'evaluate the cold start of a cell that heard the lots other cells closed (/fleet/lots) '
    'against a cell that heard nothing, in closed loop from the first grasp; write a JSON report'
)

DEFAULTS = {'splits': 5, 'senders': 2}
"""`FleetEvalConfig`'s defaults, as the options show them (test/test_cli_options.py checks)."""


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid evaluate-fleet`."""
    options.add_out(parser, 'report (JSON)')
    options.add_quick(parser, '1 split, small data: checks that it runs')
    parser.add_argument(
        '--splits', type=int, metavar='N', help=f'splits (default {DEFAULTS["splits"]})'
    )
    parser.add_argument(
        '--senders',
        type=int,
        default=DEFAULTS['senders'],
        metavar='N',
        help='cells that close the lots first (default %(default)s)',
    )
    options.add_threads(parser)


def config_from(args: argparse.Namespace) -> FleetEvalConfig:
    """The configuration the arguments describe (EvalConfigError on a bad value)."""
    from trendid_ros.evaluation.config import EvalConfigError
    from trendid_ros.evaluation.fleet_cold_start import FleetEvalConfig

    if args.senders < 1:
        raise EvalConfigError(f'--senders must be >= 1, got {args.senders}')
    cfg = replace(FleetEvalConfig(), senders=args.senders)
    if args.quick:
        cfg = cfg.quick()
    if args.splits is not None:
        lots = cfg.lots
        cfg = replace(cfg, lots=replace(lots, eval=replace(lots.eval, splits=args.splits)))
    return cfg


def run(args: argparse.Namespace) -> int:
    """Run `trendid evaluate-fleet`."""
    from trendid_ros.core.sim import SimConfigError
    from trendid_ros.evaluation.config import EvalConfigError
    from trendid_ros.evaluation.fleet_cold_start import run_fleet_evaluation

    with refused(EvalConfigError, SimConfigError):
        cfg = config_from(args)
    options.apply_threads(args)
    return write_tables(args, lambda tee: run_fleet_evaluation(cfg, tee), 'table')
