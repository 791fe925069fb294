# mypy: disable-error-code="no-untyped-call"
"""Bag replay into a live ``grasp_weight_node``, with the online metrics of what it predicted.

Messages go out in the bag's log-time order with the recorded timing: message j at wall time
start + (t_j - t_0) / rate (as fast as possible for rate 0), like ``ros2 bag play``; when the
replay falls behind (it waited for the node), the rest of the schedule moves later, so the
recorded gaps are never squeezed. With ``loops`` > 1 every later pass over a bag shifts its
header stamps by its span plus one mean gap, so time never goes backwards for the node.
Messages are read from the bag as they are played. The grasp cycle's order (each image waits
for the node's decision or refusal, each labelled weight for its Trend update, each executed
depth and region of interest until the node's reader has it: `topics.publish_in_order`), which
prediction a grasp is scored with (the node's pairing rule: `GraspPairer` fed in send order,
the scale through `ScaleFeed`), and how a refused image or a node that exits ends the replay:
docs/TOOLS.md (``trendid replay``). Scores: MAE, Gaussian NLL and 90% coverage
(`core.metrics`) of the prediction at the executed depth, interpolated between the K
candidates; grasps seen = the increase of the node's ``labelled_grasps_total``.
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
from rosbags.rosbag2.errors import ReaderError
from sensor_msgs.msg import Image, RegionOfInterest
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import Trigger

from trendid_ros import rosenv
from trendid_ros.bagio import BagDamagedError, BagExistsError, BagTopicError
from trendid_ros.bagio.jazzy_writer import JazzyWriter
from trendid_ros.bagio.layout import (
    DIAGNOSTICS_TYPE,
    FLOAT64_TYPE,
    IMAGE_TYPE,
    MULTIARRAY_TYPE,
    ROI_TYPE,
    TYPESTORE,
    WRENCH_TYPE,
    TopicConfig,
)
from trendid_ros.bagio.reader import open_bag, topic_problems
from trendid_ros.core.metrics import Scores
from trendid_ros.core.pairing import GraspPairer, LabelledGrasp, Reject
from trendid_ros.core.scale import ScaleMode, SettleConfig
from trendid_ros.core.scale_feed import ScaleFeed
from trendid_ros.nodes import ros_messages, topics
from trendid_ros.nodes.bag_qos import offered_qos
from trendid_ros.nodes.diagnostics import values_of
from trendid_ros.nodes.spinner import background_spinner

_TYPES: dict[str, Any] = {
    IMAGE_TYPE: Image,
    FLOAT64_TYPE: Float64,
    WRENCH_TYPE: WrenchStamped,
    ROI_TYPE: RegionOfInterest,
}

RECORDED = (
    (topics.PREDICTION, Float64MultiArray, MULTIARRAY_TYPE, topics.EVENT_QOS),
    (topics.INSERTION_DEPTH, Float64, FLOAT64_TYPE, topics.EVENT_QOS),
    (topics.TREND, Float64MultiArray, MULTIARRAY_TYPE, topics.TREND_LISTENER_QOS),
    (topics.DIAGNOSTICS, DiagnosticArray, DIAGNOSTICS_TYPE, topics.DIAGNOSTICS_QOS),
)
"""What ``--record`` records of the node's output: topic, type, type name, QoS."""

LATE_S = 0.005
"""Falling behind the schedule by more than this moves the rest of it later, s."""

_DECIDED_REJECTIONS = frozenset(
    f'rejected.image_{r.value}' for r in Reject if r is not Reject.TIME_BACKWARDS
)
"""Image rejections the node counts after it decided (its pairer's): not a refused image."""


class ReplayError(RuntimeError):
    """The replay cannot go on (no node, no answer); the message says what is missing."""


class NodeExitedError(ReplayError):
    """The node went away during the replay; the message says how."""


