# mypy: disable-error-code="no-untyped-call"
"""``grasp_weight_node``: online grasp-weight prediction, depth choice and Trend re-estimation.

Topics, QoS, parameters, the lifecycle and the grasp cycle are docs/INTERFACE.md's; the
transitions are :class:`GraspWeightNode`'s. Threads (configured states):

- the executor thread (SingleThreadedExecutor) runs every callback: an image becomes a
  decision (:func:`engine.decide` with the newest Trend posterior; never waits for an
  update), published as ``grasp/prediction`` (SI, the image's header),
  ``grasp/weight_prediction``, then ``grasp/insertion_depth``; executed depths and weights
  are paired with decisions (:mod:`.grasp_cycle`, event time = when the callback runs; the
  weight and executed-depth subscriptions are created before the image one, so when
  messages arrive together the cycle's order wins); a labelled grasp is queued for the
  worker;
- the Trend worker thread (:class:`engine.TrendWorker`, made by :mod:`.lot_wiring`)
  journals each labelled grasp (write, flush, fsync), counts it (so
  ``labelled_grasps_total`` counts grasps on disk), applies it with ``LotTracker.add`` (a
  lot change saves the library, is journaled and published on ``trend/lot_change``) and
  publishes ``trend/state``; its reports are :mod:`.worker_reports`'. A guard condition it
  triggers has the executor thread publish ``/diagnostics``.

Inputs are checked by :mod:`.input_checks`; images are cropped to the region of interest
first (parameters ``roi_*``, or the newest ``sensor_msgs/RegionOfInterest`` on ``depth/roi``
until a ``roi_*`` parameter changes; :mod:`trendid_ros.core.roi`); the cell calibration
the features use is :mod:`.calibration_state`'s, journaled when it changes. Every rejected
input is counted by reason and logged (throttled); none touches the Trend. ``~/load_model``
swaps the model while configured (:mod:`.swap_service`: the old one answers images until
the switch).
"""

from __future__ import annotations

import sys
import time
import traceback
from collections.abc import Callable
from contextlib import ExitStack
from typing import Any

import numpy as np
import torch
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.task import Future
from sensor_msgs.msg import CameraInfo, Image, RegionOfInterest
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import Trigger
from trendid_interfaces.msg import GraspPrediction, LotChange, LotStart, TrendState

from trendid_ros.core.lots import model_fingerprint
from trendid_ros.core.model import GraspModel
from trendid_ros.core.roi import Roi
from trendid_ros.nodes import input_checks, ros_messages, topics
from trendid_ros.nodes.calibration_state import CalibrationState
from trendid_ros.nodes.cell_calibration import CALIBRATION_PARAMETERS, check
from trendid_ros.nodes.diagnostics import NodeStats, Rejections, model_info, since, status_array
from trendid_ros.nodes.engine import ImageVolumeError, LotChanged, decide
from trendid_ros.nodes.grasp_cycle import GraspCycle
from trendid_ros.nodes.journal import JournalError
from trendid_ros.nodes.lot_wiring import LotWiring
from trendid_ros.nodes.node_start import NodeStartError, load_model, log_configured, open_journal
from trendid_ros.nodes.params import FIELDS, ROI_FIELDS, NodeParams
from trendid_ros.nodes.ros_messages import InputRejectedError
from trendid_ros.nodes.ros_params import declare, declare_all, param
from trendid_ros.nodes.spinner import spin_main
from trendid_ros.nodes.swap_service import SwapService


