# mypy: disable-error-code="no-untyped-call"
"""Bag replay into a live ``grasp_weight_node``, with the online metrics of what it predicted.

Messages go out in the bag's log-time order with the recorded timing: message j is sent at
wall time start + (t_j - t_0) / rate (as fast as possible for rate 0), like ``ros2 bag
play``. The grasp cycle's order is kept whatever the rate: after each image the replayer
waits for the node's decision (``grasp/weight_prediction`` and ``grasp/insertion_depth``)
before it sends that cycle's executed depth and weight, and publishes the image again if no
decision came within ``decision_timeout_s``; after a labelled grasp's weight it waits for the
node's Trend update (its ``trend/state``, or a rollback counted in its ``/diagnostics``; at
most ``update_timeout_s``) before the next image, as a cell's grasp cycle does, so every
decision is made with the Trend of all the grasps before it, whatever the load on the
machine. With ``loops`` > 1 every later pass over a bag shifts its header stamps by its span
plus one mean gap between messages, so time never goes backwards for the node. Messages are
read from the bag as they are played.

Metrics, for each labelled grasp sent (a weight after a decided image): the node's
prediction at the executed depth, linearly interpolated between its K candidates, against the
recorded weight: MAE, Gaussian NLL and 90% coverage (:mod:`trendid_ros.core.metrics`).
Grasps seen = the increase of the node's ``labelled_grasps_total`` in ``/diagnostics``.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.interfaces import Qos
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError
from sensor_msgs.msg import Image
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import Trigger

from trendid_ros import rosenv
from trendid_ros.bagio import BagDamagedError, BagExistsError, BagTopicError
from trendid_ros.bagio.bag_messages import msgtype_of
from trendid_ros.bagio.jazzy_writer import JazzyWriter
from trendid_ros.bagio.layout import FLOAT64_TYPE, IMAGE_TYPE, TYPESTORE, WRENCH_TYPE, TopicConfig
from trendid_ros.bagio.reader import open_bag
from trendid_ros.core.metrics import Scores
from trendid_ros.nodes import ros_messages, topics
from trendid_ros.nodes.bag_qos import offered_qos
from trendid_ros.nodes.diagnostics import values_of
from trendid_ros.nodes.spinner import background_spinner

_TYPES: dict[str, Any] = {IMAGE_TYPE: Image, FLOAT64_TYPE: Float64, WRENCH_TYPE: WrenchStamped}

RECORDED = (
    (topics.PREDICTION, Float64MultiArray, 'std_msgs/msg/Float64MultiArray', topics.EVENT_QOS),
    (topics.INSERTION_DEPTH, Float64, FLOAT64_TYPE, topics.EVENT_QOS),
    (
        topics.TREND,
        Float64MultiArray,
        'std_msgs/msg/Float64MultiArray',
        topics.TREND_LISTENER_QOS,
    ),
    (
        topics.DIAGNOSTICS,
        DiagnosticArray,
        'diagnostic_msgs/msg/DiagnosticArray',
        topics.DIAGNOSTICS_QOS,
    ),
)
"""What ``--record`` records of the node's output: topic, type, type name, QoS."""


class ReplayError(RuntimeError):
    """The replay cannot go on (no node, no answer); the message says what is missing."""


@dataclass(frozen=True)
class ReplayConfig:
    """How to replay."""

    rate: float = 1.0
    """Speed factor of the recorded timing; 0: as fast as the cycle order allows."""
    loops: int = 1
    """Passes over the bags (each pass plays every bag)."""
    decision_timeout_s: float = 5.0
    """Publish an image again when no decision came within this, s."""
    update_timeout_s: float = 30.0
    """Longest wait for the node's Trend update (or its rollback, as its diagnostics report
    it) after a labelled grasp's weight, s."""
    image_retries: int = 3
    """Publishes of one image before it counts as undecided."""
    discovery_timeout_s: float = 30.0
    """How long to wait for the node's topics to match, s."""
    settle_timeout_s: float = 20.0
    """How long to wait at the end for the node to report every labelled grasp, s."""
    reset_between_bags: bool = True
    """Call the node's ``~/reset_trend`` before each bag pass after the first: a bag (and
    each repeat of it) starts from its environment's first state."""
    topics: TopicConfig = field(default_factory=TopicConfig)
    """Topics the replay publishes to: the node's (remap the node when a cell renames them)."""
    bag_topics: TopicConfig | None = None
    """Topic names and scale type as recorded in the bags; None: the same as ``topics``."""


