# mypy: disable-error-code="no-untyped-call"
"""What a configured ``grasp_weight_node`` publishes: decisions, the Trend, lot changes, status.

:class:`NodeOutputs` is made at configure and destroyed at cleanup (``owned``): the lifecycle
publishers of ``grasp/prediction``, ``grasp/weight_prediction``, ``grasp/insertion_depth``,
``grasp/pack``, ``trend/state``, ``trend/stamped`` and ``trend/lot_change`` (enabled while
active), and
``/diagnostics`` (published in every configured state). A lot change published while inactive
(one the journal refit detected at configure) is sent on activation.
"""

from __future__ import annotations

from contextlib import ExitStack
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.lifecycle import LifecycleNode
from std_msgs.msg import Float64, Float64MultiArray, Header
from trendid_interfaces.msg import GraspPrediction, LotChange, PackStatus, TrendState

from trendid_ros.core.packs import PackDone
from trendid_ros.nodes import ros_messages, topics
from trendid_ros.nodes.diagnostics import NodeStats, Rejections, since, status_array
from trendid_ros.nodes.engine import Decision, LotChanged, TrendWorker
from trendid_ros.nodes.params import NodeParams, pack_config


class NodeOutputs:
    """The publishers of one configured node (module docstring)."""

    def __init__(self, node: LifecycleNode, owned: ExitStack) -> None:
        """Publishers of ``node``, destroyed when ``owned`` closes."""
        self._node = node

        def pub(msg_type: Any, topic: str, qos: Any) -> Any:
            p = node.create_lifecycle_publisher(msg_type, topic, qos)
            owned.callback(node.destroy_lifecycle_publisher, p)
            return p

        event, trend = topics.EVENT_QOS, topics.TREND_QOS
        self._grasp = pub(GraspPrediction, topics.GRASP_PREDICTION, event)
        self._rows = pub(Float64MultiArray, topics.PREDICTION, event)
        self._depth = pub(Float64, topics.INSERTION_DEPTH, event)
        self._pack = pub(PackStatus, topics.PACK, event)
        self._trend = pub(Float64MultiArray, topics.TREND, trend)
        self._trend_stamped = pub(TrendState, topics.TREND_STAMPED, trend)
        self._lot = pub(LotChange, topics.LOT_CHANGE, topics.LOT_QOS)
        self._diag = node.create_publisher(
            DiagnosticArray, topics.DIAGNOSTICS, topics.DIAGNOSTICS_QOS
        )
        owned.callback(node.destroy_publisher, self._diag)
        self._unpublished: list[LotChange] = []
        self._period_start: dict[str, int] = {}  # rejection counts at the last periodic status

    def decision(self, d: Decision, header: Header, p: NodeParams) -> None:
        """The decision's topics, then ``grasp/pack`` (its pack).

        ``grasp/prediction``, ``grasp/weight_prediction``, ``grasp/insertion_depth``; the
        target of a top-up is the pack's deficit.
        """
        target = d.target_g if d.aim is not None else p.target_weight_g
        grasp, rows, depth = ros_messages.decision_msgs(d, header, target, p.tolerance_g)
        self._grasp.publish(grasp)
        self._rows.publish(rows)
        self._depth.publish(depth)
        if d.aim is not None:
            tol = pack_config(p).tolerance
            msg = ros_messages.pack_grasp_to_msg(
                header, d.aim, p.pack_max_topups, tol.nominal_g, tol.t1_g
            )
            self._pack.publish(msg)

    def pack_done(self, done: PackDone, p: NodeParams) -> None:
        """``grasp/pack``: a pack is done."""
        self._pack.publish(ros_messages.pack_done_to_msg(done, p.pack_max_topups))

    def trend(self, worker: TrendWorker) -> None:
        """``trend/state`` and ``trend/stamped`` of ``worker``'s newest posterior."""
        now = self._node.get_clock().now().to_msg()
        rows, stamped = ros_messages.trend_msgs(worker.posterior, worker.since_reset, now)
        self._trend.publish(rows)
        self._trend_stamped.publish(stamped)

    def lot_change(self, change: LotChanged, active: bool) -> None:
        """``trend/lot_change`` (any thread); kept for :meth:`activated` while inactive."""
        msg = ros_messages.lot_change_to_msg(change, self._node.get_clock().now().to_msg())
        if active:
            self._lot.publish(msg)
        else:
            self._unpublished.append(msg)

    def activated(self, worker: TrendWorker) -> None:
        """On activation: the Trend, and the lot changes kept while inactive."""
        self.trend(worker)
        for msg in self._unpublished:
            self._lot.publish(msg)
        self._unpublished.clear()

    def diagnostics(self, stats: NodeStats, rejections: Rejections, periodic: bool) -> None:
        """The status; ``periodic`` (the timer): the next period's counts start here."""
        n, rejected = self._node, rejections.snapshot()
        self._diag.publish(
            status_array(
                n.get_name(),
                n.get_fully_qualified_name(),
                stats,
                rejected,
                since(rejected, self._period_start),
                n.get_clock().now().to_msg(),
                last_rejection=rejections.last,
            )
        )
        if periodic:
            self._period_start = rejected
