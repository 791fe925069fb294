"""`trendid evaluate-fleet`: the cold start of a cell on lots other cells closed (issue 14).

Prints the table (also written next to the report as ``<stem>.txt``) and writes the JSON
report (keys in INTERFACE.md "Reports"). Splits, seeds, training and held-out lots as
`trendid evaluate-lots`.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import torch

from trendid_ros.cli.errors import failed, refused
from trendid_ros.cli.evaluate_lots import _Tee
from trendid_ros.core.model.errors import ModelError
from trendid_ros.core.sim import SimConfigError
from trendid_ros.evaluation.config import EvalConfigError
from trendid_ros.evaluation.fleet_cold_start import FleetEvalConfig, run_fleet_evaluation
from trendid_ros.evaluation.report import ReportError, ensure_writable, write_report

HELP = (
    'evaluate the cold start of a cell that heard the lots other cells closed (/fleet/lots) '
    'against a cell that heard nothing, in closed loop from the first grasp; write a JSON report'
)

_DEFAULTS = FleetEvalConfig()


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid evaluate-fleet`."""
    parser.add_argument('--out', type=Path, required=True, metavar='FILE', help='report (JSON)')
    parser.add_argument(
        '--quick', action='store_true', help='smoke run (1 split, small data): not results'
    )
    parser.add_argument(
        '--splits', type=int, metavar='N', help=f'splits (default {_DEFAULTS.lots.eval.splits})'
    )
    parser.add_argument(
        '--senders',
        type=int,
        default=_DEFAULTS.senders,
        metavar='N',
        help='cells that close the lots first (default %(default)s)',
    )
    parser.add_argument(
        '--threads', type=int, default=1, metavar='N', help='torch threads (default %(default)s)'
    )


def config_from(args: argparse.Namespace) -> FleetEvalConfig:
    """The configuration the arguments describe (EvalConfigError on a bad value)."""
    if args.senders < 1:
        raise EvalConfigError(f'--senders must be >= 1, got {args.senders}')
    cfg = replace(_DEFAULTS, senders=args.senders)
    if args.quick:
        cfg = cfg.quick()
    if args.splits is not None:
        lots = cfg.lots
        cfg = replace(cfg, lots=replace(lots, eval=replace(lots.eval, splits=args.splits)))
    return cfg


def run(args: argparse.Namespace) -> int:
    """Run `trendid evaluate-fleet`."""
    with refused(EvalConfigError, SimConfigError):
        cfg = config_from(args)
    torch.set_num_threads(max(args.threads, 1))
    out: Path = args.out
    text = out.with_suffix('.txt')
    tee = _Tee()
    with failed(ReportError, OSError, ModelError):
        ensure_writable(out)
        report = run_fleet_evaluation(cfg, tee)
        write_report(out, report)
        text.write_text(tee.getvalue())
    print(f'\nreport: {out}\ntable: {text}')
    return 0
