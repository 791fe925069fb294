"""A stock camera process with the documented Fast DDS settings gets its frames to the node.

One row of the benchmark (``python -m trendid_ros.bench.delivery``: 20 s per row, figures in
docs/BENCHMARKS.md), fewer frames: a real ``grasp_weight_node`` with its default image QoS and
the Fast DDS its ``LOCALHOST`` environment gives it, and ``bench/stock_camera.py`` (plain
rclpy, no project code) with nothing but the isolation and the large-images profile
INTERFACE.md documents for the camera side, sending 100 frames of 640 x 480 16UC1 at 10 Hz.
The floor leaves room for a loaded 2-core machine, where the node may not take a frame within
the 100 ms before the next replaces it (keep last 1); a stock camera got 15 to 66 of 200 here.
"""

from __future__ import annotations

import os

import pytest
from node_harness import tiny_model

from trendid_ros import rosenv
from trendid_ros.bench.delivery import Row, camera_env, measure
from trendid_ros.nodes.params import NodeParams

pytestmark = [pytest.mark.ros, pytest.mark.slow]

SECONDS = 10.0
RATE_HZ = 10.0
MIN_FRACTION = 0.9
"""The benchmark's target is >= 99 % over 200 and 600 frames; this is the test's floor."""


def test_a_stock_camera_with_the_documented_profile_reaches_the_node() -> None:
    row = Row(
        'LOCALHOST',
        'large_images_profile',
        'sensor',
        NodeParams().image_reliability,
        'environment',
        RATE_HZ,
    )
    env = camera_env(row, int(os.environ['ROS_DOMAIN_ID']), os.environ)
    assert env[rosenv.PROFILE_VARS[0]] == str(rosenv.LARGE_IMAGES_PROFILE)
    assert rosenv.PROFILE_VARS[1] not in env and rosenv.BUILTIN_TRANSPORTS not in env
    assert not [k for k in env if k.startswith('TRENDID')], 'the camera gets no project variable'
    [result] = measure(tiny_model(), [row], SECONDS)
    print('stock camera with the large-images profile -> node:', result)
    assert result['matched'] and result['sent'] == round(SECONDS * RATE_HZ)
    assert result['decisions'] == result['received'], 'every frame received is answered'
    assert float(result['fraction']) >= MIN_FRACTION
