"""`trendid replay`: not implemented yet (filled by its issue)."""

from __future__ import annotations

import argparse
import sys

HELP = 'replay (not implemented yet)'


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid replay`."""


def run(args: argparse.Namespace) -> int:
    """Run `trendid replay`."""
    print('trendid replay: not implemented yet', file=sys.stderr)
    return 1
