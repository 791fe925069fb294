"""A depth camera at full rate: 640x480 16UC1 images on depth/image_raw on a fixed schedule.

Usage: ``reliability_load_peer.py RATE_HZ SECONDS OUT_JSON``. Once the node's subscription
matches, the peer fixes t0 (time.monotonic, printed as ``T0 <value>``) and sends frame k at
t0 + k / RATE_HZ, stamped with the wall-clock time of sending. Frames 0.3-0.7 s into every
second (away from the grasps the test makes at whole seconds) are, every
third frame, one of two probes (flat images at 65535 mm and 10000 mm: absurd input); every
other frame is one of eight real depth images (a new one each second, as the scene changes
after a grasp). Every frame's stamp is distinct, so the test tells which frame a decision
answered by the stamp of its ``grasp/prediction``. It writes
``{"t0": ..., "rate_hz": ..., "frames": [[k, kind, t_send, sec, nanosec], ...]}``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from sensor_msgs.msg import Image

from trendid_ros.bagio.reader import read_session
from trendid_ros.nodes import ros_messages, topics

BAG = Path(__file__).resolve().parents[2] / 'bags' / 'f3_chili_2026-03-03'
PROBES = {'A': 65535.0, 'B': 10000.0}
"""Flat probe images, mm."""


def kind_of(k: int, rate_hz: int) -> str:
    """'A', 'B' or 'normal' for frame k (module docstring)."""
    phase = k % rate_hz
    lo, hi = round(0.3 * rate_hz), round(0.7 * rate_hz)
    if lo <= phase < hi and k % 3 == 0:
        return 'A' if (k // 3) % 2 == 0 else 'B'
    return 'normal'


def frames() -> dict[str, Image]:
    """Prebuilt messages: the probes and eight real images upscaled to 640 x 480."""
    session = read_session(BAG).session
    out: dict[str, Image] = {}
    for i in range(8):
        small = session.images_mm[i]
        ys = np.arange(480) * small.shape[0] // 480
        xs = np.arange(640) * small.shape[1] // 640
        out[f'normal{i}'] = ros_messages.mm_to_image(small[ys][:, xs])
    for name, mm in PROBES.items():
        out[name] = ros_messages.mm_to_image(np.full((480, 640), mm, np.float32))
    return out


def main() -> int:
    rate, seconds, out = int(sys.argv[1]), float(sys.argv[2]), Path(sys.argv[3])
    msgs = frames()
    rclpy.init()
    node = rclpy.create_node('reliability_load_peer')
    pub = node.create_publisher(Image, topics.IMAGE, topics.PUBLISHER_IMAGE_QOS)
    deadline = time.monotonic() + 30
    while pub.get_subscription_count() == 0:
        if time.monotonic() > deadline:
            return 3
        time.sleep(0.02)
    t0 = time.monotonic() + 0.5
    print(f'T0 {t0!r}', flush=True)
    sent = []
    for k in range(int(seconds * rate)):
        time.sleep(max(0.0, t0 + k / rate - time.monotonic()))
        kind = kind_of(k, rate)
        msg = msgs[kind if kind != 'normal' else f'normal{(k // rate) % 8}']
        msg.header.stamp = ros_messages.s_to_stamp(time.time())
        t_send = time.monotonic()
        pub.publish(msg)
        sent.append([k, kind, t_send, msg.header.stamp.sec, msg.header.stamp.nanosec])
    out.write_text(json.dumps({'t0': t0, 'rate_hz': rate, 'frames': sent}))
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