@dataclass
class GraspRecord:
    """One labelled grasp sent, with what the node predicted before its weight."""

    bag: str
    """Bag name."""
    stamp_s: float
    """Image header stamp as sent, s."""
    depth_mm: float
    """Executed depth sent (the node's own depth when the bag has none), mm."""
    weight_g: float
    """Recorded weight, g."""
    mean_g: float
    """Predicted mean at depth_mm (NaN: no decision), g."""
    std_g: float
    """Predicted std at depth_mm, g."""
    decided_mm: float
    """Depth the node chose, mm."""


@dataclass
class ReplayReport:
    """Outcome of a replay."""

    grasps: list[GraspRecord] = field(default_factory=list)
    """Every labelled grasp sent, in order."""
    images_sent: int = 0
    """Images sent (not counting repeats)."""
    images_undecided: int = 0
    """Images the node did not answer after every retry."""
    image_repeats: int = 0
    """Images published again after a decision timeout."""
    labelled_grasps_seen: int = 0
    """Labelled grasps the node reported (diagnostics) during the replay."""
    trend_updates_seen: int = 0
    """Trend updates the node reported during the replay."""
    trend_messages: int = 0
    """``trend/state`` messages received."""
    bag_seconds: float = 0.0
    """Recorded duration replayed (log time, all passes), s."""
    wall_seconds: float = 0.0
    """Wall time of the replay, s."""
    round_trip_ms: list[float] = field(default_factory=list)
    """Image sent -> both decision messages received (over DDS), ms, per decided image."""
    interrupted: bool = False
    """True if a KeyboardInterrupt ended the replay early."""
    partial_bag_s: float = 0.0
    """Recorded time played of the bag pass in progress, s."""

    @property
    def labelled_grasps_sent(self) -> int:
        """Weights sent after a decided image."""
        return len(self.grasps)

    def scores(self) -> Scores | None:
        """MAE, NLL, coverage90 over the grasps with a prediction (None if none)."""
        rows = [g for g in self.grasps if math.isfinite(g.mean_g) and g.std_g > 0]
        if not rows:
            return None
        y = np.array([g.weight_g for g in rows])
        return Scores.of(y, np.array([g.mean_g for g in rows]), np.array([g.std_g for g in rows]))

    def as_dict(self) -> dict[str, Any]:
        """Plain numbers (the ``--out`` JSON)."""
        s = self.scores()
        lat = np.array(self.round_trip_ms) if self.round_trip_ms else np.array([math.nan])
        return {
            'labelled_grasps_sent': self.labelled_grasps_sent,
            'labelled_grasps_seen': self.labelled_grasps_seen,
            'trend_updates_seen': self.trend_updates_seen,
            'images_sent': self.images_sent,
            'images_undecided': self.images_undecided,
            'image_repeats': self.image_repeats,
            'bag_seconds': self.bag_seconds,
            'wall_seconds': self.wall_seconds,
            'realtime_factor': self.bag_seconds / self.wall_seconds if self.wall_seconds else 0.0,
            'round_trip_ms_p50': float(np.percentile(lat, 50)),
            'round_trip_ms_p99': float(np.percentile(lat, 99)),
            **(s.as_dict() if s else {'mae_g': math.nan, 'nll': math.nan, 'coverage90': math.nan}),
        }


