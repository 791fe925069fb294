"""Options of a cell's scale form (`trendid train`, `validate`, `replay`); light to import."""

from __future__ import annotations

import argparse

from trendid_ros.core.scale import SCALE_MODES, SettleConfig

_SETTLE = SettleConfig()


def configure(parser: argparse.ArgumentParser) -> None:
    """``--scale-mode`` and the settle rule of a stream (the node's ``scale_*`` parameters)."""
    group = parser.add_argument_group(
        'scale', 'how the scale publishes (the node parameters of the same names)'
    )
    group.add_argument(
        '--scale-mode',
        choices=SCALE_MODES,
        default='per_grasp',
        help='per_grasp: one message per grasp, its weight; stream: a load cell publishing '
        'its reading continuously, each grasp the settled step (default %(default)s)',
    )
    group.add_argument(
        '--settle-tolerance',
        type=float,
        default=_SETTLE.tolerance_g,
        metavar='G',
        help='stream: band (max - min, g) the filtered reading stays in to be settled '
        '(default %(default)s)',
    )
    group.add_argument(
        '--settle-time',
        type=float,
        default=_SETTLE.settle_s,
        metavar='S',
        help='stream: how long it stays in the band, s (default %(default)s)',
    )
    group.add_argument(
        '--min-step',
        type=float,
        default=_SETTLE.min_step_g,
        metavar='G',
        help='stream: smallest settled step that is a grasp, g (default %(default)s)',
    )


def settle_config(args: argparse.Namespace) -> SettleConfig:
    """The settle rule the options give (SettleConfigError if out of range)."""
    return SettleConfig(
        tolerance_g=args.settle_tolerance, settle_s=args.settle_time, min_step_g=args.min_step
    )
