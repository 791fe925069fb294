# mypy: disable-error-code="no-untyped-call"
"""Topic and service names and QoS of the grasp cycle (INTERFACE.md), shared by every node.

Names are relative, so a cell remaps or namespaces them; ``/diagnostics`` is absolute.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from rclpy.duration import Duration
from rclpy.publisher import Publisher
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

IMAGE = 'depth/image_raw'
"""In: ``sensor_msgs/msg/Image`` depth image (16UC1 mm or 32FC1 m)."""
CAMERA_INFO = 'depth/camera_info'
"""In: ``sensor_msgs/msg/CameraInfo`` of ``depth/image_raw``: the camera's scale."""
ROI = 'depth/roi'
"""In: ``sensor_msgs/msg/RegionOfInterest`` of ``depth/image_raw`` (overrides ``roi_*``)."""
WEIGHT = 'scale/weight'
"""In: ``std_msgs/msg/Float64`` grams, or ``geometry_msgs/msg/WrenchStamped``."""
EXECUTED_DEPTH = 'grasp/executed_depth'
"""In: ``std_msgs/msg/Float64`` insertion depth the robot used, mm."""
INSERTION_DEPTH = 'grasp/insertion_depth'
"""Out: ``std_msgs/msg/Float64`` chosen insertion depth, mm."""
PREDICTION = 'grasp/weight_prediction'
"""Out: ``std_msgs/msg/Float64MultiArray`` K x 3 (depth_mm, mean_g, std_g)."""
GRASP_PREDICTION = 'grasp/prediction'
"""Out: ``trendid_interfaces/msg/GraspPrediction``, header = the image's, SI units."""
PACK = 'grasp/pack'
"""Out: ``trendid_interfaces/msg/PackStatus``: each decision's pack, and each pack done."""
TREND = 'trend/state'
"""Out: ``std_msgs/msg/Float64MultiArray`` 2 x d (z, z_dot)."""
TREND_STAMPED = 'trend/stamped'
"""Out: ``trendid_interfaces/msg/TrendState``: the same state, stamped, with its covariance."""
LOT_CHANGE = 'trend/lot_change'
"""Out: ``trendid_interfaces/msg/LotChange``: a new material lot (detected or announced)."""
LOT_START = 'lot/start'
"""In: ``trendid_interfaces/msg/LotStart``: an announced lot change with its material and batch."""
DIAGNOSTICS = '/diagnostics'
"""Out: ``diagnostic_msgs/msg/DiagnosticArray``."""
RESET_TREND = '~/reset_trend'
"""Service ``std_srvs/srv/Trigger``: forget the Trend state, keep the journal."""
NODE_NAME = 'grasp_weight_predictor'
"""Node name of ``grasp_weight_node``."""
RESET_TREND_SERVICE = f'/{NODE_NAME}/reset_trend'
"""Full name of the reset service of a node in the root namespace."""


def _qos(depth: int, reliable: bool = True, transient_local: bool = False) -> QoSProfile:
    """Keep last ``depth``; reliable or best effort; transient local or volatile."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL
        if transient_local
        else DurabilityPolicy.VOLATILE,
    )


def image_qos(reliable: bool = False) -> QoSProfile:
    """Sensor data: keep last 1, best effort (reliable when asked)."""
    return _qos(1, reliable)


EVENT_QOS = _qos(10)
"""Weights, depths, predictions: reliable, keep last 10."""

TREND_QOS = _qos(1, transient_local=True)
"""Trend state: reliable, keep last 1, transient local (a late joiner gets the latest)."""

TREND_LISTENER_QOS = _qos(100, transient_local=True)
"""How this project's listeners take ``trend/state`` (matches TREND_QOS): a reader's history
deeper than one, so updates that arrive together on a busy machine are each counted."""

EVENT_LISTENER_QOS = _qos(100)
"""How this project's listeners (monitor, demo, tests) take the node's event topics (matches
EVENT_QOS): a reader's history deeper than the writer's 10, so a burst that a starved
listener takes late is still seen whole."""

LOT_QOS = _qos(10, transient_local=True)
"""Lot changes: reliable, keep last 10, transient local: a late joiner (a dashboard, a fleet
sync) gets this process's last 10 changes; a volatile reader matches too. The durable record
is the journal (a restarted node does not publish the changes of its previous life again)."""

SCALE_STREAM_QOS = _qos(1000)
"""A load cell's stream on ``scale/weight`` (scale_mode ``stream``): reliable, keep last 1000
(a second at 1000 Hz), for its publishers (sim_cell, replay) and the node's subscription, so a
busy moment drops no sample; it matches EVENT_QOS either way."""

DIAGNOSTICS_QOS = QoSProfile(depth=10)
"""Default QoS: reliable, keep last 10, volatile."""

PUBLISHER_IMAGE_QOS = image_qos(reliable=True)
"""What image sources here (sim_cell, replay) offer: reliable keep last 1 matches both a
best-effort and a reliable subscriber."""


ORDERED_EVENT_QOS = _qos(1)
"""What a tool here (replay, sim_cell) publishes an input with that must reach the node before
the input that follows it on another topic (an executed depth before its weight, a region of
interest before its image): reliable, keep last 1, with which the node's reader acknowledged
each write within 5-7 ms here (keep last 10: often only at Fast DDS's periodic heartbeat, up
to 3 s); `publish_in_order` waits for that. DDS
orders samples per writer, not across topics (seen on a loaded machine: a weight taken before
the executed depth sent just ahead of it). Matches the node's EVENT_QOS subscriptions."""


def publish_in_order(
    pub: Publisher, msg: Any, timeout_s: float, gone: Callable[[], bool] = lambda: False
) -> bool:
    """Publish ``msg`` and wait until every reliable reader has it (`ORDERED_EVENT_QOS`).

    False after ``timeout_s``, or as soon as ``gone()`` says the reader went away.
    """
    pub.publish(msg)
    deadline = time.monotonic() + timeout_s
    while not pub.wait_for_all_acked(Duration(seconds=min(0.1, timeout_s))):
        if gone() or time.monotonic() >= deadline:
            return False
    return True


def scale_qos(scale_mode: str) -> QoSProfile:
    """QoS of the ``scale/weight`` subscription: `SCALE_STREAM_QOS` for a stream, else events."""
    return SCALE_STREAM_QOS if scale_mode == 'stream' else EVENT_QOS
