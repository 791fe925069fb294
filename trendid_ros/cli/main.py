"""The ``trendid`` command line: a thin layer that parses arguments and calls the library.

Each subcommand lives in its own module of this package (``evaluate-lots``: ``evaluate_lots``)
with ``HELP``, ``configure(parser)`` and ``run(args) -> int``; a subcommand refuses or fails
by raising `errors.CliError`, printed here once as ``trendid COMMAND: message``. A module
imports only the standard library and `cli` at its top (torch, numpy, rclpy and the evaluation
inside ``run``), so that building the parser, and every ``--help``, takes no time
(test/test_cli_options.py checks; bench row ``cli.help_s``).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from trendid_ros import __version__
from trendid_ros.cli.errors import CliError

SUBCOMMANDS = (
    'simulate',
    'train',
    'validate',
    'calibrate-floor',
    'evaluate',
    'evaluate-lots',
    'evaluate-fleet',
    'evaluate-generalisation',
    'spread',
    'replay',
    'report',
    'bench',
    'demo',
    'world-check',
)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog='trendid',
        description='Grasp-weight prediction with a latent Trend ID: simulate cell sessions, '
        'train, evaluate, replay bags into the node, benchmark, and run the demo.',
    )
    parser.add_argument('--version', action='version', version=f'%(prog)s {__version__}')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    for name in SUBCOMMANDS:
        module = importlib.import_module(f'trendid_ros.cli.{name.replace("-", "_")}')
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.configure(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``trendid`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args))
    except KeyboardInterrupt:
        return 130
    except CliError as e:
        print(f'trendid {args.command}: {e}', file=sys.stderr)
        return e.code


if __name__ == '__main__':
    sys.exit(main())
