"""`trendid evaluate`: not implemented yet (filled by its issue)."""

from __future__ import annotations

import argparse
import sys

HELP = 'evaluate (not implemented yet)'


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid evaluate`."""


def run(args: argparse.Namespace) -> int:
    """Run `trendid evaluate`."""
    print('trendid evaluate: not implemented yet', file=sys.stderr)
    return 1
