# mypy: disable-error-code="no-untyped-call"
"""``grasp_weight_node``: online grasp-weight prediction, depth choice and Trend re-estimation.

Topics, QoS, parameters, the lifecycle and the grasp cycle are docs/INTERFACE.md's. A
managed node: configure loads the model and the journal and starts the worker, activate
creates the subscriptions and the reset service and enables the publishers, deactivate
removes them, cleanup releases everything; ``autostart`` does configure + activate at start.
Threads (configured states):

- the executor thread (SingleThreadedExecutor) runs every callback: an image becomes a
  decision (:func:`engine.decide` with the newest Trend posterior; never waits for an update),
  published as ``grasp/prediction`` (SI, the image's header), ``grasp/weight_prediction``,
  then ``grasp/insertion_depth``; executed depths and
  weights are paired with decisions (:class:`GraspPairer`, event time = when the callback
  runs; the weight and executed-depth subscriptions are created before the image one, so
  when messages arrive together the cycle's order wins); a labelled grasp is queued for the
  worker;
- the Trend worker thread (:class:`engine.TrendWorker`) journals each labelled grasp (write,
  flush, fsync), counts it, applies it with ``LotTracker.add`` (with lot-change detection:
  on a change it saves the lot library, journals the change and publishes
  ``trend/lot_change``), publishes ``trend/state`` and triggers a guard condition, on which
  the executor thread publishes ``/diagnostics``.
  ``labelled_grasps_total`` thus only counts grasps that are on disk.

Images are cropped to the region of interest (parameters ``roi_*``, or the newest
``sensor_msgs/RegionOfInterest`` on ``depth/roi`` until a ``roi_*`` parameter changes) before
anything else; :mod:`trendid_ros.core.roi` says how, and how its scale is checked against the
model's trained region.

Every rejected input is counted by reason and logged (throttled); none touches the Trend.
"""

from __future__ import annotations

import math
import re
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
import torch
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.service import Service
from rclpy.task import Future
from rclpy.utilities import ok, try_shutdown
from sensor_msgs.msg import Image, RegionOfInterest
from std_msgs.msg import Float64, Float64MultiArray, Header
from std_srvs.srv import Trigger
from trendid_interfaces.msg import GraspPrediction, LotChange, LotStart, TrendState

from trendid_ros import rosenv
from trendid_ros.core.lots import LotConfig, LotRecord, LotTracker
from trendid_ros.core.model import CheckpointError, GraspModel, TrackerConfig
from trendid_ros.core.model.errors import TrendDivergedError
from trendid_ros.core.pairing import GraspPairer, Rejection
from trendid_ros.core.roi import Roi, RoiError, crop, scale_problem
from trendid_ros.core.session import ImageArray
from trendid_ros.nodes import ros_messages, topics
from trendid_ros.nodes.diagnostics import NodeStats, Rejections, since, status_array
from trendid_ros.nodes.engine import (
    Decision,
    LabelledItem,
    LotChanged,
    TrendWorker,
    Update,
    decide,
)
from trendid_ros.nodes.fleet_link import MAX_ID, FleetLink
from trendid_ros.nodes.journal import Journal, JournalError
from trendid_ros.nodes.lot_store import LotStore
from trendid_ros.nodes.params import (
    FIELDS,
    RANGE_MARGIN,
    ROI_FIELDS,
    NodeParams,
    descriptor,
    problems,
)
from trendid_ros.nodes.ros_messages import InputRejectedError


class NodeStartError(RuntimeError):
    """The node cannot start (model file, state directory); the message says why."""


@dataclass(frozen=True)
class _Pending:
    """What a decision keeps until its weight comes: the image and its features."""

    image_mm: ImageArray
    feat: np.ndarray


