"""`trendid train`: not implemented yet (filled by its issue)."""

from __future__ import annotations

import argparse
import sys

HELP = 'train (not implemented yet)'


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid train`."""


def run(args: argparse.Namespace) -> int:
    """Run `trendid train`."""
    print('trendid train: not implemented yet', file=sys.stderr)
    return 1
