"""The options several subcommands share, each defined once, with one behaviour.

``--out``, ``--quick``, ``--seed`` / ``--sim-seed`` / ``--train-seed``, ``--threads``, ``--roi``,
``--world`` / ``--jobs`` / ``--cache`` (the MuJoCo world of a world file instead of the
closed-form simulator), and how recorded inputs are read (``--calibration``, ``--strict``,
``--min-grasps``, ``--roi``: `trendid train` and `validate`).

Building the parser imports nothing beyond the standard library (``trendid --help`` answers
without loading torch, numpy, rclpy or the evaluation): a default that a config dataclass
holds is written here or in the subcommand as a literal, and test/test_cli_options.py checks
every such literal against the config it mirrors.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from trendid_ros.cli.errors import usage

if TYPE_CHECKING:
    from trendid_ros.core.roi import Roi

THREADS = 1
"""Default torch threads: the per-grasp work and the small convolutions gain nothing from
more, and on a busy 2-core machine 2 threads took twice as long as 1."""


def add_out(
    parser: argparse.ArgumentParser,
    help: str,
    metavar: str = 'FILE',
    default: Path | None = None,
    required: bool | None = None,
) -> None:
    """``--out``: where the subcommand writes (required unless it has a ``default``)."""
    if default is not None:
        help = f'{help} (default %(default)s)'
    parser.add_argument(
        '--out',
        type=Path,
        default=default,
        required=default is None if required is None else required,
        metavar=metavar,
        help=help,
    )


def add_quick(parser: argparse.ArgumentParser, what: str) -> None:
    """``--quick``: a smoke run; ``what`` says what it shrinks (its figures are not results)."""
    parser.add_argument('--quick', action='store_true', help=f'smoke run ({what})')


def add_seed(
    parser: argparse.ArgumentParser, default: int | None, what: str, flag: str = '--seed'
) -> None:
    """``--seed`` (or ``flag``, e.g. ``--sim-seed``): the seed of ``what``."""
    shown = '' if default is None else ' (default %(default)s)'
    parser.add_argument(
        flag, type=int, default=default, metavar='N', help=f'seed of {what}{shown}'
    )


def add_world(parser: argparse.ArgumentParser, what: str) -> None:
    """``--world FILE`` (``what``: what the world replaces), ``--jobs``, ``--cache``.

    The last two: how its data set is simulated (`core.world.generate_world_dataset`).
    """
    parser.add_argument(
        '--world',
        type=Path,
        metavar='FILE',
        help=f'the MuJoCo granular cell of this world file (docs/WORLD.md): {what}',
    )
    parser.add_argument(
        '--jobs',
        type=int,
        default=1,
        metavar='N',
        help='with --world: sessions simulated in N processes at once (default 1)',
    )
    parser.add_argument(
        '--cache',
        type=Path,
        metavar='DIR',
        help='with --world: keep each simulated session under DIR (keyed by the world file '
        'and seed) and reuse it on the next run',
    )


def add_threads(parser: argparse.ArgumentParser) -> None:
    """``--threads N``: torch threads, N >= 1 (`apply_threads`)."""
    parser.add_argument(
        '--threads',
        type=int,
        default=THREADS,
        metavar='N',
        help='torch threads, >= 1 (default %(default)s: the per-grasp work and the small '
        'convolutions gain nothing from more, and extra threads only spin on a busy machine)',
    )


def apply_threads(args: argparse.Namespace) -> None:
    """Set torch's thread count to ``--threads``; a CliError (exit 2) below 1."""
    if args.threads < 1:
        raise usage(f'--threads must be >= 1, got {args.threads}')
    import torch

    torch.set_num_threads(args.threads)


def parse_roi(text: str) -> Roi:
    """``x,y,w,h`` in pixels (0 sizes reach the frame's edge) as a :class:`Roi`."""
    parts = text.split(',')
    try:
        values = [int(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 4 or min(values) < 0:
        raise argparse.ArgumentTypeError(
            f'{text!r}: expected x,y,width,height in pixels, four integers >= 0'
        )
    from trendid_ros.core.roi import Roi

    return Roi(*values)


def add_roi(parser: argparse.ArgumentParser, help: str) -> None:
    """``--roi X,Y,W,H``: a region of interest, pixels (default: the whole frame)."""
    # A string default: argparse converts it only when it parses, so --help needs no numpy.
    parser.add_argument('--roi', type=parse_roi, default='0,0,0,0', metavar='X,Y,W,H', help=help)


MIN_GRASPS = 1
"""`record_inputs.ReadOptions.min_grasps`, as the options show it (test/test_cli_options.py)."""


def add_reading(parser: argparse.ArgumentParser, use: str) -> None:
    """How recorded inputs are read (`record_inputs.read_options`); ``use``: what of a lot."""
    parser.add_argument(
        '--calibration',
        type=Path,
        metavar='FILE',
        help='the cell calibration (YAML or JSON: camera mm per pixel, floor distance, gripper '
        'footprint, depth reference; docs/INTERFACE.md) of bags that record none; a bag that '
        'records one keeps its own (a volume model needs one per session)',
    )
    parser.add_argument(
        '--strict',
        action='store_true',
        help='fail on the first bag that cannot be used or bad journal record instead of '
        'skipping it',
    )
    parser.add_argument(
        '--min-grasps',
        type=int,
        default=MIN_GRASPS,
        metavar='N',
        help=f'fewest labelled grasps of a journal lot to {use} (fewer: reported and skipped; '
        'default %(default)s)',
    )
    add_roi(
        parser,
        "crop every bag image to this region, pixels, as the node's roi_* parameters do (0 "
        'sizes reach the edge); a depth/roi topic in a bag overrides it from its first message '
        "(default: the whole frame); journal images are the node's region already, uncropped",
    )
