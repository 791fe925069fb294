# mypy: disable-error-code="no-untyped-call"
"""Lone 640x480 depth images over best effort: how many arrive, with and without the profile.

One run (:func:`measure`): a subscriber process (best effort, keep last 1, as the node
subscribes) starts a publisher child (best effort, keep last 1, as a camera driver offers
sensor data) that sends N images one at a time at HZ once matched; the subscriber counts the
distinct images that arrived: ``{"sent": N, "received": M, "fraction": M/N, ...}``. Both
processes get the same environment: the shipped Fast DDS profile, or none.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from trendid_ros import rosenv

MODULE = 'trendid_ros.bench.delivery'
TOPIC = 'trendid_delivery/image'
MATCH_TIMEOUT_S = 30.0
SETTLE_S = 1.0
"""Wait after matching before the first image (discovery of all locators settles)."""


def _publish(n: int, rate_hz: float) -> int:
    import rclpy
    from sensor_msgs.msg import Image

    from trendid_ros.nodes.topics import image_qos

    rclpy.init()
    node = rclpy.create_node('trendid_delivery_publisher')
    pub = node.create_publisher(Image, TOPIC, image_qos())
    deadline = time.monotonic() + MATCH_TIMEOUT_S
    while pub.get_subscription_count() == 0:
        if time.monotonic() > deadline:
            return 3
        time.sleep(0.05)
    time.sleep(SETTLE_S)
    rng = np.random.default_rng(0)
    data = rng.integers(200, 900, size=(480, 640), dtype=np.uint16).tobytes()
    msg = Image(height=480, width=640, encoding='16UC1', is_bigendian=0, step=1280, data=data)
    start = time.monotonic()
    for i in range(n):
        time.sleep(max(0.0, start + i / rate_hz - time.monotonic()))
        msg.header.stamp.sec = i
        pub.publish(msg)
    time.sleep(1.0)
    node.destroy_node()
    rclpy.shutdown()
    return 0


def _subscribe(n: int, rate_hz: float) -> dict[str, object]:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Image

    from trendid_ros.nodes.topics import image_qos

    rclpy.init()
    node = rclpy.create_node('trendid_delivery_subscriber')
    seen: set[int] = set()
    intact = [0]

    def on_image(msg: Image) -> None:
        seen.add(int(msg.header.stamp.sec))
        intact[0] += len(msg.data) == 480 * 1280

    node.create_subscription(Image, TOPIC, on_image, image_qos())
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    cmd = [sys.executable, '-m', MODULE, '--role', 'publisher', '--images', str(n)]
    cmd += ['--rate', str(rate_hz)]
    peer = subprocess.Popen(cmd, env=dict(os.environ))
    while peer.poll() is None:
        executor.spin_once(timeout_sec=0.02)
    for _ in range(25):
        executor.spin_once(timeout_sec=0.02)
    node.destroy_node()
    rclpy.shutdown()
    return {
        'sent': n if peer.returncode == 0 else 0,
        'received': len(seen),
        'intact': intact[0],
        'fraction': len(seen) / n if peer.returncode == 0 else 0.0,
        'rate_hz': rate_hz,
        'profile': os.environ.get(rosenv.PROFILE_VARS[0], ''),
        'publisher_rc': peer.returncode,
    }


def measure(
    n: int, rate_hz: float, profile: bool, env: Mapping[str, str] | None = None
) -> dict[str, object]:
    """Run the measurement in a fresh process pair, with the shipped profile or with none."""
    child = dict(os.environ if env is None else env)
    domain = int(child['ROS_DOMAIN_ID']) if rosenv.is_isolated(child) else None
    for var in rosenv.PROFILE_VARS:
        child.pop(var, None)
    rosenv.isolate(child, domain_id=domain)  # loopback, a claimed domain, the shipped profile
    if not profile:
        for var in rosenv.PROFILE_VARS:
            child.pop(var, None)
    cmd = [sys.executable, '-m', MODULE, '--role', 'subscriber', '--images', str(n)]
    cmd += ['--rate', str(rate_hz)]
    out = subprocess.run(cmd, env=child, capture_output=True, text=True, check=False)
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith('{')]
    if out.returncode != 0 or not lines:
        raise RuntimeError(f'delivery measurement failed ({out.returncode}): {out.stderr[-2000:]}')
    result: dict[str, object] = json.loads(lines[-1])
    return result


def main(argv: list[str] | None = None) -> int:
    """``python -m trendid_ros.bench.delivery [--images N] [--rate HZ] [--out FILE]``.

    Measures with the shipped profile and with none, prints both as JSON (and writes them to
    ``--out``). ``--role`` is internal: the subscriber and publisher processes of one run.
    """
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--images', type=int, default=1000)
    parser.add_argument('--rate', type=float, default=10.0)
    parser.add_argument('--out', type=Path, help='write the report as JSON')
    parser.add_argument('--role', choices=('subscriber', 'publisher'), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.role == 'publisher':
        return _publish(args.images, args.rate)
    if args.role == 'subscriber':
        print(json.dumps(_subscribe(args.images, args.rate)), flush=True)
        return 0
    report = {
        'with_profile': measure(args.images, args.rate, profile=True),
        'without_profile': measure(args.images, args.rate, profile=False),
    }
    text = json.dumps(report, indent=2)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
