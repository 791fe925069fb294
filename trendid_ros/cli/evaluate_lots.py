"""`trendid evaluate-lots`: lot-change detection and the lot library on held-out simulated lots.

Prints the tables (also written next to the report as ``<stem>.txt``) and writes the JSON
report (keys in INTERFACE.md "Reports"). Splits, seeds and training as `trendid evaluate`.
"""

from __future__ import annotations

import argparse
import io
import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from trendid_ros.cli import options
from trendid_ros.cli.errors import CliError, failed, refused, usage

if TYPE_CHECKING:
    from trendid_ros.evaluation.lot_changes import LotEvalConfig

HELP = (
    'evaluate lot-change detection and the library of past lots on back-to-back held-out '
    'simulated lots and in closed loop from the first grasp; write a JSON report'
)

NO_WORLD = (
    "refused: its held-out and recurring lots are the closed-form simulator's session plans "
    'and condition tables, its novel lots conditions away from its prototypes; not wired to a '
    'world file yet (docs/WORLD.md)'
)
"""Why ``--world`` is refused here."""

DEFAULTS = {'splits': 5, 'seed': 0, 'sim_seed': 0, 'threshold': 8.0}
"""`LotEvalConfig`'s defaults, as the options show them (test/test_cli_options.py checks)."""


class Tee(io.StringIO):
    """Keeps what is written (the .txt tables) and passes it on to stdout."""

    def write(self, s: str) -> int:
        """Keep ``s`` and write it to stdout."""
        sys.stdout.write(s)
        return super().write(s)

    def flush(self) -> None:
        """Flush stdout."""
        sys.stdout.flush()


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid evaluate-lots`."""
    options.add_out(parser, 'report (JSON)')
    options.add_quick(parser, '8 sessions, 1 split, short training: checks that it runs')
    parser.add_argument(
        '--splits', type=int, metavar='N', help=f'held-out splits (default {DEFAULTS["splits"]})'
    )
    options.add_seed(parser, int(DEFAULTS['seed']), 'the splits')
    options.add_seed(parser, int(DEFAULTS['sim_seed']), 'the simulated dataset', '--sim-seed')
    parser.add_argument(
        '--threshold',
        type=float,
        default=DEFAULTS['threshold'],
        help='detector threshold, nats (default %(default)s; lower = earlier, more false alarms)',
    )
    options.add_world(parser, f'not here: {NO_WORLD}')
    options.add_threads(parser)


def config_from(args: argparse.Namespace) -> LotEvalConfig:
    """The lot evaluation config the arguments describe."""
    from trendid_ros.evaluation.lot_changes import LotEvalConfig

    d = LotEvalConfig()
    ec = replace(d.eval, seed=args.seed, sim=replace(d.eval.sim, seed=args.sim_seed))
    cfg = replace(d, eval=ec, lots=replace(d.lots, threshold=args.threshold))
    if args.quick:
        cfg = cfg.quick()
    if args.splits is not None:
        cfg = replace(cfg, eval=replace(cfg.eval, splits=args.splits))
    return cfg


def write_tables(
    args: argparse.Namespace, evaluate: Callable[[Tee], dict[str, Any]], what: str = 'tables'
) -> int:
    """Run ``evaluate`` (its tables printed and kept), write the report and ``<stem>.txt``.

    Shared by the `evaluate-*` subcommands that print tables; model and report errors fail.
    """
    from trendid_ros.core.model.errors import ModelError
    from trendid_ros.evaluation.report import ReportError, ensure_writable, write_report

    out: Path = args.out
    text = out.with_suffix('.txt')
    tee = Tee()
    with failed(ReportError), failed(ModelError, prefix='model failed: '):
        ensure_writable(out)
        ensure_writable(text)
        report = evaluate(tee)
        write_report(out, report)
        try:
            text.write_text(tee.getvalue())
        except OSError as e:
            raise CliError(f'cannot write {text}: {e.strerror}') from e
    print(f'\nreport: {out}\n{what}: {text}')
    return 0


def run(args: argparse.Namespace) -> int:
    """Run `trendid evaluate-lots`."""
    from trendid_ros.core.lots import LotConfigError
    from trendid_ros.core.sim import SimConfigError
    from trendid_ros.evaluation.config import EvalConfigError
    from trendid_ros.evaluation.lot_changes import run_lot_evaluation

    if args.world is not None:
        raise usage(f'--world: {NO_WORLD}')
    with refused(EvalConfigError, SimConfigError, LotConfigError):
        cfg = config_from(args)
    options.apply_threads(args)
    return write_tables(args, lambda tee: run_lot_evaluation(cfg, tee))
