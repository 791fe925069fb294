"""`trendid validate`: score a candidate checkpoint against the current one on recorded lots.

Exit codes: 0 promote, 3 keep, 4 nothing to validate on (no fresh lot), 1 a failure, 2
arguments refused (docs/INTERFACE.md, ``trendid validate``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from trendid_ros.cli import bag_topics, options, scale_options
from trendid_ros.cli.errors import CliError, failed, refused, usage

HELP = (
    'score a candidate checkpoint against the current one on the newest lots neither trained '
    "on (and on the current one's training lots) and say promote or keep"
)

PROMOTE = 0
"""Exit code: promote the candidate."""
KEEP = 3
"""Exit code: keep the current model."""
NOTHING = 4
"""Exit code: no fresh lot to validate on."""

DEFAULTS = {
    'last': 10,
    'target_g': 6.0,
    'tol_g': 0.75,
    'candidates': 64,
    'min_grasps': options.MIN_GRASPS,
}
"""`ValidateConfig`'s, `NodeParams`' and `ReadOptions`' defaults, as the options show them
(test/test_cli_options.py checks)."""


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid validate`."""
    parser.add_argument(
        'records',
        nargs='+',
        type=Path,
        metavar='INPUT',
        help='node state_dirs (each lot a session), bags and folders of them, as trendid train '
        'takes them',
    )
    parser.add_argument(
        '--candidate', type=Path, required=True, metavar='NEW.pt', help='the checkpoint to try'
    )
    parser.add_argument(
        '--current', type=Path, required=True, metavar='OLD.pt', help='the checkpoint in use'
    )
    parser.add_argument(
        '--last',
        type=int,
        default=DEFAULTS['last'],
        metavar='N',
        help='score the N most recent fresh lots (0: all; default %(default)s)',
    )
    parser.add_argument('--json', type=Path, metavar='FILE', help='write the report here')
    parser.add_argument(
        '--target-g',
        type=float,
        default=DEFAULTS['target_g'],
        metavar='G',
        help="target weight of the success estimate (the node's target_weight_g; default "
        '%(default)s)',
    )
    parser.add_argument(
        '--tol-g',
        type=float,
        default=DEFAULTS['tol_g'],
        metavar='G',
        help="half-width of the success band (the node's tolerance_g; default %(default)s)",
    )
    parser.add_argument(
        '--candidates',
        type=int,
        default=DEFAULTS['candidates'],
        metavar='K',
        help="candidate depths of the policy (the node's num_candidates; default %(default)s)",
    )
    options.add_reading(parser, 'score')
    options.add_threads(parser)
    bag_topics.configure(parser)
    scale_options.configure(parser)


def run(args: argparse.Namespace) -> int:
    """Run `trendid validate`: read the lots, score both models, print, write, decide."""
    from trendid_ros.cli import record_inputs
    from trendid_ros.cli.train import give_calibration
    from trendid_ros.core.model import GraspModel, ModelError
    from trendid_ros.evaluation.promotion import (
        NothingToValidateError,
        ValidateConfig,
        report,
        table,
        validate,
    )
    from trendid_ros.evaluation.report import ensure_writable, write_report

    options.apply_threads(args)
    if args.min_grasps < 1:
        raise usage(f'--min-grasps must be >= 1, got {args.min_grasps}')
    with refused(ValueError):
        cfg = ValidateConfig(
            last=args.last,
            target_g=args.target_g,
            tolerance_g=args.tol_g,
            candidates=args.candidates,
        )
    with failed(*record_inputs.READ_ERRORS, ModelError):
        if args.json is not None:
            ensure_writable(args.json)
        models = {
            'candidate': GraspModel.load(args.candidate),
            'current': GraspModel.load(args.current),
        }
        read = record_inputs.read_options(args)
        sessions = list(record_inputs.iter_inputs(args.records, read))
        if read.bags.calibration is not None:
            give_calibration(sessions, read.bags.calibration)
        try:
            result = validate(models, sessions, cfg)
        except NothingToValidateError as e:
            raise CliError(str(e), NOTHING) from e
        out = report(result, {'candidate': str(args.candidate), 'current': str(args.current)})
        if args.json is not None:
            write_report(args.json, out)
    print(table(result))
    if result.fresh_available > len(result.fresh):
        print(
            f'({len(result.fresh)} most recent of {result.fresh_available} fresh lots scored: '
            '--last)',
            file=sys.stderr,
        )
    if args.json is not None:
        print(f'wrote {args.json}', file=sys.stderr)
    return PROMOTE if result.decision.promote else KEEP
