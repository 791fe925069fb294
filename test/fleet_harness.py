"""Shared by the fleet tests: namespaced cells in a real fleet_host process, and a client.

The client is an rclpy node in the test process (own Context, spun on a thread) that plays
every cell's side of the grasp cycle on ``/cellK/...`` and keeps each cell's newest
``/diagnostics`` values (by the status' hardware id, the node's fully qualified name).
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from node_harness import WAIT_S, tiny_model, wait_until
from rclpy.node import Node
from sensor_msgs.msg import Image
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import Trigger
from trendid_interfaces.msg import LotStart

from trendid_ros.nodes import process, ros_messages, topics
from trendid_ros.nodes.spinner import background_spinner


def start_host(
    log_dir: Path, cells: list[str], extra: list[str] | None = None, model: Path | None = None
) -> process.RosProcess:
    """``python -m trendid_ros.nodes.fleet_host --ros-args -p cells:=[...] ...``."""
    cmd = [
        sys.executable,
        '-m',
        'trendid_ros.nodes.fleet_host',
        '--ros-args',
        '-p',
        f'model_path:={model or tiny_model()}',
        '-p',
        f'cells:=[{",".join(cells)}]',
        *(extra or []),
    ]
    return process.RosProcess(cmd, log_dir / f'fleet_host_{time.monotonic_ns()}.log')


class FleetClient(Node):
    """Each cell's image, executed depth and weight publishers; its answers and status."""

    def __init__(self, context: rclpy.Context, cells: list[str]) -> None:
        super().__init__('test_fleet_client', context=context)
        self._lock = threading.Lock()
        self.cells = cells
        self.depths: dict[str, list[float]] = {c: [] for c in cells}
        self.trends: dict[str, list[np.ndarray]] = {c: [] for c in cells}
        self.diag: dict[str, dict[str, str]] = {}
        self.pub_image = {
            c: self.create_publisher(Image, f'/{c}/{topics.IMAGE}', topics.PUBLISHER_IMAGE_QOS)
            for c in cells
        }
        self.pub_exec = {
            c: self.create_publisher(
                Float64, f'/{c}/{topics.EXECUTED_DEPTH}', topics.ORDERED_EVENT_QOS
            )
            for c in cells
        }
        self.pub_weight = {
            c: self.create_publisher(Float64, f'/{c}/{topics.WEIGHT}', topics.EVENT_QOS)
            for c in cells
        }
        self.pub_lot_start = {
            c: self.create_publisher(LotStart, f'/{c}/{topics.LOT_START}', topics.EVENT_QOS)
            for c in cells
        }
        for c in cells:
            self.create_subscription(
                Float64,
                f'/{c}/{topics.INSERTION_DEPTH}',
                lambda m, c=c: self._add(self.depths[c], m.data),
                topics.EVENT_LISTENER_QOS,
            )
            self.create_subscription(
                Float64MultiArray,
                f'/{c}/{topics.TREND}',
                lambda m, c=c: self._add(self.trends[c], ros_messages.trend_from_msg(m)),
                topics.TREND_LISTENER_QOS,
            )
        self.create_subscription(
            DiagnosticArray, topics.DIAGNOSTICS, self._on_diag, topics.DIAGNOSTICS_QOS
        )

    def _add(self, target: list, value: object) -> None:
        with self._lock:
            target.append(value)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        with self._lock:
            for s in msg.status:
                self.diag[s.hardware_id] = {kv.key: kv.value for kv in s.values}

    def counter(self, cell: str, key: str) -> int:
        return int(self.status(cell, key) or '-1')

    def status(self, cell: str, key: str) -> str:
        """The newest ``/diagnostics`` value of ``key`` for ``cell`` ('' before any)."""
        with self._lock:
            return self.diag.get(f'/{cell}/{topics.NODE_NAME}', {}).get(key, '')

    def wait_ready(self, timeout_s: float = WAIT_S) -> None:
        wait_until(
            lambda: all(
                self.pub_image[c].get_subscription_count() > 0
                and self.pub_weight[c].get_subscription_count() > 0
                and self.counter(c, 'decisions') >= 0
                and len(self.trends[c]) > 0
                for c in self.cells
            ),
            timeout_s,
            'every cell to come up',
        )

    def decide(self, cell: str, image_mm: np.ndarray, t_s: float) -> float:
        """Publish the image to ``cell`` (again if lost) until it answers; the depth."""
        msg = ros_messages.mm_to_image(image_mm, '16UC1')
        msg.header.stamp = ros_messages.s_to_stamp(t_s)
        for _ in range(3):
            with self._lock:
                n = len(self.depths[cell])
            self.pub_image[cell].publish(msg)
            try:
                wait_until(lambda n=n: len(self.depths[cell]) > n, 10.0, f'decision of {cell}')
            except AssertionError:
                continue
            with self._lock:
                return self.depths[cell][-1]
        raise AssertionError(f'{cell}: no decision after 3 tries')

    def reset(self, cell: str) -> Trigger.Response:
        """Call ``/cell/grasp_weight_predictor/reset_trend`` (an announced lot change)."""
        client = self.create_client(Trigger, f'/{cell}/{topics.NODE_NAME}/reset_trend')
        assert client.wait_for_service(timeout_sec=WAIT_S), f'{cell}: no reset service'
        done = threading.Event()
        future = client.call_async(Trigger.Request())
        future.add_done_callback(lambda _: done.set())
        assert done.wait(WAIT_S), f'{cell}: reset did not answer'
        return future.result()

    def lot_start(self, cell: str, batch: str) -> None:
        """Announce a lot with ``batch`` on ``/cell/lot/start`` (once the cell listens)."""
        pub = self.pub_lot_start[cell]
        wait_until(lambda: pub.get_subscription_count() > 0, WAIT_S, f'{cell} lot/start')
        pub.publish(LotStart(batch=batch))

    def grasp(self, cell: str, depth_mm: float, grams: float) -> None:
        assert topics.publish_in_order(self.pub_exec[cell], Float64(data=depth_mm), WAIT_S)
        self.pub_weight[cell].publish(Float64(data=grams))


@contextmanager
def fleet_client(cells: list[str]) -> Iterator[FleetClient]:
    """A spinning :class:`FleetClient` in its own rclpy Context."""
    with background_spinner() as spinner:
        client = FleetClient(spinner.context, cells)
        spinner.add(client)
        spinner.start()
        yield client
