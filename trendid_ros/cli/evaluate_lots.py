"""`trendid evaluate-lots`: lot-change detection and the lot library on held-out simulated lots.

Prints the tables (also written next to the report as ``<stem>.txt``) and writes the JSON
report (keys in INTERFACE.md "Reports"). Splits, seeds and training as `trendid evaluate`.
"""

from __future__ import annotations

import argparse
import io
import sys
from dataclasses import replace
from pathlib import Path

import torch

from trendid_ros.cli.errors import CliError, failed, refused, usage
from trendid_ros.core.lots import LotConfigError
from trendid_ros.core.model.errors import ModelError
from trendid_ros.core.sim import SimConfigError
from trendid_ros.evaluation.config import EvalConfigError
from trendid_ros.evaluation.lot_changes import LotEvalConfig, run_lot_evaluation
from trendid_ros.evaluation.report import ReportError, ensure_writable, write_report

HELP = (
    'evaluate lot-change detection and the library of past lots on back-to-back held-out '
    'simulated lots and in closed loop from the first grasp; write a JSON report'
)

_DEFAULTS = LotEvalConfig()


class _Tee(io.StringIO):
    """Keeps what is written (the .txt tables) and passes it on to stdout."""

    def write(self, s: str) -> int:
        sys.stdout.write(s)
        return super().write(s)

    def flush(self) -> None:
        sys.stdout.flush()


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid evaluate-lots`."""
    parser.add_argument('--out', type=Path, required=True, metavar='FILE', help='report (JSON)')
    parser.add_argument(
        '--quick',
        action='store_true',
        help='smoke run (8 sessions, 1 split, short training): checks that it runs, not results',
    )
    parser.add_argument(
        '--splits',
        type=int,
        metavar='N',
        help=f'held-out splits (default {_DEFAULTS.eval.splits})',
    )
    parser.add_argument(
        '--seed',
        type=int,
        default=_DEFAULTS.eval.seed,
        help='seed of the splits (default %(default)s)',
    )
    parser.add_argument(
        '--sim-seed',
        type=int,
        default=_DEFAULTS.eval.sim.seed,
        help='seed of the simulated dataset (default %(default)s)',
    )
    parser.add_argument(
        '--threshold',
        type=float,
        default=_DEFAULTS.lots.threshold,
        help='detector threshold, nats (default %(default)s; lower = earlier, more false alarms)',
    )
    parser.add_argument(
        '--threads', type=int, default=1, metavar='N', help='torch threads (default %(default)s)'
    )


def config_from(args: argparse.Namespace) -> LotEvalConfig:
    """The lot evaluation config the arguments describe."""
    ec = replace(
        _DEFAULTS.eval, seed=args.seed, sim=replace(_DEFAULTS.eval.sim, seed=args.sim_seed)
    )
    cfg = replace(_DEFAULTS, eval=ec, lots=replace(_DEFAULTS.lots, threshold=args.threshold))
    if args.quick:
        cfg = cfg.quick()
    if args.splits is not None:
        cfg = replace(cfg, eval=replace(cfg.eval, splits=args.splits))
    return cfg


def run(args: argparse.Namespace) -> int:
    """Run `trendid evaluate-lots`."""
    with refused(EvalConfigError, SimConfigError, LotConfigError):
        cfg = config_from(args)
    if args.threads < 1:
        raise usage(f'--threads must be >= 1, got {args.threads}')
    torch.set_num_threads(args.threads)
    out: Path = args.out
    text = out.with_suffix('.txt')
    tee = _Tee()
    with failed(ReportError), failed(ModelError, prefix='model failed: '):
        ensure_writable(out)
        ensure_writable(text)
        report = run_lot_evaluation(cfg, tee)
        write_report(out, report)
        try:
            text.write_text(tee.getvalue())
        except OSError as e:
            raise CliError(f'cannot write {text}: {e.strerror}') from e
    print(f'\nreport: {out}\ntables: {text}')
    return 0