def _start_refusal(name: str, e: Exception) -> str:
    """Why rclpy refused the start value of ``name``, in the words of :func:`problems`."""
    text = str(e)
    meta = FIELDS[name].metadata
    value = re.search(r'Invalid parameter value \((.*?)\) for parameter', text)
    typed = re.search(r"to '(.*?)' of type '(\w+)', expecting type '(\w+)'", text)
    if value is not None:
        return f'{name} = {value[1]} is outside [{meta["low"]}, {meta["high"]}]'
    if typed is not None:
        return f'{name} = {typed[1]!r} is a {typed[2].lower()}, expected a {typed[3].lower()}'
    return text


def _load_model(path: str) -> GraspModel:
    if not path:
        raise NodeStartError(
            'parameter model_path is empty: pass a checkpoint, '
            'e.g. --ros-args -p model_path:=model.pt (trendid train writes one)'
        )
    if not Path(path).is_file():
        raise NodeStartError(f'model_path {path}: no such file')
    try:
        return GraspModel.load(path)
    except CheckpointError as e:
        raise NodeStartError(f'model_path {path}: {e}') from e


class GraspWeightNode(LifecycleNode):
    """The online predictor (module docstring), a managed (lifecycle) node.

    configure: load the model, check the parameters, open the journal, refit the Trend
    state, start the worker; activate: subscribe, offer ``~/reset_trend``, publish;
    deactivate: stop answering (no subscriptions, no service); cleanup: stop the worker,
    close the journal, release the model; shutdown: from any state, then the process ends.
    ``autostart`` (default true): configure and activate at start, as an unmanaged node.
    """

    model: GraspModel
    """The model (configured states only)."""
    stats: NodeStats
    """Counters of ``/diagnostics`` (configured states only)."""

    def __init__(
        self, model_loader: Callable[[str], GraspModel] | None = None, **kwargs: Any
    ) -> None:
        super().__init__(topics.NODE_NAME, **kwargs)
        self._load_model = model_loader or _load_model
        """model_path -> model at configure (fleet_host passes one shared copy for its cells)."""
        torch.set_num_threads(1)
        self._rejections = Rejections(self.get_logger().warning)
        self.autostart = bool(self._declare('autostart', NodeParams.autostart))
        """Configure and activate at start (main)."""
        self.params = NodeParams()
        """The parameters in force once configured (replaced whole on a successful change)."""
        self._configured = False
        self._model_range = (self.params.depth_min_mm, self.params.depth_max_mm)
        self._model_region_mm = 0.0
        """Side of the model's trained region, mm (0: unknown, the scale is not checked)."""
        self._roi_topic: Roi | None = None
        """The newest region from ``depth/roi`` (None: the parameters' region)."""
        self._active: list[Any] = []
        """Subscriptions and service of the active state."""
        self.start_error: str = ''
        """Why the last configure failed (empty: it did not)."""
        self.finished: Future = Future()
        """Done once the node is finalized (shutdown transition)."""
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
        """Load model and journal, refit, start the worker (class docstring)."""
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
        weight_type = WrenchStamped if self.params.scale_msg_type == 'wrench' else Float64
        reliable = self.params.image_reliability == 'reliable'
        self._active = [
            self.create_subscription(
                Float64, topics.EXECUTED_DEPTH, self._on_executed_depth, topics.EVENT_QOS
            ),
            self.create_subscription(
                weight_type, topics.WEIGHT, self._on_weight, topics.EVENT_QOS
            ),
            self.create_subscription(RegionOfInterest, topics.ROI, self._on_roi, topics.EVENT_QOS),
            self.create_subscription(
                Image, topics.IMAGE, self._on_image, topics.image_qos(reliable)
            ),
            self.create_subscription(
                LotStart, topics.LOT_START, self._on_lot_start, topics.EVENT_QOS
            ),
            self.create_service(Trigger, topics.RESET_TREND, self._on_reset),
        ]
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
        self._deactivate()
        self._release()
        self.get_logger().info('finalized')
        self.finished.set_result(True)
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """A transition raised: release everything, back to unconfigured."""
        self._deactivate()
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def _deactivate(self) -> None:
        for entity in self._active:
            if isinstance(entity, Service):
                self.destroy_service(entity)
            else:
                self.destroy_subscription(entity)
        self._active = []
        if self._configured:
            self.stats.lifecycle_state = 'inactive'

    def _configure(self) -> None:
        model_path = str(self._param('model_path', NodeParams.model_path))
        self.model = self._load_model(model_path)
        cfg = self.model.config
        self._model_range = (float(cfg.depth_min_mm), float(cfg.depth_max_mm))
        self._model_region_mm = float(cfg.region_mm)
        self._roi_topic = None
        defaults = NodeParams().replace(
            model_path=model_path,
            depth_min_mm=self._model_range[0],
            depth_max_mm=self._model_range[1],
        )
        params = self._declare_all(defaults)

        self.stats = NodeStats(
            model=model_path,
            model_info=(
                f'trend_dim {cfg.trend_dim}, depths {cfg.depth_min_mm:g}-{cfg.depth_max_mm:g} '
                f'mm, input {cfg.input_px} px, region '
                f'{f"{cfg.region_mm:g} mm" if cfg.region_mm else "size unknown"}'
            ),
            lifecycle_state='inactive',
        )
        self._rng = np.random.default_rng(params.seed)
        self._pairer: GraspPairer[_Pending] = GraspPairer()
        self._last_stamp = -math.inf
        self._nll_sum = 0.0
        self._nll_n = 0
        """NLLs summed in _nll_sum: the grasps since start or the last lot change."""
        self._journal_failed = False
        self._worker_seen = time.monotonic()
        """When the Trend worker last finished something, or was handed work while idle."""
        self._period_start: dict[str, int] = {}
        """Rejection counts at the last periodic status."""

        self._journal = self._open_journal(params.state_dir)
        self._pub_prediction = self.create_lifecycle_publisher(
            Float64MultiArray, topics.PREDICTION, topics.EVENT_QOS
        )
        self._pub_depth = self.create_lifecycle_publisher(
            Float64, topics.INSERTION_DEPTH, topics.EVENT_QOS
        )
        self._pub_grasp_prediction = self.create_lifecycle_publisher(
            GraspPrediction, topics.GRASP_PREDICTION, topics.EVENT_QOS
        )
        self._pub_trend = self.create_lifecycle_publisher(
            Float64MultiArray, topics.TREND, topics.TREND_QOS
        )
        self._pub_trend_stamped = self.create_lifecycle_publisher(
            TrendState, topics.TREND_STAMPED, topics.TREND_QOS
        )
        self._pub_lot = self.create_lifecycle_publisher(
            LotChange, topics.LOT_CHANGE, topics.LOT_QOS
        )
        self._unpublished: list[LotChange] = []
        """Lot changes detected by the refit (the publishers are off): sent on activation."""
        self._pub_diag = self.create_publisher(  # also while inactive: the state is visible
            DiagnosticArray, topics.DIAGNOSTICS, topics.DIAGNOSTICS_QOS
        )
        self._worker = self._lot_worker(params)
        self._fleet = self._fleet_link(params)
        self.stats.pending = self._worker.pending
        self.params = params
        self._configured = True
        if self._journal is not None:
            self._refit(self._journal)
        self._diag_timer = self.create_timer(
            params.diagnostics_period_s, lambda: self._publish_diagnostics(periodic=True)
        )
        self._diag_now = self.create_guard_condition(self._publish_diagnostics)
        self._worker.start()
        self.get_logger().info(
            f'configured: model {model_path} ({self.stats.model_info}), '
            f'{params.num_candidates} candidates in [{params.depth_min_mm:g}, '
            f'{params.depth_max_mm:g}] mm, policy {params.policy}, '
            f'state_dir {params.state_dir or "(none)"}, region of interest {params.roi.text()}, '
            f'lot detection {self.stats.lot_detection}, lot library {self.stats.library}'
        )
        if params.roi_mm_per_px and not cfg.region_mm:
            self.get_logger().warning(
                'the model does not record its trained region size (an older checkpoint): '
                'the scale of the region of interest is not checked'
            )

    def _lot_worker(self, p: NodeParams) -> TrendWorker:
        """The LotTracker (library opened, lot parameters applied) and its worker."""
        journal = self._journal
        cell = self.get_fully_qualified_name()
        s = self.stats
        self._store: LotStore | None = None
        if p.lot_library:
            start = journal.lot_start_s if journal is not None else math.nan
            self._store = LotStore.open(p.state_dir, self.model, cell, start)
            if self._store.problem:
                self.get_logger().error(self._store.problem)
                s.library_problem = self._store.problem
            s.library = self._store.source
            s.library_lots = len(self._store.library.records)
        cfg = LotConfig(
            detect=p.lot_detection, threshold=p.lot_change_threshold, library=p.lot_library
        )
        tracker = LotTracker(
            self.model,
            TrackerConfig(),
            cfg,
            self._store.library if self._store is not None else None,
            cell=cell,
        )
        s.lot_detection = 'on' if p.lot_detection else 'off'
        s.component = tracker.component
        if journal is not None:
            s.lot_changes_detected = journal.report.lots
            s.lot_changes_announced = journal.report.resets
        return TrendWorker(
            self.model,
            tracker,
            self._on_update,
            self._on_error,
            journal,
            self._on_labelled,
            self._on_lot,
            self._save_library,
            s.lot_changes_detected + s.lot_changes_announced,
        )

    def _fleet_link(self, p: NodeParams) -> FleetLink | None:
        """Share closed lots on ``fleet_topic`` (fleet.py); None: no topic, library or Trend."""
        store = self._store
        if not p.fleet_topic or store is None or self.model.trend_dim == 0:
            return None
        link = FleetLink(
            self,
            store.library.fingerprint,
            2 * self.model.trend_dim,
            self._learn_lot,
            self._rejections.reject,
            p.fleet_topic,
            p.fleet_min_grasps,
        )
        link.offer(store.library.records)  # for late joiners: what this cell knows
        self.stats.fleet = link.counts
        return link

    def _learn_lot(self, record: LotRecord, done: Callable[[bool], None]) -> None:
        """A lot heard on the fleet topic, for the worker; the library count follows."""

        def learned(added: bool) -> None:
            if added and self._store is not None:
                self.stats.library_lots = len(self._store.library)
            done(added)

        self._worker.learn(record, learned)

    def _release(self) -> None:
        """Undo :meth:`_configure`, as far as it got (idempotent)."""
        worker = self.__dict__.pop('_worker', None)
        if worker is not None:
            worker.stop()  # journals what is queued; no callback runs after this
        fleet = self.__dict__.pop('_fleet', None)
        if fleet is not None:  # after the worker: no relay runs any more
            fleet.close()
        journal = self.__dict__.pop('_journal', None)
        if journal is not None:
            journal.close()
        for name in (
            '_pub_prediction',
            '_pub_depth',
            '_pub_grasp_prediction',
            '_pub_trend',
            '_pub_trend_stamped',
            '_pub_lot',
        ):
            pub = self.__dict__.pop(name, None)
            if pub is not None:
                self.destroy_lifecycle_publisher(pub)
        for name, destroy in (
            ('_pub_diag', self.destroy_publisher),
            ('_diag_timer', self.destroy_timer),
            ('_diag_now', self.destroy_guard_condition),
        ):
            entity = self.__dict__.pop(name, None)
            if entity is not None:
                destroy(entity)
        self.__dict__.pop('model', None)
        self._configured = False

    # -- parameters ---------------------------------------------------------------------------

    def _declare(self, name: str, default: Any) -> Any:
        """Declare one parameter; a bad start value is a NodeStartError naming it."""
        try:
            return self.declare_parameter(name, default, descriptor(name)).value
        except (InvalidParameterValueException, InvalidParameterTypeException) as e:
            raise NodeStartError(f'parameter {name} refused: {_start_refusal(name, e)}') from e

    def _param(self, name: str, default: Any) -> Any:
        """The value of a parameter, declared on first use (a configure after a cleanup)."""
        if self.has_parameter(name):
            return self.get_parameter(name).value
        return self._declare(name, default)

    def _declare_all(self, defaults: NodeParams) -> NodeParams:
        values = {'model_path': defaults.model_path, 'autostart': self.autostart}
        for name in FIELDS:
            if name not in values:
                values[name] = self._param(name, getattr(defaults, name))
        p = defaults.replace(**values)
        bad = problems(p, self._model_range, self._model_region_mm)
        if bad:
            raise NodeStartError(
                '; '.join(f'parameter {name} refused: {reason}' for name, reason in bad.items())
            )
        return p

    def _check_parameters(self, changes: list[Parameter]) -> SetParametersResult:
        if not self._configured:  # descriptors only; configure checks the whole set
            return SetParametersResult(successful=True)
        candidate = self.params.replace(**{c.name: c.value for c in changes if c.name in FIELDS})
        bad = problems(candidate, self._model_range, self._model_region_mm)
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

    # -- journal ------------------------------------------------------------------------------

    def _open_journal(self, state_dir: str) -> Journal | None:
        if not state_dir:
            return None
        try:
            journal = Journal(Path(state_dir))
        except JournalError as e:
            raise NodeStartError(f'state_dir {state_dir}: {e}') from e
        r = journal.report
        if r.torn_bytes or r.damaged_lines:
            self.get_logger().warning(
                f'journal {r.path}: cut a torn last record ({r.torn_bytes} bytes), '
                f'skipped {r.damaged_lines} damaged records'
            )
        return journal

    def _refit(self, journal: Journal) -> None:
        """The Trend state from the journal: the current lot's grasps (TrendWorker.resume)."""
        t0 = time.perf_counter()
        items = []
        for g in journal.iter_since_reset():  # one image in memory at a time
            self._last_stamp = max(self._last_stamp, g.t_s)
            feat = self.model.features(g.image_mm[None])[0]
            items.append(LabelledItem(feat, g.depth_mm, g.weight_g, g.t_s))
        self._worker.resume(items, journal.report.last_change)
        post = self._worker.posterior
        self.stats.window = post.n_grasps
        self.stats.grasps_in_lot = self._worker.since_reset
        self.stats.component = self._worker.component
        n = journal.count_since_reset
        self.stats.resumed = self.stats.labelled_total = n
        r = journal.report
        store = self._store
        self.get_logger().info(
            f'journal {r.path}: {r.grasps} labelled grasps, {r.lots} detected lot changes, '
            f'{r.resets} resets; Trend state refitted on the {n} grasps of the current lot in '
            f'{time.perf_counter() - t0:.2f} s'
            + (
                f'; lot library {store.path or "(in memory)"}: {store.source}, '
                f'{len(store.library.records)} lots'
                + (f' ({store.dropped} copy of the resumed lot left out)' if store.dropped else '')
                if store is not None
                else '; lot library off'
            )
        )

    # -- callbacks ----------------------------------------------------------------------------

    def _on_image(self, msg: Image) -> None:
        t0 = time.perf_counter()
        now = time.monotonic()
        try:
            image = self._region(ros_messages.image_to_mm(msg))
            valid = np.count_nonzero(np.isfinite(image)) / image.size  # 4x bool .mean()
            if valid < max(self.params.min_valid_fraction, 1e-12):
                raise InputRejectedError(
                    'image_invalid',
                    f'{valid:.1%} valid pixels (min_valid_fraction '
                    f'{self.params.min_valid_fraction:g})',
                )
            stamp = ros_messages.stamp_to_s(msg.header.stamp)
            if stamp < self._last_stamp:
                raise InputRejectedError(
                    'image_time_backwards',
                    f'stamp {stamp:.6f} s is before the last one {self._last_stamp:.6f} s',
                )
        except InputRejectedError as e:
            self._rejections.reject(e.reason, e.detail)
            return
        try:
            d = decide(self.model, self._worker.posterior, image, stamp, self.params, self._rng)
        except Exception as e:
            self._internal_error('decision', e)
            return
        self._publish_decision(d, msg.header)
        self._last_stamp = stamp
        rejected = self._pairer.on_decision(now, d.depth_mm, _Pending(image, d.feat), stamp)
        self._pairer.drain_unpaired()
        if rejected is not None:
            self._rejections.reject(f'image_{rejected.reason.value}', 'cannot pair this image')
        self.stats.decisions += 1
        self.stats.decision_ms.append(1e3 * (time.perf_counter() - t0))

    def _region(self, frame: ImageArray) -> ImageArray:
        """The region of interest of a frame, its scale checked; InputRejectedError if not."""
        roi = self._roi_topic or self.params.roi
        try:
            image = crop(frame, roi)
        except RoiError as e:
            raise InputRejectedError('image_roi_outside', str(e)) from e
        p = self.params
        why = scale_problem(
            min(image.shape), p.roi_mm_per_px, self._model_region_mm, p.roi_scale_tolerance
        )
        if why is not None:
            raise InputRejectedError('image_roi_scale', f'region {roi.text()}: {why}')
        return image

    def _on_roi(self, msg: RegionOfInterest) -> None:
        roi = Roi(int(msg.x_offset), int(msg.y_offset), int(msg.width), int(msg.height))
        p = self.params
        why = None
        if roi.width and roi.height:
            why = scale_problem(
                min(roi.width, roi.height),
                p.roi_mm_per_px,
                self._model_region_mm,
                p.roi_scale_tolerance,
            )
        if why is not None:
            self._rejections.reject(
                'roi_scale_mismatch',
                f'region {roi.text()}: {why}; kept {(self._roi_topic or p.roi).text()}',
            )
            return
        if roi != self._roi_topic:
            self.get_logger().info(f'region of interest from {topics.ROI}: {roi.text()}')
        self._roi_topic = roi

    def _publish_decision(self, d: Decision, header: Header) -> None:
        p = self.params
        self._pub_grasp_prediction.publish(
            ros_messages.grasp_prediction_to_msg(
                header, d.depths_mm, d.mu_g, d.sigma_g, d.index, p.target_weight_g, p.tolerance_g
            )
        )
        self._pub_prediction.publish(
            ros_messages.prediction_to_msg(d.depths_mm, d.mu_g, d.sigma_g)
        )
        self._pub_depth.publish(Float64(data=d.depth_mm))

    def _on_executed_depth(self, msg: Float64) -> None:
        depth = float(msg.data)
        lo, hi = self._model_range
        margin = RANGE_MARGIN * (hi - lo)  # the margin the depth parameters get
        if math.isfinite(depth) and not lo - margin <= depth <= hi + margin:
            self._rejections.reject(
                'executed_depth_out_of_range',
                f'{depth} mm outside the model trained range [{lo:g}, {hi:g}] +- {margin:.3g} mm',
            )
            return
        rejected = self._pairer.on_executed_depth(time.monotonic(), depth)
        if rejected is not None:
            self._rejections.reject(
                f'executed_depth_{rejected.reason.value}', f'executed depth {depth} mm'
            )

    def _on_weight(self, msg: Float64 | WrenchStamped) -> None:
        grams = (
            ros_messages.wrench_to_g(msg) if isinstance(msg, WrenchStamped) else float(msg.data)
        )
        reason = None
        if not math.isfinite(grams):
            reason = 'weight_not_finite'
        elif grams < 0:
            reason = 'weight_negative'
        elif grams > self.params.max_weight_g:
            reason = 'weight_absurd'
        if reason is not None:
            self._rejections.reject(
                reason, f'{grams} g (valid: 0..max_weight_g {self.params.max_weight_g:g})'
            )
            return
        result = self._pairer.on_weight(time.monotonic(), grams)
        self._pairer.drain_unpaired()
        if isinstance(result, Rejection):
            self._rejections.reject(f'weight_{result.reason.value}', f'weight {grams} g')
            return
        pending = result.ref
        if self._worker.pending() == 0:  # idle until now: a stall counts from here
            self._worker_seen = time.monotonic()
        self._worker.submit(  # journaled, then counted, then applied, on the worker thread
            LabelledItem(
                pending.feat,
                result.depth_mm,
                result.weight_g,
                result.t_s,
                pending.image_mm,
                result.decided_depth_mm,
            )
        )

    def _on_lot_start(self, msg: LotStart) -> None:
        """An announced lot change with its facts: as ``~/reset_trend``, plus the batch start."""
        for name in ('material', 'batch'):
            if len(getattr(msg, name)) > MAX_ID:
                self._rejections.reject(
                    'lot_start_malformed', f'{name} longer than {MAX_ID} characters'
                )
                return
        stamp = ros_messages.stamp_to_s(msg.header.stamp)
        t_s = stamp if stamp > 0 else self.get_clock().now().nanoseconds * 1e-9
        self._new_lot(t_s, msg.material, msg.batch)
        self.get_logger().info(
            f'lot start announced: batch {msg.batch or "(none)"}, material '
            f'{msg.material or "(unchanged)"} (an announced lot change, published on '
            f'{topics.LOT_CHANGE})'
        )

    def _new_lot(self, t_s: float, material: str = '', batch: str = '') -> None:
        self._pairer = GraspPairer()
        self._last_stamp = -math.inf
        self._worker.reset(t_s, material, batch)
        self.stats.resets += 1

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self._new_lot(self.get_clock().now().nanoseconds * 1e-9)
        response.success = True
        response.message = (
            'Trend state reset for a new environment (an announced lot change, published on '
            f'{topics.LOT_CHANGE}); journal kept'
        )
        self.get_logger().info(response.message)
        return response

    # -- worker side --------------------------------------------------------------------------

    def _record(self, u: Update | None) -> None:
        s = self.stats
        if u is None:
            s.window, self._nll_sum, s.mean_nll, s.last_nll = 0, 0.0, math.nan, math.nan
            self._nll_n = s.grasps_in_lot = 0
            return
        s.updates += 1
        s.window = u.posterior.n_grasps
        s.grasps_in_lot = u.since_reset
        s.component = u.component
        s.last_update_s = self.get_clock().now().nanoseconds * 1e-9
        s.last_update_ms = 1e3 * u.seconds
        s.last_nll = u.nll
        self._nll_sum += u.nll
        self._nll_n += 1
        s.mean_nll = self._nll_sum / self._nll_n

    def _on_lot(self, c: LotChanged) -> None:
        """A lot change (worker thread, or the refit's): count, log, publish."""
        e, s = c.event, self.stats
        s.lot_changes_detected += e.reason == 'detected'
        s.lot_changes_announced += e.reason != 'detected'
        s.last_lot_score = e.score
        s.last_lot_time_s = e.t_s
        s.component = c.component
        s.library_lots = c.library_lots
        self._nll_sum, self._nll_n = 0.0, 0  # the firing grasp opens the new lot's mean
        ended = e.ended.lot_id if e.ended is not None else ''
        self.get_logger().info(
            f'lot change {c.changes} ({e.reason}'
            + (f', score {e.score:.3g}, onset {e.onset} grasps' if e.reason == 'detected' else '')
            + f') at {e.t_s:.3f} s: the lot {ended or "(not recorded)"} ended after '
            f'{e.grasps_in_lot} grasps; the new lot starts from {c.component}'
            + (f' ({c.library_lots} lots in the library)' if self._store is not None else '')
        )
        msg = LotChange(
            reason=e.reason,
            score=float(e.score),
            grasps_in_lot=int(e.grasps_in_lot),
            onset=int(e.onset),
            ended_lot=ended,
            component=c.component,
            lot_changes=int(c.changes),
        )
        msg.header.stamp = (
            ros_messages.s_to_stamp(e.t_s)
            if math.isfinite(e.t_s)
            else self.get_clock().now().to_msg()
        )
        if self.stats.lifecycle_state == 'active':
            self._pub_lot.publish(msg)
        else:
            self._unpublished.append(msg)
        fleet = self.__dict__.get('_fleet')
        if fleet is not None and e.ended is not None:  # share the closed lot (fleet.py)
            fleet.publish(e.ended)

    def _save_library(self) -> None:
        store = self._store
        if store is None:
            return
        try:
            store.save()
        except Exception as e:
            self.stats.library_failing = True
            self._rejections.reject('library_write_failed', f'lot library {store.path}: {e}')
            return
        self.stats.library_failing = False

    def _on_update(self, u: Update | None) -> None:
        self._worker_seen = time.monotonic()
        self._record(u)
        self._publish_trend()
        self._diag_now.trigger()  # diagnostics are built on the executor thread

    def _on_labelled(self) -> None:
        self._worker_seen = time.monotonic()
        self.stats.labelled_total += 1
        self.stats.journal_failing = self._journal_failed
        self._journal_failed = False

    def _on_error(self, e: Exception) -> None:
        self._worker_seen = time.monotonic()
        if isinstance(e, JournalError):
            self._journal_failed = True  # read by _on_labelled, which follows on this thread
        if isinstance(e, TrendDivergedError):  # the tracker rolled it back
            self._rejections.reject('trend_update_rolled_back', str(e))
        elif isinstance(e, JournalError):
            self._rejections.reject('journal_write_failed', str(e))
        else:
            self._internal_error('Trend update', e)

    def _internal_error(self, where: str, e: Exception) -> None:
        self._rejections.reject(
            'internal_error', f'{where} failed: {e!r}\n{traceback.format_exc(limit=4)}'
        )

    def _publish_trend(self) -> None:
        post = self._worker.posterior
        z = np.asarray(post.Z, dtype=np.float64)
        d = len(z) // 2
        self._pub_trend.publish(ros_messages.trend_to_msg(z[:d], z[d:]))
        # Stamped with the newest grasp's image stamp, or the node's clock before any grasp.
        stamp = (
            ros_messages.s_to_stamp(float(post.times_s[-1]))
            if post.n_grasps
            else self.get_clock().now().to_msg()
        )
        self._pub_trend_stamped.publish(
            ros_messages.trend_state_to_msg(
                Header(stamp=stamp), post.Z, post.cov, post.n_grasps, self._worker.since_reset
            )
        )

    def _publish_diagnostics(self, periodic: bool = False) -> None:
        """The status; ``periodic`` (the timer): the next period's counts start here."""
        rejected = self._rejections.snapshot()
        pending = self._worker.pending()
        self.stats.stalled_s = max(0.0, time.monotonic() - self._worker_seen) if pending else 0.0
        self._pub_diag.publish(
            status_array(
                self.get_name(),
                self.get_fully_qualified_name(),
                self.stats,
                rejected,
                since(rejected, self._period_start),
                self.get_clock().now().to_msg(),
            )
        )
        if periodic:
            self._period_start = rejected

    def close(self) -> None:
        """Stop the worker (it journals what is still queued) and close the journal."""
        self._deactivate()
        self._release()


FINAL_SPIN_S = 0.5
"""After the shutdown transition, spin this long so its answer reaches the caller, s."""


def main(args: list[str] | None = None) -> int:
    """Entry point (Jazzy form): spin until SIGINT/SIGTERM or the shutdown transition.

    Exit 1 if the node cannot start (autostart: its configure failed), else 0.
    """
    node: GraspWeightNode | None = None
    code = 0
    rosenv.use_fastdds_profile()  # before rclpy: loopback UDP, big SHM segments
    try:
        rclpy.init(args=args)
        node = GraspWeightNode()
        if node.autostart:
            node.configure_and_activate()
        else:
            node.get_logger().info('unconfigured: waiting for the configure transition')
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin_until_future_complete(node.finished)
        deadline = time.monotonic() + FINAL_SPIN_S
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=deadline - time.monotonic())
    except NodeStartError as e:
        rclpy.logging.get_logger(topics.NODE_NAME).fatal(f'cannot start: {e}')
        code = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if ok():
            raise
        # SIGINT/SIGTERM shut the context down while the executor was building its wait set
        # (rclpy raises RCLError 'context is not valid' then): a clean stop all the same.
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
