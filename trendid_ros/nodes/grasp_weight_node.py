# mypy: disable-error-code="no-untyped-call"
"""``grasp_weight_node``: online grasp-weight prediction, depth choice and Trend re-estimation.

Topics, QoS, parameters, the lifecycle and the grasp cycle are docs/INTERFACE.md's; the
transitions are :class:`GraspWeightNode`'s, in the shape of ros2/demos' ``lifecycle_py``.
The executor thread runs every callback: an image becomes a decision (:func:`engine.decide`
with the newest Trend posterior, never waiting for an update; published by
:mod:`.node_outputs`), weights and executed depths are paired with decisions
(:mod:`.grasp_cycle`; their subscriptions are made before the image one, so the cycle's order
wins for messages ready together) and a labelled grasp is queued for the Trend worker, which
journals, counts and applies it on its own thread (:class:`engine.TrendWorker`, its reports
:mod:`.worker_reports`'). What depends on the model is one :class:`~.cell_session.CellSession`:
configure installs the first (a swap from nothing); ``~/load_model`` (:mod:`.swap_service`)
prepares the next and asks the node to :meth:`~GraspWeightNode.install` it, replaced whole on
the executor thread. Inputs are checked by :mod:`.input_checks`; a rejected one is counted by
reason and logged (throttled) and never touches the Trend.
"""

from __future__ import annotations

import sys
import time
import traceback
from collections.abc import Callable
from contextlib import ExitStack
from typing import Any

import torch
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.task import Future
from sensor_msgs.msg import CameraInfo, Image, RegionOfInterest
from std_msgs.msg import Float64
from std_srvs.srv import Trigger
from trendid_interfaces.msg import LotStart

from trendid_ros.core.lots import LotRecord, model_fingerprint
from trendid_ros.core.model import GraspModel
from trendid_ros.nodes import topics
from trendid_ros.nodes.cell_calibration import CALIBRATION_PARAMETERS, CalibrationContext, check
from trendid_ros.nodes.cell_session import (
    Cell,
    CellSession,
    SessionError,
    open_session,
    refit_text,
    reseed_text,
)
from trendid_ros.nodes.diagnostics import NodeStats, Rejections, model_info
from trendid_ros.nodes.engine import LotChanged
from trendid_ros.nodes.fleet_link import FleetLink
from trendid_ros.nodes.lot_store import LotStore
from trendid_ros.nodes.node_inputs import NodeInputs
from trendid_ros.nodes.node_outputs import NodeOutputs
from trendid_ros.nodes.node_start import NodeStartError, load_model, log_configured, open_journal
from trendid_ros.nodes.params import FIELDS, PACK_PARAMETERS, ROI_FIELDS, NodeParams
from trendid_ros.nodes.ros_messages import InputRejectedError
from trendid_ros.nodes.ros_params import declare, declare_all, param
from trendid_ros.nodes.spinner import spin_main
from trendid_ros.nodes.swap_service import SwapService
from trendid_ros.nodes.worker_reports import NodeReports

Session = CellSession[NodeReports]


