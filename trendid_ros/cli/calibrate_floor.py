"""`trendid calibrate-floor`: the tray floor's distance from the camera, from empty-tray frames.

Record the empty tray for a few seconds (`ros2 bag record -s mcap /camera/depth/image_rect_raw`),
then ``trendid calibrate-floor BAG --image-topic TOPIC --roi X,Y,W,H`` prints ``floor_mm`` and
with ``--out FILE`` writes it into that calibration file (its other fields kept).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from trendid_ros.cli import options
from trendid_ros.cli.errors import failed

HELP = "measure the tray floor's distance from the camera on a bag of empty-tray frames"


def configure(parser: argparse.ArgumentParser) -> None:
    """Register the arguments of `trendid calibrate-floor`."""
    parser.add_argument('bag', type=Path, help='a bag of depth frames of the empty tray')
    parser.add_argument(
        '--image-topic',
        default='/depth/image_raw',
        metavar='TOPIC',
        help='depth images, sensor_msgs/msg/Image (default %(default)s)',
    )
    options.add_roi(parser, "the node's region of interest, pixels (default: the whole frame)")
    options.add_out(
        parser,
        'write floor_mm into this calibration file (YAML; created, or its other fields kept)',
        required=False,
    )


def run(args: argparse.Namespace) -> int:
    """Run `trendid calibrate-floor`."""
    from trendid_ros.bagio import BagError
    from trendid_ros.bagio.reader import read_images
    from trendid_ros.cli.calibration_file import load_calibration
    from trendid_ros.core.calibration import CalibrationError, CellCalibration, floor_distance

    with failed(BagError, CalibrationError, OSError):
        est = floor_distance(read_images(args.bag, args.image_topic, args.roi))
        print(
            f'floor_mm: {est.floor_mm:.1f}  (median of {est.frames} frames; per-frame medians '
            f'spread {est.spread_mm:.1f} mm interquartile)'
        )
        if args.out is not None:
            cal = load_calibration(args.out) if args.out.exists() else CellCalibration()
            cal = replace(cal, floor_mm=round(est.floor_mm, 1))
            args.out.write_text(''.join(f'{k}: {v!r}\n' for k, v in cal.to_dict().items()))
            print(f'wrote {args.out}')
    return 0
