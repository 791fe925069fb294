# mypy: disable-error-code="no-untyped-call"
"""A listener on a running cell: one record per grasp, from the topics alone.

Grasp j joins the j-th ``grasp/weight_prediction``, ``grasp/insertion_depth``,
``grasp/executed_depth`` and ``scale/weight`` (a cell where every image gets one decision and
every decision one weight, as the demo's and the tests' are), and reads the prediction at
the executed depth off the K candidates (linear interpolation). Used by ``trendid demo`` and
the closed-loop tests; it never publishes.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from rclpy.node import Node
from std_msgs.msg import Float64, Float64MultiArray

from trendid_ros.nodes import ros_messages, topics
from trendid_ros.nodes.bag_replayer import interpolate_prediction


@dataclass(frozen=True)
class CycleRecord:
    """One grasp of the cell as seen on its topics."""

    chosen_mm: float
    """Depth the node chose, mm (NaN: no decision seen)."""
    executed_mm: float
    """Depth the robot reported (the chosen one if it reported none), mm."""
    mean_g: float
    """Predicted mean at the executed depth, g."""
    std_g: float
    """Predicted std at the executed depth, g."""
    weight_g: float
    """Weighed result, g."""
    trend: tuple[float, ...]
    """Latest ``trend/state`` before the weight (z then z_dot; empty if none yet)."""


class CellMonitor(Node):
    """Collects :class:`CycleRecord` s (module docstring); thread-safe reads.

    Messages of one cycle come from different writers (the node, the robot, the scale), which
    DDS does not order among themselves, so the j-th record joins the j-th message of each
    topic, emitted once all have arrived.
    """

    def __init__(
        self,
        on_cycle: Callable[[CycleRecord], None] | None = None,
        executed: bool = True,
        **kw: Any,
    ) -> None:
        """``executed``: the cell publishes ``grasp/executed_depth`` (wait for it)."""
        super().__init__('trendid_monitor', **kw)
        self._on_cycle = on_cycle
        self._executed = executed
        self._lock = threading.Lock()
        self._rows: list[np.ndarray] = []
        self._chosen: list[float] = []
        self._exec: list[float] = []
        self._weights: list[float] = []
        self._trend: tuple[float, ...] = ()
        self._trend_at: list[tuple[float, ...]] = []
        self.records: list[CycleRecord] = []
        """Every grasp so far."""
        self._subs = [
            self.create_subscription(msg_type, topic, self._appender(target), qos)
            for msg_type, topic, qos, target in (
                (Float64MultiArray, topics.PREDICTION, topics.EVENT_LISTENER_QOS, self._rows),
                (Float64, topics.INSERTION_DEPTH, topics.EVENT_LISTENER_QOS, self._chosen),
                (Float64, topics.EXECUTED_DEPTH, topics.EVENT_LISTENER_QOS, self._exec),
                (Float64, topics.WEIGHT, topics.EVENT_LISTENER_QOS, self._weights),
            )
        ]
        self.create_subscription(
            Float64MultiArray, topics.TREND, self._on_trend, topics.TREND_LISTENER_QOS
        )

    def _appender(self, target: list[Any]) -> Callable[[Any], None]:
        def on_msg(msg: Any) -> None:
            if isinstance(msg, Float64MultiArray):
                value: Any = ros_messages.prediction_from_msg(msg)
            else:
                value = float(msg.data)
            with self._lock:
                target.append(value)
                if target is self._weights:
                    self._trend_at.append(self._trend)
            self._emit()

        return on_msg

    def _on_trend(self, msg: Float64MultiArray) -> None:
        with self._lock:
            self._trend = tuple(ros_messages.trend_from_msg(msg).ravel())

    def _emit(self) -> None:
        out = []
        with self._lock:
            while True:
                j = len(self.records)
                have = min(len(self._rows), len(self._chosen), len(self._weights))
                if j >= have or (self._executed and j >= len(self._exec)):
                    break
                depth = self._exec[j] if j < len(self._exec) else self._chosen[j]
                mean, std = interpolate_prediction(self._rows[j], depth)
                rec = CycleRecord(
                    self._chosen[j], depth, mean, std, self._weights[j], self._trend_at[j]
                )
                self.records.append(rec)
                out.append(rec)
        if self._on_cycle is not None:
            for rec in out:
                self._on_cycle(rec)

    def hears_node(self) -> bool:
        """True once the node's decision topics are matched (no decision can be missed)."""
        return all(sub.get_publisher_count() > 0 for sub in self._subs[:2])

    def count(self) -> int:
        """Grasps recorded so far."""
        with self._lock:
            return len(self.records)
