# mypy: disable-error-code="no-untyped-call"
"""What a configured ``grasp_weight_node`` does with each input, on its executor thread.

:class:`NodeInputs` is made at configure: an image becomes a decision under the cell session
in force (cropped to the region of interest: ``roi_*``, or the newest ``depth/roi`` until a
``roi_*`` parameter changes; :func:`engine.decide`, never waiting for a Trend update),
published; executed depths and weights are paired with decisions (:mod:`.grasp_cycle`) and a
labelled grasp goes to the session's worker; ``depth/camera_info`` updates the calibration
(journaled when it changes), ``lot/start`` and ``~/reset_trend`` start a lot. Packs
(:class:`~trendid_ros.core.packs.PackAccumulator`, on this thread): each decision is for
the next grasp of the open pack (its aim, published on ``grasp/pack``); each labelled
grasp's weight goes into it, and a pack done
(filled, top-ups spent, a top-up timed out: checked at each image and each periodic status,
or a lot change) is published and goes to the worker with the grasp (journaled after it).
Every grasp, a top-up too, is a labelled grasp for the Trend. A refused
message raises `InputRejectedError` (:mod:`.input_checks`), which the node's subscriptions
count; a decision that fails is counted here.
"""

from __future__ import annotations

import dataclasses
import time
from typing import TYPE_CHECKING

import numpy as np
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import CameraInfo, Image, RegionOfInterest
from std_msgs.msg import Float64
from std_srvs.srv import Trigger
from trendid_interfaces.msg import LotStart

from trendid_ros.core.packs import PackAccumulator, PackDone
from trendid_ros.core.roi import Roi
from trendid_ros.nodes import input_checks, ros_messages, topics
from trendid_ros.nodes.engine import ImageVolumeError, decide
from trendid_ros.nodes.grasp_cycle import GraspCycle
from trendid_ros.nodes.journal import JournalError
from trendid_ros.nodes.node_outputs import NodeOutputs
from trendid_ros.nodes.params import pack_config
from trendid_ros.nodes.ros_messages import InputRejectedError

if TYPE_CHECKING:
    from trendid_ros.nodes.grasp_weight_node import GraspWeightNode