@dataclass(frozen=True)
class BagMessage:
    """One message of a bag, deserialized for rclpy."""

    kind: str
    """``image``, ``executed`` or ``weight``."""
    t_ns: int
    """Log time, ns."""
    msg: Any
    """The rclpy message."""


class BagSource:
    """One session bag to replay: checked when made, its messages streamed on each pass."""

    def __init__(self, path: Path, tc: TopicConfig) -> None:
        """Open the bag and check its cycle topics (BagError subclasses name the problem)."""
        self.path = Path(path)
        self.name = self.path.name.removesuffix('.mcap')
        """Bag name."""
        self._kinds = {tc.image: 'image', tc.executed_depth: 'executed', tc.weight: 'weight'}
        reader = self._open()
        try:
            present = {c.topic: c.msgtype for c in reader.connections if c.topic in self._kinds}
            in_bag = sorted({c.topic for c in reader.connections})
        finally:
            reader.close()
        for topic in (tc.image, tc.weight):
            if topic not in present:
                raise BagTopicError(
                    f'{self.path}: topic {topic} is missing (topics in the bag: {in_bag})'
                )
        expected = {
            tc.image: IMAGE_TYPE,
            tc.executed_depth: FLOAT64_TYPE,
            tc.weight: msgtype_of(tc.scale_msg_type),
        }
        for topic, msgtype in present.items():
            if msgtype != expected[topic]:
                hint = ''
                if topic == tc.weight and msgtype in (FLOAT64_TYPE, WRENCH_TYPE):
                    hint = f' (scale type {"wrench" if msgtype == WRENCH_TYPE else "float64"}?)'
                raise BagTopicError(
                    f'{self.path}: topic {topic} carries {msgtype}, expected '
                    f'{expected[topic]}{hint}'
                )
        self.weight_type = present[tc.weight]
        """Message type name on the weight topic."""

    def _open(self) -> Reader:
        return open_bag(self.path)

    def messages(self) -> Iterator[BagMessage]:
        """The cycle messages in log-time order, read as they are played."""
        reader = self._open()
        try:
            conns = [c for c in reader.connections if c.topic in self._kinds]
            for conn, t_ns, raw in reader.messages(connections=conns):
                msg = deserialize_message(raw, _TYPES[conn.msgtype])
                yield BagMessage(self._kinds[conn.topic], t_ns, msg)
        except (ReaderError, OSError, EOFError) as e:
            raise BagDamagedError(f'{self.path}: damaged bag: {e}') from e
        finally:
            reader.close()