@dataclass(frozen=True)
class ReplayConfig:
    """How to replay."""

    rate: float = 1.0
    """Speed factor of the recorded timing; 0: as fast as the cycle order allows."""
    loops: int = 1
    """Passes over the bags (each pass plays every bag)."""
    decision_timeout_s: float = 5.0
    """Publish an image again when neither a decision nor a rejection came within this, s."""
    update_timeout_s: float = 30.0
    """Longest wait for the node's Trend update (or its rollback, as its diagnostics report
    it) after a labelled grasp's weight, s."""
    image_retries: int = 3
    """Publishes of one image before it counts as undecided."""
    max_rejected_in_a_row: int = 20
    """End the replay (ReplayError with the node's reason) after this many images in a row
    that the node rejected; 0: never."""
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
    scale_mode: ScaleMode = 'per_grasp'
    """How the bags' scale publishes (the node's ``scale_mode``): a message per grasp, or a
    stream whose settled steps are the weights."""
    settle: SettleConfig = field(default_factory=SettleConfig)
    """The settle rule of a stream: the node's (``scale_settle_*`` parameters)."""


@dataclass
class GraspRecord:
    """One labelled grasp sent, with the prediction the node made for its image."""

    bag: str
    """Bag name."""
    stamp_s: float
    """Header stamp of the image the grasp pairs with, as sent, s."""
    depth_mm: float
    """Executed depth sent (the node's own depth when the bag has none), mm."""
    weight_g: float
    """Recorded weight (stream: the settled step), g."""
    mean_g: float
    """Predicted mean at depth_mm, g."""
    std_g: float
    """Predicted std at depth_mm, g."""
    decided_mm: float
    """Depth the node chose for that image, mm."""


@dataclass
class ReplayReport:
    """Outcome of a replay."""

    grasps: list[GraspRecord] = field(default_factory=list)
    """Every labelled grasp sent, in order."""
    images_sent: int = 0
    """Images sent (not counting repeats)."""
    images_undecided: int = 0
    """Images the node neither answered nor rejected after every retry."""
    images_rejected: int = 0
    """Images the node rejected (its ``/diagnostics`` counted them)."""
    rejected_reasons: dict[str, int] = field(default_factory=dict)
    """The node's reasons for the rejected images (``image_roi_scale``, ...), counts."""
    image_repeats: int = 0
    """Images published again after a decision timeout."""
    weights_unpaired: dict[str, int] = field(default_factory=dict)
    """Scale messages that labelled no grasp, by reason (a pairing reason, or ``step_*`` of a
    stream's steps that are no grasp), as the node counts them."""
    scale_samples: int = 0
    """Scale messages sent."""
    labelled_grasps_seen: int = 0
    """Labelled grasps the node reported (diagnostics) during the replay."""
    trend_updates_seen: int = 0
    """Trend updates the node reported during the replay."""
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
    bag_seconds_total: float = 0.0
    """Recorded duration the replay will play (every pass), s (inf: until interrupted)."""

    @property
    def labelled_grasps_sent(self) -> int:
        """Labelled grasps sent: weights the pairing rule gives a decided image."""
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
            'images_rejected': self.images_rejected,
            'rejected_reasons': dict(sorted(self.rejected_reasons.items())),
            'image_repeats': self.image_repeats,
            'scale_samples': self.scale_samples,
            'weights_unpaired': dict(sorted(self.weights_unpaired.items())),
            'bag_seconds': self.bag_seconds,
            'wall_seconds': self.wall_seconds,
            'realtime_factor': self.bag_seconds / self.wall_seconds if self.wall_seconds else 0.0,
            'round_trip_ms_p50': float(np.percentile(lat, 50)),
            'round_trip_ms_p99': float(np.percentile(lat, 99)),
            **(s.as_dict() if s else {'mae_g': math.nan, 'nll': math.nan, 'coverage90': math.nan}),
        }