class NodeInputs:
    """The input callbacks of one configured node (module docstring)."""

    def __init__(self, node: GraspWeightNode, out: NodeOutputs) -> None:
        """Callbacks of ``node`` (its session, parameters, counters), publishing on ``out``."""
        self._node = node
        self._out = out
        self._rng = np.random.default_rng(node.params.seed)
        self.cycle = GraspCycle.of(node.params, node.rejections.reject)
        """Pairs decisions with executed depths and weights (a new one per lot)."""
        self.roi_topic: Roi | None = None
        """The newest region from ``depth/roi`` (None: the parameters')."""
        journal = node.cell.journal
        first = journal.report.last_pack_id + 1 if journal is not None else 1
        self.packs = PackAccumulator(pack_config(node.params), first)
        """The open pack and the lot's packs (the next pack id goes on from the journal's)."""
        node.stats.quantity = self.packs.config.tolerance
        node.stats.pack_open = lambda: self.packs.open_pack

    def image(self, msg: Image) -> None:
        """A depth image: decide, publish, keep the decision for its weight."""
        t0 = time.perf_counter()
        now = time.monotonic()
        n = self._node
        p, w, last = n.params, n.session, self.cycle.last_stamp_s
        roi = self.roi_topic or p.roi
        try:
            image, stamp = input_checks.image_of(msg, roi, p, w.region_mm, last, w.cal.mm_per_px)
            cal = w.cal.for_image()
        except InputRejectedError as e:
            n.rejections.reject(e.reason, e.detail)
            return
        self.expire_pack(now)
        aim = self.packs.aim()
        try:
            d = decide(w.model, w.worker.posterior, image, stamp, p, self._rng, cal, aim)
        except ImageVolumeError as e:
            n.rejections.reject('image_volume', str(e))
            return
        except Exception as e:
            n.rejections.internal('decision', e)
            return
        self._out.decision(d, msg.header, p)
        self.cycle.decided(now, d, image, stamp)
        n.stats.decisions += 1
        n.stats.decision_ms.append(1e3 * (time.perf_counter() - t0))

    def roi(self, msg: RegionOfInterest) -> None:
        """A region of interest of the images (`input_checks.roi_of`), kept until replaced."""
        n = self._node
        w = n.session
        roi = input_checks.roi_of(
            msg, self.roi_topic or n.params.roi, n.params, w.region_mm, w.cal.mm_per_px
        )
        if roi != self.roi_topic:
            n.get_logger().info(f'region of interest from {topics.ROI}: {roi.text()}')
        self.roi_topic = roi

    def camera_info(self, msg: CameraInfo) -> None:
        """The camera's scale (`CalibrationState.camera`), when its focal length changed."""
        n = self._node
        w, f = n.session, ros_messages.focal_px_of(msg)
        w.cal.camera(f, n.params, w.depth_range, w.region_mm, n.stats, n.get_logger())
        self.journal_calibration()

    def executed_depth(self, msg: Float64) -> None:
        """The depth the robot executed, for the grasp cycle."""
        depth = input_checks.executed_depth_of(msg, self._node.session.depth_range)
        self.cycle.executed(time.monotonic(), depth)

    def weight(self, msg: Float64 | WrenchStamped) -> None:
        """A scale message: a labelled grasp, once paired, to the worker."""
        p, w = self._node.params, self._node.session
        grams, stamp = input_checks.scale_reading(msg, p.max_weight_g, p.scale_mode)
        item = self.cycle.weighed(time.monotonic(), grams, stamp, p.max_weight_g)
        if item is None:
            return
        done = self.packs.weighed(item.weight_g, item.t_s, time.monotonic())
        item = dataclasses.replace(item, pack=done)
        if w.worker.pending() == 0:  # idle until now: a stall counts from here
            w.reports.seen = time.monotonic()
        w.worker.submit(item)  # journaled, then counted, then applied, on the worker thread
        if done is not None:
            self._out.pack_done(done, p)

    def expire_pack(self, now: float) -> None:
        """A pack whose top-up is over ``pack_timeout_s`` late is done (``timeout``)."""
        done = self.packs.expire(now)
        if done is not None:
            self._pack_done(done)

    def use_params(self) -> None:
        """The pack rule of the parameters in force (the open pack and the lot's packs stay)."""
        n = self._node
        self.packs.config = pack_config(n.params)
        n.stats.quantity = self.packs.config.tolerance

    def _pack_done(self, done: PackDone) -> None:
        """A pack done without a grasp: to the worker (journaled in order), published."""
        self._node.session.worker.submit_pack(done)
        self._out.pack_done(done, self._node.params)

    def lot_start(self, msg: LotStart) -> None:
        """An announced lot change with its facts: as ``~/reset_trend``, plus the batch start."""
        input_checks.check_lot_start(msg)
        stamp = ros_messages.stamp_to_s(msg.header.stamp)
        t_s = stamp if stamp > 0 else self._node.get_clock().now().nanoseconds * 1e-9
        self._new_lot(t_s, msg.material, msg.batch)
        self._node.get_logger().info(f'lot start announced: {ros_messages.lot_start_text(msg)}')

    def reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """``~/reset_trend``: an announced lot change."""
        self._new_lot(self._node.get_clock().now().nanoseconds * 1e-9)
        response.success, response.message = True, ros_messages.RESET_TEXT
        self._node.get_logger().info(response.message)
        return response

    def _new_lot(self, t_s: float, material: str = '', batch: str = '') -> None:
        n = self._node
        self.cycle = GraspCycle.of(n.params, n.rejections.reject)
        done = self.packs.new_lot()
        if done is not None:
            self._pack_done(done)  # queued before the reset: journaled in the old lot
        n.session.worker.reset(t_s, material, batch)
        n.stats.resets += 1

    def journal_calibration(self) -> None:
        """Journal the calibration in force if it changed (`Journal.note_calibration`)."""
        n = self._node
        if n.cell.journal is None:
            return
        try:
            n.cell.journal.note_calibration(n.session.cal.stated, self.cycle.last_stamp_s)
        except JournalError as e:
            n.rejections.reject('journal_write_failed', str(e))