class GraspWeightNode(LifecycleNode):
    """The online predictor (module docstring), a managed (lifecycle) node.

    Deactivate undoes what activate made, cleanup what configure made (each ``on_*`` says
    what); ``autostart`` (default true): configure and activate at start, as an unmanaged node.
    """

    model: GraspModel
    """The model (configured states only)."""
    stats: NodeStats
    """Counters of ``/diagnostics`` (configured states only)."""

    def __init__(
        self, model_loader: Callable[[str], GraspModel] | None = None, **kwargs: Any
    ) -> None:
        super().__init__(topics.NODE_NAME, **kwargs)
        self._load_model = model_loader or load_model  # fleet_host: one shared copy for all
        torch.set_num_threads(1)
        self._rejections = Rejections(self.get_logger().warning)
        self.autostart = bool(declare(self, 'autostart', NodeParams.autostart))
        """Configure and activate at start (main)."""
        self.params = NodeParams()
        """The parameters in force once configured (replaced whole on a successful change)."""
        self._configured = False
        self._model_range = (self.params.depth_min_mm, self.params.depth_max_mm)
        self._model_region_mm = 0.0  # the model's trained region side, mm (0: unknown)
        self._roi_topic: Roi | None = None  # the newest region from depth/roi (None: params')
        self._cal = CalibrationState()
        self._until_deactivate = ExitStack()
        """Undoes what activate made (subscriptions, service), in reverse."""
        self._until_cleanup = ExitStack()
        """Undoes what configure made (journal, publishers, timer, lots), in reverse."""
        self.start_error: str = ''  # why the last configure failed (empty: it did not)
        self._swapped_to = ''  # the model_path a swap sets (the one change allowed configured)
        self.finished: Future = Future()  # done once finalized (the shutdown transition)
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

    # -- lifecycle ----------------------------------------------------------------------------

    def configure_and_activate(self) -> None:
        """What ``autostart`` does (main; the benchmark's in-process node); NodeStartError."""
        if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            raise NodeStartError(self.start_error or 'configure failed')
        if self.trigger_activate() != TransitionCallbackReturn.SUCCESS:
            raise NodeStartError('activate failed')

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Load the model, check the parameters, open the journal, refit, start the worker."""
        try:
            self._configure()
        except NodeStartError as e:
            self.start_error = str(e)
        except Exception as e:  # a transition must answer, not crash the node
            self.start_error = f'{e!r}\n{traceback.format_exc(limit=4)}'
        else:
            self.start_error = ''
            return TransitionCallbackReturn.SUCCESS
        if not self.autostart:  # with autostart, main reports it and exits
            self.get_logger().error(f'cannot configure: {self.start_error}')
        self._release()
        return TransitionCallbackReturn.FAILURE

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Subscribe, offer the reset service, enable the publishers."""
        super().on_activate(state)  # the lifecycle publishers
        # Creation order = processing order of messages that are ready together.
        p, sub, event = self.params, self._subscribe, topics.EVENT_QOS
        weight_type = WrenchStamped if p.scale_msg_type == 'wrench' else Float64
        reliable = p.image_reliability == 'reliable'
        sub(Float64, topics.EXECUTED_DEPTH, self._on_executed_depth, event)
        sub(weight_type, topics.WEIGHT, self._on_weight, topics.scale_qos(p.scale_mode))
        sub(RegionOfInterest, topics.ROI, self._on_roi, event)
        sub(CameraInfo, topics.CAMERA_INFO, self._on_camera_info, topics.image_qos())
        sub(Image, topics.IMAGE, self._on_image, topics.image_qos(reliable))
        sub(LotStart, topics.LOT_START, self._on_lot_start, event)
        service = self.create_service(Trigger, topics.RESET_TREND, self._on_reset)
        self._until_deactivate.callback(self.destroy_service, service)
        self.stats.lifecycle_state = 'active'
        self._publish_trend()
        for msg in self._unpublished:
            self._pub_lot.publish(msg)
        self._unpublished.clear()
        self.get_logger().info('active: answering depth images')
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop answering: drop the subscriptions and the service, disable the publishers."""
        self._deactivate()
        super().on_deactivate(state)
        self.get_logger().info('inactive: not answering')
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop the worker (it journals what is queued), close the journal, drop the model."""
        self._release()
        self.get_logger().info('unconfigured: model and journal released')
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """From any state: release everything; main then ends the process."""
        self.close()
        self.get_logger().info('finalized')
        self.finished.set_result(True)
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """A transition raised: release everything, back to unconfigured."""
        self.close()
        return TransitionCallbackReturn.SUCCESS

    def _subscribe(self, msg_type: Any, topic: str, callback: Any, qos: Any) -> None:
        sub = self.create_subscription(msg_type, topic, callback, qos)
        self._until_deactivate.callback(self.destroy_subscription, sub)

    def _publisher(self, msg_type: Any, topic: str, qos: Any) -> Any:
        pub = self.create_lifecycle_publisher(msg_type, topic, qos)
        self._until_cleanup.callback(self.destroy_lifecycle_publisher, pub)
        return pub

    def _deactivate(self) -> None:
        self._until_deactivate.close()
        if self._configured:
            self.stats.lifecycle_state = 'inactive'

    def _configure(self) -> None:
        model_path = str(param(self, 'model_path', NodeParams.model_path))
        self.model = self._load_model(model_path)
        cfg = self.model.config
        lo, hi = self._model_range = (float(cfg.depth_min_mm), float(cfg.depth_max_mm))
        region = self._model_region_mm = float(cfg.region_mm)
        self._roi_topic = None
        self._cal.configure(cfg.inputs, self.model.calibrations)
        defaults = NodeParams().replace(model_path=model_path, autostart=self.autostart)
        defaults = defaults.replace(depth_min_mm=lo, depth_max_mm=hi)
        params = declare_all(self, defaults, self._model_range, region, self._cal.ctx)
        self.stats = NodeStats(model_path, model_info(cfg), model_fingerprint(self.model))
        self._cal.use(params, self.stats)
        self.stats.lifecycle_state = 'inactive'
        self._rng = np.random.default_rng(params.seed)
        self._cycle = GraspCycle.of(params, self._rejections.reject)
        self._period_start: dict[str, int] = {}  # rejection counts at the last periodic status
        owned = self._until_cleanup
        self._journal = open_journal(params.state_dir, self.get_logger())
        if self._journal is not None:
            owned.callback(self._journal.close)
        pub, event, trend = self._publisher, topics.EVENT_QOS, topics.TREND_QOS
        self._pub_prediction = pub(Float64MultiArray, topics.PREDICTION, event)
        self._pub_depth = pub(Float64, topics.INSERTION_DEPTH, event)
        self._pub_grasp_prediction = pub(GraspPrediction, topics.GRASP_PREDICTION, event)
        self._pub_trend = pub(Float64MultiArray, topics.TREND, trend)
        self._pub_trend_stamped = pub(TrendState, topics.TREND_STAMPED, trend)
        self._pub_lot = pub(LotChange, topics.LOT_CHANGE, topics.LOT_QOS)
        self._unpublished: list[LotChange] = []
        """Lot changes detected by the refit (the publishers are off): sent on activation."""
        self._pub_diag = self.create_publisher(  # also while inactive: the state is visible
            DiagnosticArray, topics.DIAGNOSTICS, topics.DIAGNOSTICS_QOS
        )
        owned.callback(self.destroy_publisher, self._pub_diag)
        self._diag_now = self.create_guard_condition(self._publish_diagnostics)
        owned.callback(self.destroy_guard_condition, self._diag_now)  # after the worker stops
        self._lots = LotWiring(
            self,
            self.model,
            params,
            self._journal,
            self.stats,
            self._rejections,
            self._trend_changed,
            self._publish_lot_change,
            self._cal,
        )
        owned.callback(self._lots.close)  # the worker journals what is queued, then stops
        self._worker = self._lots.worker
        self.params = params
        self._configured = True
        if self._journal is not None:
            cal, missing = self._cal.calibration, self._cal.refit_missing()
            self._cycle.last_stamp_s = self._lots.refit(self._journal, cal, missing)
        self._journal_calibration()
        timer = self.create_timer(
            params.diagnostics_period_s, lambda: self._publish_diagnostics(periodic=True)
        )
        owned.callback(self.destroy_timer, timer)
        owned.callback(SwapService(self).close)  # before the worker stops: cancels a swap
        self._worker.start()
        log_configured(self.get_logger(), params, self.stats, cfg.region_mm)

    def _release(self) -> None:
        """Undo :meth:`_configure` as far as it got, in reverse (idempotent)."""
        self._until_cleanup.close()  # no report of the worker runs after this
        for name in ('_lots', '_worker', '_journal', 'model'):
            self.__dict__.pop(name, None)
        self._configured = False

    # -- parameters ---------------------------------------------------------------------------

    def _check_parameters(self, changes: list[Parameter]) -> SetParametersResult:
        if not self._configured:  # descriptors only; configure checks the whole set
            return SetParametersResult(successful=True)
        if any(c.name == 'model_path' and c.value != self._swapped_to for c in changes):
            reason = 'model_path: while configured, ~/load_model swaps the model'
            return SetParametersResult(successful=False, reason=reason)
        candidate = self.params.replace(**{c.name: c.value for c in changes if c.name in FIELDS})
        bad = check(candidate, self._model_range, self._model_region_mm, self._cal.ctx)
        if bad:
            reason = '; '.join(bad.values())
            self.get_logger().warning(f'parameter change refused: {reason}')
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _apply_parameters(self, changes: list[Parameter]) -> None:
        if not self._configured:  # read again at configure
            return
        self.params = self.params.replace(**{c.name: c.value for c in changes if c.name in FIELDS})
        if any(c.name in ROI_FIELDS for c in changes) and self._roi_topic is not None:
            self._roi_topic = None
            self.get_logger().info(f'region of interest from parameters: {self.params.roi.text()}')
        if any(c.name in CALIBRATION_PARAMETERS for c in changes):
            self.get_logger().info(self._cal.use(self.params, self.stats))
            self._journal_calibration()

    def _journal_calibration(self) -> None:
        """Journal the calibration in force if it changed (`Journal.note_calibration`)."""
        if self._journal is None:
            return
        try:
            self._journal.note_calibration(self._cal.stated, self._cycle.last_stamp_s)
        except JournalError as e:
            self._rejections.reject('journal_write_failed', str(e))

    # -- callbacks ----------------------------------------------------------------------------

    def _on_image(self, msg: Image) -> None:
        t0 = time.perf_counter()
        now = time.monotonic()
        p, roi, last = self.params, self._roi_topic or self.params.roi, self._cycle.last_stamp_s
        scale = self._cal.mm_per_px
        try:
            image, stamp = input_checks.image_of(msg, roi, p, self._model_region_mm, last, scale)
            cal = self._cal.for_image()
        except InputRejectedError as e:
            self._rejections.reject(e.reason, e.detail)
            return
        try:
            d = decide(self.model, self._worker.posterior, image, stamp, p, self._rng, cal)
        except ImageVolumeError as e:
            self._rejections.reject('image_volume', str(e))
            return
        except Exception as e:
            self._rejections.internal('decision', e)
            return
        grasp, rows, depth = ros_messages.decision_msgs(
            d, msg.header, p.target_weight_g, p.tolerance_g
        )
        self._pub_grasp_prediction.publish(grasp)
        self._pub_prediction.publish(rows)
        self._pub_depth.publish(depth)
        self._cycle.decided(now, d, image, stamp)
        self.stats.decisions += 1
        self.stats.decision_ms.append(1e3 * (time.perf_counter() - t0))

    def _on_roi(self, msg: RegionOfInterest) -> None:
        kept, p, scale = self._roi_topic or self.params.roi, self.params, self._cal.mm_per_px
        try:
            roi = input_checks.roi_of(msg, kept, p, self._model_region_mm, scale)
        except InputRejectedError as e:
            self._rejections.reject(e.reason, e.detail)
            return
        if roi != self._roi_topic:
            self.get_logger().info(f'region of interest from {topics.ROI}: {roi.text()}')
        self._roi_topic = roi

    def _on_camera_info(self, msg: CameraInfo) -> None:
        """The camera's scale (`CalibrationState.camera`), when its focal length changed."""
        p, stats = self.params, self.stats
        try:
            f = ros_messages.focal_px_of(msg)
            self._cal.camera(
                f, p, self._model_range, self._model_region_mm, stats, self.get_logger()
            )
        except InputRejectedError as e:
            self._rejections.reject(e.reason, e.detail)
            return
        self._journal_calibration()

    def _on_executed_depth(self, msg: Float64) -> None:
        try:
            depth = input_checks.executed_depth_of(msg, self._model_range)
        except InputRejectedError as e:
            self._rejections.reject(e.reason, e.detail)
            return
        self._cycle.executed(time.monotonic(), depth)

    def _on_weight(self, msg: Float64 | WrenchStamped) -> None:
        p = self.params
        try:
            grams, stamp = input_checks.scale_reading(msg, p.max_weight_g, p.scale_mode)
        except InputRejectedError as e:
            self._rejections.reject(e.reason, e.detail)
            return
        item = self._cycle.weighed(time.monotonic(), grams, stamp, p.max_weight_g)
        if item is None:
            return
        if self._worker.pending() == 0:  # idle until now: a stall counts from here
            self._lots.reports.seen = time.monotonic()
        self._worker.submit(item)  # journaled, then counted, then applied, on the worker thread

    def _on_lot_start(self, msg: LotStart) -> None:
        """An announced lot change with its facts: as ``~/reset_trend``, plus the batch start."""
        try:
            input_checks.check_lot_start(msg)
        except InputRejectedError as e:
            self._rejections.reject(e.reason, e.detail)
            return
        stamp = ros_messages.stamp_to_s(msg.header.stamp)
        t_s = stamp if stamp > 0 else self.get_clock().now().nanoseconds * 1e-9
        self._new_lot(t_s, msg.material, msg.batch)
        self.get_logger().info(f'lot start announced: {ros_messages.lot_start_text(msg)}')

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self._new_lot(self.get_clock().now().nanoseconds * 1e-9)
        response.success, response.message = True, ros_messages.RESET_TEXT
        self.get_logger().info(response.message)
        return response

    def _new_lot(self, t_s: float, material: str = '', batch: str = '') -> None:
        self._cycle = GraspCycle.of(self.params, self._rejections.reject)
        self._worker.reset(t_s, material, batch)
        self.stats.resets += 1

    # -- publishing ---------------------------------------------------------------------------

    def _trend_changed(self) -> None:
        """After an update (worker thread): ``trend/*`` now, ``/diagnostics`` on the executor."""
        self._publish_trend()
        self._diag_now.trigger()

    def _publish_lot_change(self, change: LotChanged) -> None:
        """``trend/lot_change`` (worker thread; from the refit: sent on activation)."""
        msg = ros_messages.lot_change_to_msg(change, self.get_clock().now().to_msg())
        if self.stats.lifecycle_state == 'active':
            self._pub_lot.publish(msg)
        else:
            self._unpublished.append(msg)

    def _publish_trend(self) -> None:
        w, now = self._worker, self.get_clock().now().to_msg()
        rows, stamped = ros_messages.trend_msgs(w.posterior, w.since_reset, now)
        self._pub_trend.publish(rows)
        self._pub_trend_stamped.publish(stamped)

    def _publish_diagnostics(self, periodic: bool = False) -> None:
        """The status; ``periodic`` (the timer): the next period's counts start here."""
        rejected = self._rejections.snapshot()
        self.stats.stalled_s = self._lots.reports.stalled_s(self._worker.pending())
        self._pub_diag.publish(
            status_array(
                self.get_name(),
                self.get_fully_qualified_name(),
                self.stats,
                rejected,
                since(rejected, self._period_start),
                self.get_clock().now().to_msg(),
                last_rejection=self._rejections.last,
            )
        )
        if periodic:
            self._period_start = rejected

    def close(self) -> None:
        """Stop the worker (it journals what is still queued) and close the journal."""
        self._deactivate()
        self._release()


def _start(owned: ExitStack) -> tuple[SingleThreadedExecutor, Future]:
    """The node (closed and destroyed on the way out), configured and active with autostart."""
    node = GraspWeightNode()
    owned.callback(node.destroy_node)
    owned.callback(node.close)
    if node.autostart:
        node.configure_and_activate()
    else:
        node.get_logger().info('unconfigured: waiting for the configure transition')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    return executor, node.finished


def main(args: list[str] | None = None) -> int:
    """Spin until SIGINT/SIGTERM or shutdown; exit 1 if the node cannot start, else 0."""
    return spin_main(args, topics.NODE_NAME, _start, NodeStartError)


if __name__ == '__main__':
    sys.exit(main())
