# mypy: disable-error-code="no-untyped-call"
"""``grasp_weight_node``: online grasp-weight prediction, depth choice and Trend re-estimation.

Topics, QoS, parameters and the grasp cycle are INTERFACE.md's. Threads:

- the executor thread (SingleThreadedExecutor) runs every callback: an image becomes a
  decision (:func:`engine.decide` with the newest Trend posterior; never waits for an update),
  published as ``grasp/weight_prediction`` then ``grasp/insertion_depth``; executed depths and
  weights are paired with decisions (:class:`GraspPairer`, event time = when the callback
  runs; the weight and executed-depth subscriptions are created before the image one, so
  when messages arrive together the cycle's order wins); a labelled grasp is queued for the
  worker;
- the Trend worker thread (:class:`engine.TrendWorker`) journals each labelled grasp (write,
  flush, fsync), counts it, applies it with ``TrendTracker.add``, publishes ``trend/state``
  and triggers a guard condition, on which the executor thread publishes ``/diagnostics``.
  ``labelled_grasps_total`` thus only counts grasps that are on disk.

Every rejected input is counted by reason and logged (throttled); none touches the Trend.
"""

from __future__ import annotations

import math
import sys
import time
import traceback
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
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.utilities import try_shutdown
from sensor_msgs.msg import Image
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import Trigger

from trendid_ros import rosenv
from trendid_ros.core.model import CheckpointError, GraspModel, TrackerConfig
from trendid_ros.core.model.errors import TrendDivergedError
from trendid_ros.core.pairing import GraspPairer, Rejection
from trendid_ros.core.session import ImageArray
from trendid_ros.nodes import convert, topics
from trendid_ros.nodes.convert import InputRejectedError
from trendid_ros.nodes.diagnostics import NodeStats, Rejections, status_array
from trendid_ros.nodes.engine import Decision, LabelledItem, TrendWorker, Update, decide
from trendid_ros.nodes.journal import Journal, JournalError
from trendid_ros.nodes.params import FIELDS, RANGE_MARGIN, NodeParams, descriptor, problems


class NodeStartError(RuntimeError):
    """The node cannot start (model file, state directory); the message says why."""


@dataclass(frozen=True)
class _Pending:
    """What a decision keeps until its weight comes: the image and its features."""

    image_mm: ImageArray
    feat: np.ndarray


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