def _shift(stamp: Any, ns: int) -> Any:
    total = int(stamp.sec) * 10**9 + int(stamp.nanosec) + ns
    return type(stamp)(sec=total // 10**9, nanosec=total % 10**9)


class _Recorder:
    """Raw CDR of received and sent messages into a new MCAP bag (thread-safe).

    Each topic's connection carries the QoS profiles its publishers offer (``qos_of``, asked
    at the topic's first message), as rosbag2 records them.
    """

    def __init__(self, path: Path, qos_of: Callable[[str], list[Qos]]) -> None:
        if path.exists():
            raise BagExistsError(f'{path}: exists already, not overwriting')
        self._writer = JazzyWriter(path)
        self._writer.open()
        self._qos_of = qos_of
        self._conns: dict[str, Any] = {}
        self._lock = threading.Lock()

    def write(self, topic: str, msgtype: str, raw: bytes) -> None:
        with self._lock:
            if topic not in self._conns:
                self._conns[topic] = self._writer.add_connection(
                    topic, msgtype, typestore=TYPESTORE, offered_qos_profiles=self._qos_of(topic)
                )
            self._writer.write(self._conns[topic], time.time_ns(), raw)

    def close(self) -> None:
        with self._lock:
            self._writer.close()


class Replayer(Node):
    """Publishes bag messages into the cell topics and listens to the node's answers."""

    def __init__(
        self,
        cfg: ReplayConfig,
        weight_type: str = FLOAT64_TYPE,
        record: Path | None = None,
        node_name: str = topics.NODE_NAME,
        **kwargs: Any,
    ) -> None:
        super().__init__('trendid_replay', **kwargs)
        self.cfg = cfg
        tc = cfg.topics
        self._node_name = node_name
        self._recorder = (
            _Recorder(record, lambda topic: offered_qos(self, topic))
            if record is not None
            else None
        )
        self._cv = threading.Condition()
        self._predictions: list[np.ndarray] = []
        self._depths: list[float] = []
        self._diag: dict[str, str] | None = None
        self._trend_count = 0
        self._weight_type = weight_type
        self._pub_image = self.create_publisher(Image, tc.image, topics.PUBLISHER_IMAGE_QOS)
        self._pub_exec = self.create_publisher(Float64, tc.executed_depth, topics.EVENT_QOS)
        self._pub_weight = self.create_publisher(_TYPES[weight_type], tc.weight, topics.EVENT_QOS)
        self._sent_types = {
            'image': (tc.image, IMAGE_TYPE, self._pub_image),
            'executed': (tc.executed_depth, FLOAT64_TYPE, self._pub_exec),
            'weight': (tc.weight, weight_type, self._pub_weight),
        }
        handlers: dict[str, Callable[[Any], None]] = {
            topics.PREDICTION: self._on_prediction,
            topics.INSERTION_DEPTH: self._on_depth,
            topics.TREND: self._on_trend,
            topics.DIAGNOSTICS: self._on_diagnostics,
        }
        self._subs = {}
        for topic, msg_type, type_name, qos in RECORDED:
            self._subs[topic] = self.create_subscription(
                msg_type,
                topic,
                self._raw_handler(topic, msg_type, type_name, handlers[topic]),
                qos,
                raw=True,
            )
        self._reset = self.create_client(Trigger, f'/{node_name}/reset_trend')
        self._on_grasp: Callable[[int, GraspRecord], None] | None = None

    def _raw_handler(
        self, topic: str, msg_type: Any, type_name: str, handle: Callable[[Any], None]
    ) -> Callable[[bytes], None]:
        name = self.resolve_topic_name(topic)

        def on_raw(raw: bytes) -> None:
            if self._recorder is not None:
                self._recorder.write(name, type_name, raw)
            msg = deserialize_message(raw, msg_type)
            with self._cv:
                handle(msg)
                self._cv.notify_all()

        return on_raw

    def _on_prediction(self, msg: Float64MultiArray) -> None:
        self._predictions.append(ros_messages.prediction_from_msg(msg))

    def _on_depth(self, msg: Float64) -> None:
        self._depths.append(float(msg.data))

    def _on_trend(self, msg: Float64MultiArray) -> None:
        self._trend_count += 1

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        values = values_of(msg, self._node_name)
        if values is not None:
            self._diag = values

    def _wait(self, ready: Callable[[], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while not ready():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(min(left, 0.05))
        return True

    def wait_for_predictor(self) -> None:
        """Block until the node's subscriptions and publishers match ours (ReplayError if not)."""

        def matched() -> bool:
            return (
                self._pub_image.get_subscription_count() > 0
                and self._pub_weight.get_subscription_count() > 0
                and self._subs[topics.INSERTION_DEPTH].get_publisher_count() > 0
                and self._subs[topics.PREDICTION].get_publisher_count() > 0
                and self._diag is not None
            )

        if not self._wait(matched, self.cfg.discovery_timeout_s):
            raise ReplayError(
                f'no grasp_weight_node ({self._node_name}) answered on {self.cfg.topics.image} '
                f'within {self.cfg.discovery_timeout_s:g} s: start one (grasp_weight_node '
                '--ros-args -p model_path:=...) or pass --model to let replay start it'
            )

    def _rolled_back(self) -> int:
        """Updates the node rolled back (they publish no trend/state), per its diagnostics."""
        return int((self._diag or {}).get('rejected.trend_update_rolled_back', '0'))

    def _counter(self, key: str) -> int:
        with self._cv:
            return int((self._diag or {}).get(key, '0'))

    def _send(self, kind: str, msg: Any) -> None:
        topic, type_name, pub = self._sent_types[kind]
        pub.publish(msg)
        if self._recorder is not None:
            self._recorder.write(topic, type_name, serialize_message(msg))

    def reset_trend(self) -> None:
        """Call the node's ``~/reset_trend`` and wait for the answer."""
        if not self._reset.wait_for_service(timeout_sec=self.cfg.discovery_timeout_s):
            raise ReplayError(f'service /{self._node_name}/reset_trend is not available')
        future = self._reset.call_async(Trigger.Request())
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        if not done.wait(self.cfg.decision_timeout_s):
            raise ReplayError(f'/{self._node_name}/reset_trend did not answer')

    def _decide(self, msg: Image, report: ReplayReport) -> tuple[np.ndarray, float] | None:
        """Send an image until the node answers; its (K, 3) prediction and chosen depth."""
        for attempt in range(self.cfg.image_retries):
            with self._cv:
                n_pred, n_depth = len(self._predictions), len(self._depths)
            t0 = time.perf_counter()
            self._send('image', msg)
            if attempt:
                report.image_repeats += 1

            def answered(n_pred: int = n_pred, n_depth: int = n_depth) -> bool:
                return len(self._predictions) > n_pred and len(self._depths) > n_depth

            if self._wait(answered, self.cfg.decision_timeout_s):
                report.round_trip_ms.append(1e3 * (time.perf_counter() - t0))
                with self._cv:
                    return self._predictions[-1], self._depths[-1]
        return None

    def play(
        self,
        bags: list[BagSource],
        on_grasp: Callable[[int, GraspRecord], None] | None = None,
    ) -> ReplayReport:
        """Play every bag ``loops`` times (module docstring); the report.

        ``on_grasp(i, record)`` runs after each labelled grasp is sent. A KeyboardInterrupt
        ends the playing early; the report then covers what was sent.
        """
        report = ReplayReport()
        self._on_grasp = on_grasp
        self.wait_for_predictor()
        seen0 = self._counter('labelled_grasps_total')
        updates0 = self._counter('trend_updates')
        trend0 = self._trend_count
        wall0 = time.monotonic()
        shifts = [0] * len(bags)  # header stamp shift of each bag's next pass, ns
        try:
            for _ in range(self.cfg.loops):
                for i, bag in enumerate(bags):
                    if report.images_sent and self.cfg.reset_between_bags:
                        self.reset_trend()  # each pass over a bag starts its environment anew
                    span_ns, count = self._play_bag(bag, shifts[i], wall0, report)
                    report.bag_seconds += span_ns / 1e9
                    shifts[i] += span_ns + span_ns // max(count - 1, 1)
        except KeyboardInterrupt:
            report.interrupted = True
            report.bag_seconds += report.partial_bag_s
        # The node reports every labelled grasp it paired and each Trend update it applied.
        sent = report.labelled_grasps_sent

        def settled() -> bool:
            d = self._diag or {}
            seen = int(d.get('labelled_grasps_total', '0')) - seen0
            return seen >= sent and int(d.get('trend_updates', '0')) - updates0 >= seen

        self._wait(settled, self.cfg.settle_timeout_s)
        report.wall_seconds = time.monotonic() - wall0
        report.labelled_grasps_seen = self._counter('labelled_grasps_total') - seen0
        report.trend_updates_seen = self._counter('trend_updates') - updates0
        report.trend_messages = self._trend_count - trend0
        return report

    def _play_bag(
        self, bag: BagSource, shift_ns: int, wall0: float, report: ReplayReport
    ) -> tuple[int, int]:
        """One pass over a bag; its span (first to last message, ns) and message count."""
        t0: int | None = None
        t_last = count = 0
        decision: tuple[np.ndarray, float] | None = None
        executed = math.nan
        stamp = math.nan
        for m in bag.messages():
            t0 = m.t_ns if t0 is None else t0
            t_last, count = m.t_ns, count + 1
            report.partial_bag_s = (m.t_ns - t0) / 1e9
            if self.cfg.rate > 0:
                due = wall0 + (report.bag_seconds + report.partial_bag_s) / self.cfg.rate
                time.sleep(max(0.0, due - time.monotonic()))
            msg = m.msg
            if shift_ns and hasattr(msg, 'header'):
                msg.header.stamp = _shift(msg.header.stamp, shift_ns)
            if m.kind == 'image':
                report.images_sent += 1
                stamp = ros_messages.stamp_to_s(msg.header.stamp)
                executed = math.nan
                decision = self._decide(msg, report)
                if decision is None:
                    report.images_undecided += 1
            elif m.kind == 'executed':
                executed = float(msg.data)
                self._send('executed', msg)
            else:
                with self._cv:
                    updates, rolled_back = self._trend_count, self._rolled_back()
                self._send('weight', msg)
                if decision is None:
                    continue  # no decision to pair with: not a labelled grasp for the node
                rows, chosen = decision
                depth = executed if math.isfinite(executed) else chosen
                mean, std = interpolate_prediction(rows, depth)
                grams = (
                    ros_messages.wrench_to_g(msg) if isinstance(msg, WrenchStamped) else msg.data
                )
                record = GraspRecord(bag.name, stamp, depth, float(grams), mean, std, chosen)
                report.grasps.append(record)
                if self._on_grasp is not None:
                    self._on_grasp(len(report.grasps), record)
                decision = None

                def updated(n: int = updates, r: int = rolled_back) -> bool:
                    return self._trend_count > n or self._rolled_back() > r

                self._wait(updated, self.cfg.update_timeout_s)
        report.partial_bag_s = 0.0
        return (t_last - t0 if t0 is not None else 0), count

    def close(self) -> None:
        """Finish the recording, if any."""
        if self._recorder is not None:
            self._recorder.close()


def interpolate_prediction(rows: np.ndarray, depth_mm: float) -> tuple[float, float]:
    """(mean_g, std_g) at ``depth_mm``, linear between K x 3 rows (nearest row outside)."""
    d = rows[:, 0]
    return float(np.interp(depth_mm, d, rows[:, 1])), float(np.interp(depth_mm, d, rows[:, 2]))


def grasp_line(i: int, g: GraspRecord) -> str:
    """One line for a labelled grasp: depth, prediction before the weight, weight, error."""
    return (
        f'{i:4d} {g.bag}: depth {g.depth_mm:5.1f} mm  predicted {g.mean_g:6.2f} +- '
        f'{g.std_g:5.2f} g  weighed {g.weight_g:6.2f} g  error {g.weight_g - g.mean_g:+6.2f} g'
    )


def run_replay(
    paths: list[Path],
    cfg: ReplayConfig,
    record: Path | None = None,
    on_grasp: Callable[[int, GraspRecord], None] | None = None,
) -> ReplayReport:
    """Check the bags, start rclpy, play them into the running node, shut rclpy down.

    rclpy is initialised without its signal handlers, so a Ctrl-C ends the playing (the
    report covers what was sent) instead of tearing the context down mid-way.
    """
    bags = [BagSource(Path(p), cfg.bag_topics or cfg.topics) for p in paths]
    weight_types = {b.weight_type for b in bags}
    if len(weight_types) > 1:
        raise BagTopicError(f'the bags mix weight types {sorted(weight_types)}')
    rosenv.use_fastdds_profile()  # before rclpy, also when playing into a node already running
    with background_spinner() as spinner:
        node = Replayer(cfg, weight_types.pop(), record, context=spinner.context)
        spinner.add(node)
        spinner.start()
        try:
            return node.play(bags, on_grasp)
        finally:
            node.close()
