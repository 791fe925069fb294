# mypy: disable-error-code="no-untyped-call"
"""A stand-in for a stock depth camera driver: plain rclpy, no project code.

``python stock_camera.py --qos sensor|reliable --frames N --rate HZ [--topic T]`` publishes
``sensor_msgs/Image`` 640 x 480 16UC1 (614 kB) as a camera driver does: the QoS a driver
offers (``sensor``: rclpy's ``qos_profile_sensor_data``, best effort keep last 5;
``reliable``: the default profile, reliable keep last 10), stamps from the wall clock, and
whatever Fast DDS settings its environment gives it (this file reads none and imports nothing
of trendid_ros, so the process runs exactly the environment it is started with). Once a
subscription matches (at most ``--match-timeout`` s; exit 3 without one) and ``SETTLE_S``
later, it sends N frames at HZ, then prints ``{"sent": N, "match_s": ...}`` as one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import rclpy
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from rclpy.utilities import try_shutdown
from sensor_msgs.msg import Image

SETTLE_S = 1.0
"""Wait after matching before the first frame (discovery of all locators settles), s."""
LINGER_S = 1.0
"""Stay up after the last frame (a reliable writer answers the last repairs), s."""


def frame() -> Image:
    """One 640 x 480 16UC1 depth frame, mm (random 200..900, seed 0)."""
    rng = np.random.default_rng(0)
    data = rng.integers(200, 900, size=(480, 640), dtype=np.uint16).tobytes()
    msg = Image(height=480, width=640, encoding='16UC1', is_bigendian=0, step=1280, data=data)
    msg.header.frame_id = 'depth_camera'
    return msg


def main(argv: list[str] | None = None) -> int:
    """Publish the frames (module docstring); 0, or 3 when no subscription matched."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--qos', choices=('sensor', 'reliable'), required=True)
    parser.add_argument('--frames', type=int, required=True)
    parser.add_argument('--rate', type=float, required=True)
    parser.add_argument('--topic', default='depth/image_raw')
    parser.add_argument('--match-timeout', type=float, default=30.0)
    args = parser.parse_args(argv)
    rclpy.init()
    try:
        node = rclpy.create_node('stock_depth_camera')
        qos = qos_profile_sensor_data if args.qos == 'sensor' else QoSProfile(depth=10)
        pub = node.create_publisher(Image, args.topic, qos)
        start = time.monotonic()
        while pub.get_subscription_count() == 0:
            if time.monotonic() - start > args.match_timeout:
                print(json.dumps({'sent': 0, 'match_s': None}), flush=True)
                return 3
            time.sleep(0.05)
        match_s = time.monotonic() - start
        time.sleep(SETTLE_S)
        msg = frame()
        t0 = time.monotonic()
        for i in range(args.frames):
            time.sleep(max(0.0, t0 + i / args.rate - time.monotonic()))
            now = time.time_ns()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now, 10**9)
            pub.publish(msg)
        send_s = time.monotonic() - t0
        time.sleep(LINGER_S)
        node.destroy_node()
    finally:
        try_shutdown()
    print(json.dumps({'sent': args.frames, 'match_s': match_s, 'send_s': send_s}), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
