"""Options naming a cell's own bag topics (`trendid train --bags`, `trendid replay`)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from trendid_ros.bagio import TopicConfig

DEFAULTS = {
    'image': '/depth/image_raw',
    'executed_depth': '/grasp/executed_depth',
    'weight': '/scale/weight',
    'scale_msg_type': 'float64',
    'roi': '/depth/roi',
}
"""`TopicConfig`'s defaults, as the options show them (test/test_cli_options.py checks)."""


def configure(parser: argparse.ArgumentParser) -> None:
    """The topic options: image, executed depth, weight, scale type, region of interest."""
    group = parser.add_argument_group(
        'bag topics', 'names and types as the bags were recorded (a cell may use its own)'
    )
    group.add_argument(
        '--image-topic',
        default=DEFAULTS['image'],
        metavar='TOPIC',
        help='depth images, sensor_msgs/msg/Image (default %(default)s)',
    )
    group.add_argument(
        '--executed-depth-topic',
        default=DEFAULTS['executed_depth'],
        metavar='TOPIC',
        help='executed insertion depth, std_msgs/msg/Float64 mm (default %(default)s)',
    )
    group.add_argument(
        '--weight-topic',
        default=DEFAULTS['weight'],
        metavar='TOPIC',
        help='the scale: a weight per grasp, or a stream (--scale-mode) (default %(default)s)',
    )
    group.add_argument(
        '--scale-type',
        choices=('float64', 'wrench'),
        default=DEFAULTS['scale_msg_type'],
        help='weight message: float64 (std_msgs/msg/Float64, grams) or wrench '
        '(geometry_msgs/msg/WrenchStamped, force.z in N) (default %(default)s)',
    )
    group.add_argument(
        '--roi-topic',
        default=DEFAULTS['roi'],
        metavar='TOPIC',
        help='optional region of interest of the images, sensor_msgs/msg/RegionOfInterest '
        '(default %(default)s)',
    )


def topic_config(args: argparse.Namespace) -> TopicConfig:
    """The :class:`TopicConfig` the options name."""
    from trendid_ros.bagio import TopicConfig

    return TopicConfig(
        image=args.image_topic,
        executed_depth=args.executed_depth_topic,
        weight=args.weight_topic,
        scale_msg_type=args.scale_type,
        roi=args.roi_topic,
    )