class GraspWeightNode(LifecycleNode):
    """The online predictor (module docstring), a managed (lifecycle) node.

    Deactivate undoes what activate made, cleanup what configure made (each ``on_*`` says
    what); ``autostart`` (default true): configure and activate at start, as an unmanaged node.
    """

    stats: NodeStats
    """Counters of ``/diagnostics`` (configured states only)."""
    cell: Cell[NodeReports]
    """What the sessions are opened into: name, journal, reports (configured states only)."""
    inputs: NodeInputs
    """The input callbacks (configured states only)."""

    def __init__(
        self, model_loader: Callable[[str], GraspModel] | None = None, **kwargs: Any
    ) -> None:
        super().__init__(topics.NODE_NAME, **kwargs)
        self.model_loader = model_loader or load_model  # fleet_host: one shared copy for all
        torch.set_num_threads(1)
        self.rejections = Rejections(self.get_logger().warning)
        self.autostart = bool(declare(self, 'autostart', NodeParams.autostart))
        """Configure and activate at start (main)."""
        self.params = NodeParams()
        """The parameters in force once configured (replaced whole on a successful change)."""
        self._session: Session | None = None  # what depends on the model (configured only)
        self._fleet: FleetLink | None = None
        self._until_deactivate = ExitStack()
        """Undoes what activate made (subscriptions, service), in reverse."""
        self._until_cleanup = ExitStack()
        """Undoes what configure made (journal, publishers, timer, session), in reverse."""
        self.start_error: str = ''  # why the last configure failed (empty: it did not)
        self._swapped_to = ''  # the model_path a swap sets (the one change allowed configured)
        self.finished: Future = Future()  # done once finalized (the shutdown transition)
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

    @property
    def session(self) -> Session:
        """The cell session in force (configured states; RuntimeError otherwise)."""
        if self._session is None:
            raise RuntimeError('the node is not configured')
        return self._session

    # -- lifecycle ----------------------------------------------------------------------------

    def configure_and_activate(self) -> None:
        """What ``autostart`` does (main; the benchmark's in-process node); NodeStartError."""
        if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            raise NodeStartError(self.start_error or 'configure failed')
        if self.trigger_activate() != TransitionCallbackReturn.SUCCESS:
            raise NodeStartError('activate failed')

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Load the model, check the parameters, open the journal, install the session."""
        try:
            self._configure()
        except (NodeStartError, SessionError) as e:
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
        p, sub, event, i = self.params, self._subscribe, topics.EVENT_QOS, self.inputs
        weight_type = WrenchStamped if p.scale_msg_type == 'wrench' else Float64
        reliable = p.image_reliability == 'reliable'
        sub(Float64, topics.EXECUTED_DEPTH, i.executed_depth, event)
        sub(weight_type, topics.WEIGHT, i.weight, topics.scale_qos(p.scale_mode))
        sub(RegionOfInterest, topics.ROI, i.roi, event)
        sub(CameraInfo, topics.CAMERA_INFO, i.camera_info, topics.image_qos())
        sub(Image, topics.IMAGE, i.image, topics.image_qos(reliable))
        sub(LotStart, topics.LOT_START, i.lot_start, event)
        service = self.create_service(Trigger, topics.RESET_TREND, i.reset)
        self._until_deactivate.callback(self.destroy_service, service)
        self.stats.lifecycle_state = 'active'
        self._out.activated(self.session.worker)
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
        def checked(msg: Any) -> None:  # a refused input is counted, never raised
            try:
                callback(msg)
            except InputRejectedError as e:
                self.rejections.reject(e.reason, e.detail)

        sub = self.create_subscription(msg_type, topic, checked, qos)
        self._until_deactivate.callback(self.destroy_subscription, sub)

    def _deactivate(self) -> None:
        self._until_deactivate.close()
        if self._session is not None:
            self.stats.lifecycle_state = 'inactive'

    def _configure(self) -> None:
        path = str(param(self, 'model_path', NodeParams.model_path))
        model = self.model_loader(path)
        cfg, owned = model.config, self._until_cleanup
        lo, hi = float(cfg.depth_min_mm), float(cfg.depth_max_mm)
        defaults = NodeParams().replace(model_path=path, autostart=self.autostart)
        defaults = defaults.replace(depth_min_mm=lo, depth_max_mm=hi)
        ctx = CalibrationContext(cfg.inputs, model.calibrations)
        p = self.params = declare_all(self, defaults, (lo, hi), float(cfg.region_mm), ctx)
        s = self.stats = NodeStats(path, model_info(cfg), model_fingerprint(model))
        s.lifecycle_state, s.lot_detection = 'inactive', 'on' if p.lot_detection else 'off'
        journal = open_journal(p.state_dir, self.get_logger())
        if journal is not None:
            owned.callback(journal.close)
            s.lot_changes_detected, s.lot_changes_announced = (
                journal.report.lots,
                journal.report.resets,
            )
        self.cell = Cell(self.get_fully_qualified_name(), journal, self._reports_for)
        self._out = NodeOutputs(self, owned)
        self.inputs = NodeInputs(self, self._out)
        self._diag_now = self.create_guard_condition(self._publish_diagnostics)
        owned.callback(self.destroy_guard_condition, self._diag_now)  # after the worker stops
        owned.callback(self._end_session)  # the worker journals what is queued, then stops
        t0 = time.perf_counter()
        self.install(open_session(self.cell, model, path, p))
        if journal is not None:
            self.get_logger().info(refit_text(self.session, journal, time.perf_counter() - t0))
            s.resumed = s.labelled_total = journal.count_since_reset
            self.inputs.cycle.last_stamp_s = self.session.refit.newest_s
        self.inputs.journal_calibration()
        timer = self.create_timer(
            p.diagnostics_period_s, lambda: self._publish_diagnostics(periodic=True)
        )
        owned.callback(self.destroy_timer, timer)
        owned.callback(SwapService(self).close)  # before the worker stops: cancels a swap
        log_configured(self.get_logger(), p, s, cfg.region_mm)

    def install(self, new: Session) -> None:
        """Put ``new`` in force whole, on the executor thread (configure, a swap's switch).

        The session in force hands what its worker kept and queued to the new worker, which
        starts; the counters, the calibration, the fleet link and ``model_path`` follow.
        """
        old, s, log = self._session, self.stats, self.get_logger()
        if old is not None:
            new.worker.take(old.worker.hand_over(), old.worker.changes)
        self._session = new
        s.show_session(new)
        new.cal.use(self.params, s)
        if new.store is not None:
            if new.store.problem:
                log.error(new.store.problem)
                s.library_problem = new.store.problem
            if new.store.reseeded is not None and old is None:
                log.info(f'lot library {new.store.path}: {reseed_text(new.store)}')
        if new.save_problem:
            s.library_failing = True
            self.rejections.reject('library_write_failed', new.save_problem)
        for reason in new.refit.no_volume:
            self.rejections.reject('image_volume', reason)
        self._link(new)
        if old is not None:
            self._swapped_to = new.path
            self.set_parameters([Parameter('model_path', value=new.path)])
            self._trend_changed()
        new.worker.start()

    def _link(self, new: Session) -> None:
        """The fleet link at ``new``'s fingerprint (made once there is a library and a Trend)."""
        p, dim = self.params, 2 * new.model.trend_dim
        if new.store is None:
            return
        if self._fleet is None and p.fleet_topic and new.model.trend_dim > 0:
            reject = self.rejections.reject
            self._fleet = FleetLink(
                self, new.fingerprint, dim, self._learn, reject, p.fleet_topic, p.fleet_min_grasps
            )
            self.stats.fleet = self._fleet.counts
        elif self._fleet is not None:
            self._fleet.retarget(new.fingerprint, dim)
        if self._fleet is not None:
            new.reports.fleet = self._fleet
            self._fleet.offer(new.store.library.records)  # for late joiners: what it knows

    def _reports_for(self, store: LotStore | None) -> NodeReports:
        args = (self.stats, self.rejections, self.get_logger(), self.get_clock())
        return NodeReports(*args, store, self._trend_changed, self._publish_lot_change)

    def _learn(self, record: LotRecord, done: Callable[[bool], None]) -> None:
        """A lot heard on the fleet topic, for the worker; the library count follows."""

        def learned(added: bool) -> None:
            store = self.session.store
            if added and store is not None:
                self.stats.library_lots = len(store.library)
            done(added)

        self.session.worker.learn(record, learned)

    def _end_session(self) -> None:
        """Stop the worker (it journals what is queued, closes the lot), then the link."""
        if self._session is not None:
            self._session.worker.stop()
        if self._fleet is not None:
            self._fleet.close()
        self._session = self._fleet = None

    def _release(self) -> None:
        """Undo :meth:`_configure` as far as it got, in reverse (idempotent)."""
        self._until_cleanup.close()  # no report of the worker runs after this
        self._session = None

    # -- parameters ---------------------------------------------------------------------------

    def _check_parameters(self, changes: list[Parameter]) -> SetParametersResult:
        if self._session is None:  # descriptors only; configure checks the whole set
            return SetParametersResult(successful=True)
        if any(c.name == 'model_path' and c.value != self._swapped_to for c in changes):
            reason = 'model_path: while configured, ~/load_model swaps the model'
            return SetParametersResult(successful=False, reason=reason)
        candidate = self.params.replace(**{c.name: c.value for c in changes if c.name in FIELDS})
        w = self._session
        bad = check(candidate, w.depth_range, w.region_mm, w.cal.ctx)
        if bad:
            reason = '; '.join(bad.values())
            self.get_logger().warning(f'parameter change refused: {reason}')
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _apply_parameters(self, changes: list[Parameter]) -> None:
        if self._session is None:  # read again at configure
            return
        self.params = self.params.replace(**{c.name: c.value for c in changes if c.name in FIELDS})
        if any(c.name in ROI_FIELDS for c in changes) and self.inputs.roi_topic is not None:
            self.inputs.roi_topic = None
            self.get_logger().info(f'region of interest from parameters: {self.params.roi.text()}')
        if any(c.name in PACK_PARAMETERS for c in changes):
            self.inputs.use_params()
        if any(c.name in CALIBRATION_PARAMETERS for c in changes):
            self.get_logger().info(self._session.cal.use(self.params, self.stats))
            self.inputs.journal_calibration()

    # -- publishing ---------------------------------------------------------------------------

    def _trend_changed(self) -> None:
        """After an update (worker thread): ``trend/*`` now, ``/diagnostics`` on the executor."""
        self._out.trend(self.session.worker)
        self._diag_now.trigger()

    def _publish_lot_change(self, change: LotChanged) -> None:
        """``trend/lot_change`` (worker thread; from the refit: sent on activation)."""
        self._out.lot_change(change, self.stats.lifecycle_state == 'active')

    def _publish_diagnostics(self, periodic: bool = False) -> None:
        """The status; ``periodic`` (the timer): the next period's counts start here."""
        w = self.session
        if periodic and self.stats.lifecycle_state == 'active':
            self.inputs.expire_pack(time.monotonic())
        self.stats.stalled_s = w.reports.stalled_s(w.worker.pending())
        self._out.diagnostics(self.stats, self.rejections, periodic)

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
