"""The QoS profiles publishers offer on a topic, as rosbag2 records them in a bag.

rosbag2 stores, per topic, the ``offered_qos_profiles`` of every publisher it saw; an
infinite duration is ``sec: 9223372036, nsec: 854775807`` (RMW_DURATION_INFINITE in ns).
"""

from __future__ import annotations

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)


def _time(d: Duration) -> QosTime:
    ns = d.nanoseconds
    return QosTime(ns // 10**9, ns % 10**9)


def bag_qos(q: QoSProfile) -> Qos:
    """One rclpy profile as rosbags' :class:`Qos` (the enums share rmw's values)."""
    return Qos(
        QosHistory(int(q.history)),
        int(q.depth),
        QosReliability(int(q.reliability)),
        QosDurability(int(q.durability)),
        _time(q.deadline),
        _time(q.lifespan),
        QosLiveliness(int(q.liveliness)),
        _time(q.liveliness_lease_duration),
        bool(q.avoid_ros_namespace_conventions),
    )


def offered_qos(node: Node, topic: str) -> list[Qos]:
    """The profiles the publishers of ``topic`` (a resolved name) offer, as the graph has them."""
    return [bag_qos(info.qos_profile) for info in node.get_publishers_info_by_topic(topic)]