@dataclass(frozen=True)
class ImageRejection:
    """An image the node refused, as its ``/diagnostics`` reported it."""

    index: int
    """Images sent so far in this replay (1 = the first)."""
    stamp_s: float
    """Its header stamp as sent, s."""
    reasons: dict[str, int]
    """The rejection counts it added (``image_roi_scale``: 1, ...)."""
    detail: str
    """The node's ``last_rejection`` (``reason: detail``; empty where it publishes none)."""

    def line(self) -> str:
        """One line for the terminal."""
        why = ', '.join(self.reasons)
        more = f' ({self.detail})' if self.detail else ''
        return f'image {self.index} (stamp {self.stamp_s:.3f} s) rejected by the node: {why}{more}'


@dataclass(frozen=True)
class BagMessage:
    """One message of a bag, deserialized for rclpy."""

    kind: str
    """``image``, ``executed``, ``weight`` or ``roi``."""
    t_ns: int
    """Log time, ns."""
    msg: Any
    """The rclpy message."""


class BagSource:
    """One session bag to replay: checked when made, its messages streamed on each pass."""

    def __init__(self, path: Path, tc: TopicConfig) -> None:
        """Open the bag and check its cycle topics (BagError subclasses name the problems)."""
        self.path = Path(path)
        self.name = self.path.name.removesuffix('.mcap').removesuffix('.db3')
        """Bag name."""
        cycle = tc.cycle_topics()
        self._kinds = {topic: kind for topic, (kind, _) in cycle.items()}
        reader = open_bag(self.path)
        try:
            wanted = {topic: msgtype for topic, (_, msgtype) in cycle.items()}
            problems = topic_problems(reader, wanted, optional={tc.executed_depth, tc.roi})
            self.duration_s = reader.duration / 1e9 if reader.message_count else 0.0
            """Recorded span, s."""
        finally:
            reader.close()
        if problems:
            raise BagTopicError(f'{self.path}: {"; ".join(problems)}')
        self.weight_type = tc.weight_type
        """Message type name on the weight topic."""

    def messages(self) -> Iterator[BagMessage]:
        """The cycle messages in log-time order, read as they are played."""
        reader = open_bag(self.path)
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


@dataclass(frozen=True)
class _Decided:
    """The node's decision for one image."""

    rows: np.ndarray
    """(K, 3) depth_mm, mean_g, std_g."""
    chosen_mm: float
    """Its chosen depth, mm."""
    stamp_s: float
    """The image's header stamp, s."""


@dataclass
class _Cycle:
    """The replay's copy of the node's pairing state (reset with the node's Trend)."""

    feed: ScaleFeed
    pairer: GraspPairer[_Decided] = field(default_factory=GraspPairer)
    clock_s: float = -math.inf

    def tick(self, t_s: float) -> float:
        """The pairer's clock for a message played at t_s: strictly increasing, send order."""
        self.clock_s = max(t_s, self.clock_s + 1e-6)
        return self.clock_s


Progress = Callable[['ReplayReport'], None]
"""Called after each message with the report so far (``bag_seconds + partial_bag_s``)."""


