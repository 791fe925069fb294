"""`trendid demo`: not implemented yet (filled by its issue)."""

from __future__ import annotations

import argparse
import sys

HELP = 'demo (not implemented yet)'


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid demo`."""


def run(args: argparse.Namespace) -> int:
    """Run `trendid demo`."""
    print('trendid demo: not implemented yet', file=sys.stderr)
    return 1
