"""`trendid report`: a shift report (one HTML page) from a node's state_dir or a recorded bag."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from trendid_ros.cli import bag_topics, options
from trendid_ros.cli.errors import CliError, refused, usage

HELP = (
    'write a shift report for a plant manager, one self-contained HTML page: delivered '
    'weight against the target, success rate, CV, give-away and under-fill, lot changes and '
    'the Trend over time, from a node state_dir (its journal) or a bag recorded with the node'
)

DEFAULT_WINDOW = 20
"""`shift_report.DEFAULT_WINDOW`, as the option shows it (test/test_cli_options.py checks)."""


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid report`."""
    parser.add_argument(
        'source',
        type=Path,
        metavar='SOURCE',
        help='a grasp_weight_node state_dir (holding journal.jsonl) or a rosbag2 bag recorded '
        'with the node (e.g. trendid replay --record)',
    )
    options.add_out(parser, 'the HTML page to write', default=Path('shift_report.html'))
    parser.add_argument(
        '--target-g',
        type=float,
        metavar='G',
        help="target weight, g (the node's target_weight_g); needed for a journal, which does "
        'not record it; replaces what a bag records in grasp/prediction',
    )
    parser.add_argument(
        '--tol-g',
        type=float,
        metavar='G',
        help="tolerance, g (the node's tolerance_g); as --target-g",
    )
    parser.add_argument(
        '--window',
        type=int,
        default=DEFAULT_WINDOW,
        metavar='N',
        help='grasps in the rolling success rate and CV (default %(default)s)',
    )
    parser.add_argument('--title', default='', help='page title (default: from the source)')
    parser.add_argument('--json', type=Path, metavar='FILE', help='also write the numbers as JSON')
    bag_topics.configure(parser)


def run(args: argparse.Namespace) -> int:
    """Run `trendid report`."""
    from trendid_ros.shift_report import (
        ReportSourceError,
        TargetOptions,
        build_report,
        report_dict,
    )

    if args.window < 1:
        raise usage(f'--window must be at least 1 grasp, got {args.window}')
    with refused(ReportSourceError):
        options = TargetOptions(args.target_g, args.tol_g)
        report = build_report(
            args.source, options, bag_topics.topic_config(args), args.window, args.title
        )
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(report.html, encoding='utf-8')
        if args.json is not None:
            numbers = report_dict(report.data, report.stats)
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(numbers, indent=2) + '\n', encoding='utf-8')
    except OSError as e:
        raise CliError(f'cannot write {e.filename}: {e.strerror}') from e
    s = report.stats.overall
    print(
        f'wrote {args.out}: {s.grasps} grasps, success {100 * s.success_rate:.1f} %, '
        f'CV {100 * s.cv:.1f} %, give-away {s.give_away_g:.1f} g '
        f'({s.give_away_per_grasp_g:.2f} g per grasp), under-fill {s.under_fill_g:.1f} g, '
        f'{len(report.data.lot_starts)} lot changes, {len(report.plots)} figures'
    )
    return 0
