"""`trendid spread`: the ranking over training seeds, and a shape-shift test, as a JSON report.

Trains the Trend model with several seeds on the evaluation's splits (``seeds``) and scores
the methods on sessions of a new, in-span gripper (``shape``); `evaluation.spread`.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace

from trendid_ros.cli import options
from trendid_ros.cli.errors import failed, refused, usage

HELP = (
    'spread of trend and its strongest competitors over training seeds, and their scores on '
    'a new in-span gripper (a depth-shape shift); writes a JSON report'
)

DEFAULTS = {'train_seeds': 3, 'seed_splits': 5}
"""`SpreadConfig`'s defaults, as the options show them (test/test_cli_options.py checks)."""
SECTIONS = ('seeds', 'shape')


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid spread`."""
    options.add_out(parser, 'report (JSON)')
    options.add_quick(parser, 'small data: checks that it runs')
    parser.add_argument(
        '--train-seeds',
        type=int,
        metavar='N',
        help=f'training seeds per split (default {DEFAULTS["train_seeds"]})',
    )
    parser.add_argument(
        '--seed-splits',
        type=int,
        metavar='N',
        help=f"the evaluation's first N splits (default {DEFAULTS['seed_splits']})",
    )
    parser.add_argument(
        '--sections',
        default=','.join(SECTIONS),
        help='comma-separated sections to run (default %(default)s)',
    )
    options.add_threads(parser)


def run(args: argparse.Namespace) -> int:
    """Run `trendid spread`."""
    from trendid_ros.core.model.errors import ModelError
    from trendid_ros.evaluation.report import ReportError, ensure_writable, write_report
    from trendid_ros.evaluation.spread import SpreadConfig, run_spread

    sections = [s for s in args.sections.split(',') if s]
    unknown = sorted(set(sections) - set(SECTIONS))
    if unknown or not sections:
        raise usage(f'sections must be among {SECTIONS}, got {args.sections!r}')
    options.apply_threads(args)
    with refused(ValueError):
        cfg = SpreadConfig().quick() if args.quick else SpreadConfig()
        cfg = replace(
            cfg,
            train_seeds=args.train_seeds or cfg.train_seeds,
            seed_splits=args.seed_splits or cfg.seed_splits,
        )
    with failed(ReportError), failed(ModelError, prefix='model failed: '):
        ensure_writable(args.out)
        report = run_spread(cfg, sys.stdout, sections)
        write_report(args.out, report)
    print(f'\nreport: {args.out}')
    return 0