class Replayer(Node):
    """Publishes bag messages into the cell topics and listens to the node's answers."""

    def __init__(
        self,
        cfg: ReplayConfig,
        weight_type: str = FLOAT64_TYPE,
        record: Path | None = None,
        node_name: str = topics.NODE_NAME,
        node_exited: Callable[[], str | None] | None = None,
        **kwargs: Any,
    ) -> None:
        """``node_exited``: says how the node's process ended (None while it runs)."""
        super().__init__('trendid_replay', **kwargs)
        self.cfg = cfg
        tc = cfg.topics
        self._node_name = node_name
        self._node_exited = node_exited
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
        self._matched = False
        self._weight_type = weight_type
        self._pub_image = self.create_publisher(Image, tc.image, topics.PUBLISHER_IMAGE_QOS)
        ordered = topics.ORDERED_EVENT_QOS  # each reaches the node before what follows it
        self._pub_exec = self.create_publisher(Float64, tc.executed_depth, ordered)
        weight_qos = topics.SCALE_STREAM_QOS if cfg.scale_mode == 'stream' else topics.EVENT_QOS
        self._pub_weight = self.create_publisher(_TYPES[weight_type], tc.weight, weight_qos)
        self._pub_roi = self.create_publisher(RegionOfInterest, topics.ROI, ordered)
        self._sent_types = {
            'image': (tc.image, IMAGE_TYPE, self._pub_image),
            'executed': (tc.executed_depth, FLOAT64_TYPE, self._pub_exec),
            'weight': (tc.weight, weight_type, self._pub_weight),
            'roi': (topics.ROI, ROI_TYPE, self._pub_roi),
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
        self._on_rejected: Callable[[ImageRejection], None] | None = None
        self._on_progress: Progress | None = None
        self._lag_s = 0.0
        self._rejected_run = 0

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

    def _gone(self) -> str | None:
        """How the node went away (None: it is there)."""
        if self._node_exited is not None:
            why = self._node_exited()
            if why is not None:
                return why
        if self._matched and self._subs[topics.INSERTION_DEPTH].get_publisher_count() == 0:
            return (
                f'the node ({self._node_name}) went away: nothing publishes '
                f'{topics.INSERTION_DEPTH} any more'
            )
        return None

    def _wait(self, ready: Callable[[], bool], timeout_s: float) -> bool:
        """Wait for ``ready`` (False after timeout_s); NodeExitedError if the node goes."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while not ready():
                why = self._gone()
                if why is not None:
                    raise NodeExitedError(why)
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
        self._matched = True

    def _rolled_back(self) -> int:
        """Updates the node rolled back (they publish no trend/state), per its diagnostics."""
        return int((self._diag or {}).get('rejected.trend_update_rolled_back', '0'))

    def _counter(self, key: str) -> int:
        with self._cv:
            return int((self._diag or {}).get(key, '0'))

    def _image_rejections(self) -> dict[str, int]:
        """The node's counts of refused images, by ``rejected.image_*`` key (under the lock)."""
        d = self._diag or {}
        return {
            k: int(v)
            for k, v in d.items()
            if k.startswith('rejected.image_') and k not in _DECIDED_REJECTIONS
        }

    def _send(self, kind: str, msg: Any) -> None:
        topic, type_name, pub = self._sent_types[kind]
        if kind in ('executed', 'roi'):  # the node has it before the weight (image) after it
            if not topics.publish_in_order(
                pub, msg, self.cfg.decision_timeout_s, lambda: self._gone() is not None
            ):
                why = self._gone()
                if why is not None:
                    raise NodeExitedError(why)
        else:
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

    def _decide(self, msg: Image, report: ReplayReport) -> _Decided | None:
        """Send an image until the node answers or refuses it; its decision (None if none)."""
        stamp = ros_messages.stamp_to_s(msg.header.stamp)
        with self._cv:
            refused0 = self._image_rejections()
        for attempt in range(self.cfg.image_retries):
            with self._cv:
                n_pred, n_depth = len(self._predictions), len(self._depths)
            t0 = time.perf_counter()
            self._send('image', msg)
            if attempt:
                report.image_repeats += 1

            def decided(n_pred: int = n_pred, n_depth: int = n_depth) -> bool:
                return len(self._predictions) > n_pred and len(self._depths) > n_depth

            def answered() -> bool:
                return decided() or self._image_rejections() != refused0

            if not self._wait(answered, self.cfg.decision_timeout_s):
                continue
            with self._cv:
                if decided():
                    report.round_trip_ms.append(1e3 * (time.perf_counter() - t0))
                    self._rejected_run = 0
                    return _Decided(self._predictions[-1], self._depths[-1], stamp)
                refused = {
                    k.removeprefix('rejected.'): n - refused0.get(k, 0)
                    for k, n in self._image_rejections().items()
                    if n > refused0.get(k, 0)
                }
                detail = (self._diag or {}).get('last_rejection', '')
            self._refused(ImageRejection(report.images_sent, stamp, refused, detail), report)
            return None
        report.images_undecided += 1
        return None

    def _refused(self, r: ImageRejection, report: ReplayReport) -> None:
        report.images_rejected += 1
        for reason, n in r.reasons.items():
            report.rejected_reasons[reason] = report.rejected_reasons.get(reason, 0) + n
        if self._on_rejected is not None:
            self._on_rejected(r)
        self._rejected_run += 1
        limit = self.cfg.max_rejected_in_a_row
        if limit and self._rejected_run >= limit:
            raise ReplayError(
                f'the node rejected {self._rejected_run} images in a row, the last one: '
                f'{", ".join(r.reasons)}{f" ({r.detail})" if r.detail else ""}; fix the '
                "node's parameters (e.g. the region of interest) or the recording"
            )

    def play(
        self,
        bags: list[BagSource],
        on_grasp: Callable[[int, GraspRecord], None] | None = None,
        on_rejected: Callable[[ImageRejection], None] | None = None,
        on_progress: Progress | None = None,
    ) -> ReplayReport:
        """Play every bag ``loops`` times (module docstring); the report.

        ``on_grasp(i, record)`` runs after each labelled grasp is sent, ``on_rejected`` for
        each image the node refused, ``on_progress`` after each message. A KeyboardInterrupt
        ends the playing early; the report then covers what was sent.
        """
        report = ReplayReport()
        report.bag_seconds_total = sum(b.duration_s for b in bags) * self.cfg.loops
        self._on_grasp, self._on_rejected, self._on_progress = on_grasp, on_rejected, on_progress
        self.wait_for_predictor()
        seen0 = self._counter('labelled_grasps_total')
        updates0 = self._counter('trend_updates')
        wall0 = time.monotonic()
        self._lag_s = 0.0
        self._rejected_run = 0
        cycle = _Cycle(ScaleFeed(self.cfg.scale_mode, self.cfg.settle))
        shifts = [0] * len(bags)  # header stamp shift of each bag's next pass, ns
        try:
            for _ in range(self.cfg.loops):
                for i, bag in enumerate(bags):
                    if report.images_sent and self.cfg.reset_between_bags:
                        self.reset_trend()  # each pass over a bag starts its environment anew
                        cycle = _Cycle(ScaleFeed(self.cfg.scale_mode, self.cfg.settle))
                    span_ns, count = self._play_bag(bag, shifts[i], wall0, report, cycle)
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
        return report

    def _keep_schedule(self, wall0: float, played_s: float) -> None:
        """Sleep until a message played_s into the replay is due (module docstring)."""
        if self.cfg.rate <= 0:
            return
        due = wall0 + self._lag_s + played_s / self.cfg.rate
        now = time.monotonic()
        if due > now:  # a wait that ends at once if the node goes away
            self._wait(lambda: time.monotonic() >= due, due - now)
        elif now - due > LATE_S:
            self._lag_s += now - due  # behind: keep the recorded gaps from here on

    def _play_bag(
        self, bag: BagSource, shift_ns: int, wall0: float, report: ReplayReport, cycle: _Cycle
    ) -> tuple[int, int]:
        """One pass over a bag; its span (first to last message, ns) and message count."""
        t0: int | None = None
        t_last = count = 0
        for m in bag.messages():
            t0 = m.t_ns if t0 is None else t0
            t_last, count = m.t_ns, count + 1
            report.partial_bag_s = (m.t_ns - t0) / 1e9
            played = report.bag_seconds + report.partial_bag_s
            self._keep_schedule(wall0, played)
            msg = m.msg
            if shift_ns and hasattr(msg, 'header'):
                msg.header.stamp = _shift(msg.header.stamp, shift_ns)
            clock = cycle.tick(played)
            if m.kind == 'image':
                report.images_sent += 1
                decided = self._decide(msg, report)
                if decided is not None:
                    cycle.pairer.on_decision(clock, decided.chosen_mm, decided, decided.stamp_s)
            elif m.kind == 'executed':
                self._send('executed', msg)
                cycle.pairer.on_executed_depth(clock, float(msg.data))
            elif m.kind == 'roi':
                self._send('roi', msg)
            else:
                self._weigh(bag, msg, clock, cycle, report)
            cycle.pairer.drain_unpaired()
            if self._on_progress is not None:
                self._on_progress(report)
        report.partial_bag_s = 0.0
        return (t_last - t0 if t0 is not None else 0), count

    def _weigh(
        self, bag: BagSource, msg: Any, clock: float, cycle: _Cycle, report: ReplayReport
    ) -> None:
        """Send one scale message; score and wait for the update if it labels a grasp."""
        with self._cv:
            updates, rolled_back = self._trend_count, self._rolled_back()
        self._send('weight', msg)
        report.scale_samples += 1
        if isinstance(msg, WrenchStamped):
            grams = ros_messages.wrench_to_g(msg)
            stamp = ros_messages.stamp_to_s(msg.header.stamp)
            sample_t = stamp if stamp > 0 else None
        else:
            grams, sample_t = float(msg.data), None
        out = cycle.feed.on_scale(cycle.pairer, clock, grams, sample_t)
        if out.reason is not None:
            report.weights_unpaired[out.reason] = report.weights_unpaired.get(out.reason, 0) + 1
        g = out.paired
        if not isinstance(g, LabelledGrasp):
            return
        mean, std = interpolate_prediction(g.ref.rows, g.depth_mm)
        record = GraspRecord(
            bag.name, g.ref.stamp_s, g.depth_mm, g.weight_g, mean, std, g.ref.chosen_mm
        )
        report.grasps.append(record)
        if self._on_grasp is not None:
            self._on_grasp(len(report.grasps), record)

        def updated(n: int = updates, r: int = rolled_back) -> bool:
            return self._trend_count > n or self._rolled_back() > r

        self._wait(updated, self.cfg.update_timeout_s)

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


def check_bags(paths: list[Path], cfg: ReplayConfig) -> list[BagSource]:
    """The bags, checked (BagError names every problem); ValueError for a replay they refuse.

    A stream of Float64 readings has no stamps: the node times it by arrival, so the
    recorded timing must be kept (rate 1).
    """
    bags = [BagSource(Path(p), cfg.bag_topics or cfg.topics) for p in paths]
    weight_types = {b.weight_type for b in bags}
    if len(weight_types) > 1:
        raise BagTopicError(f'the bags mix weight types {sorted(weight_types)}')
    if cfg.scale_mode == 'stream' and FLOAT64_TYPE in weight_types and cfg.rate != 1.0:
        raise ValueError(
            f'--rate {cfg.rate:g} with a Float64 scale stream: its samples carry no stamp, so '
            'the node times them by arrival and the settle time would be squeezed; replay it at '
            '--rate 1 (or record the scale as WrenchStamped)'
        )
    return bags


def run_replay(
    paths: list[Path],
    cfg: ReplayConfig,
    record: Path | None = None,
    on_grasp: Callable[[int, GraspRecord], None] | None = None,
    *,
    node_exited: Callable[[], str | None] | None = None,
    on_rejected: Callable[[ImageRejection], None] | None = None,
    on_progress: Progress | None = None,
) -> ReplayReport:
    """Check the bags, start rclpy, play them into the running node, shut rclpy down.

    rclpy is initialised without its signal handlers, so a Ctrl-C ends the playing (the
    report covers what was sent) instead of tearing the context down mid-way.
    ``node_exited``: how the node's process ended, None while it runs (a node the caller
    started); the callbacks as :meth:`Replayer.play`.
    """
    bags = check_bags(paths, cfg)
    rosenv.use_fastdds_profile()  # before rclpy, also when playing into a node already running
    with background_spinner() as spinner:
        node = Replayer(
            cfg, bags[0].weight_type, record, node_exited=node_exited, context=spinner.context
        )
        spinner.add(node)
        spinner.start()
        try:
            return node.play(bags, on_grasp, on_rejected, on_progress)
        finally:
            node.close()
