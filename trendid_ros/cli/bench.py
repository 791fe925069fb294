"""`trendid bench`: not implemented yet (filled by its issue)."""

from __future__ import annotations

import argparse
import sys

HELP = 'bench (not implemented yet)'


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid bench`."""


def run(args: argparse.Namespace) -> int:
    """Run `trendid bench`."""
    print('trendid bench: not implemented yet', file=sys.stderr)
    return 1
