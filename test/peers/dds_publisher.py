"""A peer process: publishes a 640x480 16UC1 image and a Float64 once a subscriber matches."""

from __future__ import annotations

import sys
import time

import numpy as np
import rclpy
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import Image
from std_msgs.msg import Float64


def pattern() -> np.ndarray:
    """The image both sides agree on: every pixel distinct modulo 2**16."""
    return (
        (np.arange(480 * 640, dtype=np.uint32) * 7919 % 65536).astype(np.uint16).reshape(480, 640)
    )


def main() -> int:
    best_effort = sys.argv[1] == 'sensor'
    rclpy.init()
    node = rclpy.create_node('dds_publisher')
    image_qos = qos_profile_sensor_data if best_effort else QoSProfile(depth=10)
    image_pub = node.create_publisher(Image, 'depth/image_raw', image_qos)
    weight_pub = node.create_publisher(Float64, 'scale/weight', QoSProfile(depth=10))
    deadline = time.monotonic() + 30
    while image_pub.get_subscription_count() == 0 or weight_pub.get_subscription_count() == 0:
        if time.monotonic() > deadline:
            return 3
        rclpy.spin_once(node, timeout_sec=0.05)
    img = pattern()
    msg = Image(
        height=480, width=640, encoding='16UC1', is_bigendian=0, step=1280, data=img.tobytes()
    )
    msg.header.frame_id = 'depth_camera'
    for i in range(20):
        msg.header.stamp.sec = i
        image_pub.publish(msg)
        weight_pub.publish(Float64(data=12.345678901234567 + i))
        rclpy.spin_once(node, timeout_sec=0.1)
    time.sleep(1.0)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
