"""A first real round trip over DDS on loopback: a big depth image and a weight arrive intact."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.ros

PEER = Path(__file__).parent / 'peers' / 'dds_publisher.py'


def test_environment_is_isolated() -> None:
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert 1 <= int(os.environ['ROS_DOMAIN_ID']) <= 101


@pytest.mark.parametrize('qos', ['sensor', 'reliable'])
def test_image_and_weight_cross_processes_intact(qos: str) -> None:
    import rclpy
    from rclpy.qos import QoSProfile, qos_profile_sensor_data
    from sensor_msgs.msg import Image
    from std_msgs.msg import Float64

    sys.path.insert(0, str(PEER.parent))
    from dds_publisher import pattern

    context = rclpy.Context()
    rclpy.init(context=context)
    images: list[Image] = []
    weights: list[float] = []
    try:
        node = rclpy.create_node('dds_subscriber', context=context)
        image_qos = qos_profile_sensor_data if qos == 'sensor' else QoSProfile(depth=10)
        node.create_subscription(Image, 'depth/image_raw', images.append, image_qos)
        node.create_subscription(Float64, 'scale/weight', lambda m: weights.append(m.data), 10)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        peer = subprocess.Popen([sys.executable, str(PEER), qos], env=dict(os.environ))
        deadline = time.monotonic() + 40
        while peer.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        for _ in range(20):
            executor.spin_once(timeout_sec=0.05)
        assert peer.wait(timeout=10) == 0
    finally:
        rclpy.shutdown(context=context)

    assert images, 'no 640x480 image arrived'
    expected = pattern()
    for msg in images:
        assert (msg.height, msg.width, msg.encoding, msg.step) == (480, 640, '16UC1', 1280)
        got = np.frombuffer(bytes(msg.data), dtype=np.uint16).reshape(480, 640)
        np.testing.assert_array_equal(got, expected)
    if qos == 'reliable':
        assert len(images) == 20
        assert weights == [12.345678901234567 + i for i in range(20)]
    else:
        assert weights


def test_a_shell_domain_is_not_trusted_but_a_claimed_one_is() -> None:
    from trendid_ros import rosenv
    from trendid_ros.nodes.process import child_env

    assert rosenv.is_isolated()  # conftest claimed this process's domain
    assert child_env()['ROS_DOMAIN_ID'] == os.environ['ROS_DOMAIN_ID']
    shell = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_DOMAIN_ID': '0'}
    assert not rosenv.is_isolated(shell)
    claimed = rosenv.isolate(dict(shell))
    assert rosenv.is_isolated(claimed) and claimed['ROS_DOMAIN_ID'] != '0'
