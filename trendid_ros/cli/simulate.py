"""`trendid simulate`: not implemented yet (filled by its issue)."""

from __future__ import annotations

import argparse
import sys

HELP = 'simulate (not implemented yet)'


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid simulate`."""


def run(args: argparse.Namespace) -> int:
    """Run `trendid simulate`."""
    print('trendid simulate: not implemented yet', file=sys.stderr)
    return 1