class GraspWeightNode(Node):
    """The online predictor (module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(topics.NODE_NAME, **kwargs)
        torch.set_num_threads(1)
        self._rejections = Rejections(self.get_logger().warning)
        model_path = self._declare('model_path', NodeParams.model_path)
        self.model = _load_model(str(model_path))
        cfg = self.model.config
        self._model_range = (float(cfg.depth_min_mm), float(cfg.depth_max_mm))
        defaults = NodeParams().replace(
            model_path=model_path,
            depth_min_mm=self._model_range[0],
            depth_max_mm=self._model_range[1],
        )
        self.params = self._declare_all(defaults)
        """The parameters in force (replaced whole on a successful change)."""
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        self.stats = NodeStats(
            model=str(model_path),
            model_info=(
                f'trend_dim {cfg.trend_dim}, depths {cfg.depth_min_mm:g}-{cfg.depth_max_mm:g} '
                f'mm, input {cfg.input_px} px'
            ),
        )
        self._rng = np.random.default_rng(self.params.seed)
        self._pairer: GraspPairer[_Pending] = GraspPairer()
        self._last_stamp = -math.inf
        self._nll_sum = 0.0

        self._pub_prediction = self.create_publisher(
            Float64MultiArray, topics.PREDICTION, topics.EVENT_QOS
        )
        self._pub_depth = self.create_publisher(Float64, topics.INSERTION_DEPTH, topics.EVENT_QOS)
        self._pub_trend = self.create_publisher(Float64MultiArray, topics.TREND, topics.TREND_QOS)
        self._pub_diag = self.create_publisher(
            DiagnosticArray, topics.DIAGNOSTICS, topics.DIAGNOSTICS_QOS
        )

        self._journal = self._open_journal(self.params.state_dir)
        self._worker = TrendWorker(
            self.model,
            TrackerConfig(),
            self._on_update,
            self._on_error,
            self._journal,
            self._on_labelled,
        )
        self.stats.pending = self._worker.pending
        if self._journal is not None:
            self._refit(self._journal)
        self._publish_trend()

        # Creation order = processing order of messages that are ready together.
        self.create_subscription(
            Float64, topics.EXECUTED_DEPTH, self._on_executed_depth, topics.EVENT_QOS
        )
        weight_type = WrenchStamped if self.params.scale_msg_type == 'wrench' else Float64
        self.create_subscription(weight_type, topics.WEIGHT, self._on_weight, topics.EVENT_QOS)
        self.create_subscription(
            Image,
            topics.IMAGE,
            self._on_image,
            topics.image_qos(self.params.image_reliability == 'reliable'),
        )
        self.create_service(Trigger, topics.RESET_TREND, self._on_reset)
        self.create_timer(self.params.diagnostics_period_s, self._publish_diagnostics)
        self._diag_now = self.create_guard_condition(self._publish_diagnostics)
        self._worker.start()
        self.get_logger().info(
            f'ready: model {model_path} ({self.stats.model_info}), {self.params.num_candidates} '
            f'candidates in [{self.params.depth_min_mm:g}, {self.params.depth_max_mm:g}] mm, '
            f'policy {self.params.policy}, state_dir {self.params.state_dir or "(none)"}'
        )

    # -- parameters ---------------------------------------------------------------------------

    def _declare(self, name: str, default: Any) -> Any:
        """Declare one parameter; a bad start value is refused (logged) and the default kept."""
        try:
            return self.declare_parameter(name, default, descriptor(name)).value
        except (InvalidParameterValueException, InvalidParameterTypeException) as e:
            self.get_logger().error(f'parameter {name}: refused at start ({e}); using {default!r}')
            return self.declare_parameter(name, default, descriptor(name), True).value

    def _declare_all(self, defaults: NodeParams) -> NodeParams:
        values = {'model_path': defaults.model_path}
        for name in FIELDS:
            if name != 'model_path':
                values[name] = self._declare(name, getattr(defaults, name))
        p = defaults.replace(**values)
        for name, reason in problems(p, self._model_range).items():
            self.get_logger().error(
                f'parameter {name}: refused at start ({reason}); using {getattr(defaults, name)!r}'
            )
            p = p.replace(**{name: getattr(defaults, name)})
            self.set_parameters([Parameter(name, value=getattr(defaults, name))])
        bad = problems(p, self._model_range)
        if bad:  # e.g. only one depth bound reverted: revert both
            p = p.replace(depth_min_mm=defaults.depth_min_mm, depth_max_mm=defaults.depth_max_mm)
            self.set_parameters(
                [
                    Parameter('depth_min_mm', value=p.depth_min_mm),
                    Parameter('depth_max_mm', value=p.depth_max_mm),
                ]
            )
        return p

    def _check_parameters(self, changes: list[Parameter]) -> SetParametersResult:
        candidate = self.params.replace(**{c.name: c.value for c in changes if c.name in FIELDS})
        bad = problems(candidate, self._model_range)
        if bad:
            reason = '; '.join(bad.values())
            self.get_logger().warning(f'parameter change refused: {reason}')
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _apply_parameters(self, changes: list[Parameter]) -> None:
        self.params = self.params.replace(**{c.name: c.value for c in changes if c.name in FIELDS})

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
        """The Trend state from the journal's grasps since the last reset, as they were fed."""
        t0 = time.perf_counter()
        for g in journal.iter_since_reset():  # one image in memory at a time
            self._last_stamp = max(self._last_stamp, g.t_s)
            feat = self.model.features(g.image_mm[None])[0]
            try:
                update = self._worker.apply(LabelledItem(feat, g.depth_mm, g.weight_g, g.t_s))
            except Exception as e:  # as in the worker: state as before, counted, go on
                self._on_error(e)
                continue
            self._record(update)
        n = journal.count_since_reset
        self.stats.resumed = self.stats.labelled_total = n
        r = journal.report
        self.get_logger().info(
            f'journal {r.path}: {r.grasps} labelled grasps, {r.resets} resets; Trend state '
            f'refitted on the {n} since the last reset in {time.perf_counter() - t0:.2f} s'
        )

    # -- callbacks ----------------------------------------------------------------------------

    def _on_image(self, msg: Image) -> None:
        t0 = time.perf_counter()
        now = time.monotonic()
        try:
            image = convert.image_to_mm(msg)
            valid = float(np.isfinite(image).mean())
            if valid < max(self.params.min_valid_fraction, 1e-12):
                raise InputRejectedError(
                    'image_invalid',
                    f'{valid:.1%} valid pixels (min_valid_fraction '
                    f'{self.params.min_valid_fraction:g})',
                )
            stamp = convert.stamp_to_s(msg.header.stamp)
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
        self._publish_decision(d)
        self._last_stamp = stamp
        rejected = self._pairer.on_decision(now, d.depth_mm, _Pending(image, d.feat), stamp)
        self._pairer.drain_unpaired()
        if rejected is not None:
            self._rejections.reject(f'image_{rejected.reason.value}', 'cannot pair this image')
        self.stats.decisions += 1
        self.stats.decision_ms.append(1e3 * (time.perf_counter() - t0))

    def _publish_decision(self, d: Decision) -> None:
        self._pub_prediction.publish(convert.prediction_to_msg(d.depths_mm, d.mu_g, d.sigma_g))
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
        grams = convert.wrench_to_g(msg) if isinstance(msg, WrenchStamped) else float(msg.data)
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

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self._pairer = GraspPairer()
        self._last_stamp = -math.inf
        self._worker.reset()
        self.stats.resets += 1
        response.success = True
        response.message = 'Trend state reset for a new environment; journal kept'
        self.get_logger().info(response.message)
        return response

    # -- worker side --------------------------------------------------------------------------

    def _record(self, u: Update | None) -> None:
        s = self.stats
        if u is None:
            s.window, self._nll_sum, s.mean_nll, s.last_nll = 0, 0.0, math.nan, math.nan
            return
        s.updates += 1
        s.window = u.posterior.n_grasps
        s.last_update_wall_s = time.time()
        s.last_update_ms = 1e3 * u.seconds
        s.last_nll = u.nll
        self._nll_sum += u.nll
        s.mean_nll = self._nll_sum / u.since_reset

    def _on_update(self, u: Update | None) -> None:
        self._record(u)
        self._publish_trend()
        self._diag_now.trigger()  # diagnostics are built on the executor thread

    def _on_labelled(self) -> None:
        self.stats.labelled_total += 1

    def _on_error(self, e: Exception) -> None:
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
        z = np.asarray(self._worker.posterior.Z, dtype=np.float64)
        d = len(z) // 2
        self._pub_trend.publish(convert.trend_to_msg(z[:d], z[d:]))

    def _publish_diagnostics(self) -> None:
        self._pub_diag.publish(
            status_array(
                self.get_name(),
                self.stats,
                self._rejections.snapshot(),
                self.get_clock().now().to_msg(),
            )
        )

    def close(self) -> None:
        """Stop the worker (it journals what is still queued) and close the journal."""
        self._worker.stop()
        if self._journal is not None:
            self._journal.close()


def main(args: list[str] | None = None) -> int:
    """Entry point (Jazzy form): spin until SIGINT/SIGTERM; exit 1 if the node cannot start."""
    node: GraspWeightNode | None = None
    code = 0
    rosenv.use_fastdds_profile()  # before rclpy: loopback UDP, big SHM segments
    try:
        rclpy.init(args=args)
        node = GraspWeightNode()
        rclpy.spin(node)
    except NodeStartError as e:
        rclpy.logging.get_logger(topics.NODE_NAME).fatal(f'cannot start: {e}')
        code = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
