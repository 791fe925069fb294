"""Read a cell session bag into a :class:`Session`, pairing messages by the grasp-cycle rule.

Messages are taken in log-time order (the recorder's reception order). Each image, cropped to
the region of interest (the newest ``depth/roi`` message recorded before it, else the
``roi`` argument: :mod:`trendid_ros.core.roi`, as the node crops), is a decision (:meth:`
GraspPairer.on_image`, time = log time, grasp time = header stamp), so a camera streaming at
any rate pairs as the node pairs it; executed depths at their log times; the scale's messages
go through :class:`~trendid_ros.core.scale_feed.ScaleFeed` (``per_grasp``: each is a weight;
``stream``: samples whose settled steps are the weights, at the header stamp of a
WrenchStamped, else the log time). Whatever does not pair is reported in :class:`ReadResult`,
never dropped silently. A paired image whose footprint volume cannot be computed under the
bag's cell calibration (or the one it will be used under: ``ReadConfig.calibration``) is one
bad record (`trendid_ros.core.volume.volume_problem`): its grasp is left out and named in
``ReadResult.bad`` as ``BAG: image N on TOPIC: why``, the rest of the bag is read. Works
for any bag of this layout, simulated or recorded from a cell
(topic names and scale message type from :class:`TopicConfig`).
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.interfaces import Connection
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError
from ruamel.yaml import YAML
from ruamel.yaml.error import YAMLError

from trendid_ros.bagio.bag_messages import image_mm, ns_to_seconds, stamp_ns, weight_g
from trendid_ros.bagio.errors import (
    BagDamagedError,
    BagError,
    BagFormatError,
    BagMessageError,
    BagNotFoundError,
    BagTopicError,
)
from trendid_ros.bagio.layout import (
    FLOAT64_TYPE,
    IMAGE_TYPE,
    RESERVED_KEYS,
    TYPESTORE,
    WRENCH_TYPE,
    TopicConfig,
)
from trendid_ros.core.calibration import CalibrationError, CellCalibration
from trendid_ros.core.pairing import (
    GraspPairer,
    LabelledGrasp,
    PairingReport,
    Reject,
    Rejection,
)
from trendid_ros.core.roi import Roi, RoiError, crop
from trendid_ros.core.scale import ScaleMode, ScaleReport, SettleConfig
from trendid_ros.core.scale_feed import ScaleFeed
from trendid_ros.core.session import FloatArray, ImageArray, Session
from trendid_ros.core.volume import volume_problem

_DAMAGE = (
    ReaderError,
    OSError,
    EOFError,
    struct.error,
    ValueError,
    IndexError,
    MemoryError,
    OverflowError,
)
"""What rosbags raises on a damaged file (MemoryError: a corrupt record size read as huge)."""


@dataclass
class ReadResult:
    """A bag read back: the labelled grasps as a session, and what could not be paired."""

    session: Session
    """The paired grasps in order; ``latent``/``expected_g`` rows of the paired images."""
    report: PairingReport
    """Counts: paired, rejected by reason, unpaired images."""
    rejections: list[tuple[str, Rejection]] = field(default_factory=list)
    """(topic, rejection) for every rejected message, in bag order."""
    unpaired_stamps_s: list[float] = field(default_factory=list)
    """Header stamps of the images that no weight paired with."""
    message_counts: dict[str, int] = field(default_factory=dict)
    """Messages read per topic."""
    scale: ScaleReport | None = None
    """Stream mode: the samples and settled steps by kind (None: a per-grasp scale)."""
    overlapped_steps: int = 0
    """Stream mode: grasp steps refused because a second grasp came before one settled."""
    bad: list[str] = field(default_factory=list)
    """``BAG: image N on TOPIC: why`` of every paired grasp left out as a bad record (its image
    has no footprint volume under the cell calibration: module docstring)."""

    def summary(self) -> str:
        """One line: grasps paired, images unpaired, rejections by reason (and scale steps)."""
        reasons = ', '.join(f'{r.value} {n}' for r, n in self.report.rejected.items() if n)
        bad = f', {len(self.bad)} bad images skipped' if self.bad else ''
        line = (
            f'{self.session.name}: {len(self.session)} labelled grasps{bad}, '
            f'{self.report.unpaired_images} unpaired images, '
            f'rejected: {reasons or "none"}'
        )
        duplicates = self.report.rejected[Reject.DUPLICATE]
        if self.scale is None and duplicates > max(10, 2 * self.report.paired):
            line += (
                ' (more weights than grasps: a scale streaming its reading? --scale-mode stream)'
            )
        if self.scale is not None:
            steps = ', '.join(f'{k.value} {n}' for k, n in self.scale.events.items() if n)
            overlapped = f', overlapped {self.overlapped_steps}' if self.overlapped_steps else ''
            line += f'; scale stream: {self.scale.samples} samples, steps: {steps}{overlapped}'
        return line


def topic_problems(reader: Reader, wanted: dict[str, str], optional: set[str]) -> list[str]:
    """Every problem of a bag's topics at once: each wanted (topic: type) missing or mistyped.

    Topics in ``optional`` may be missing, not mistyped.
    """
    missing = []
    problems = []
    for topic, msgtype in wanted.items():
        types = sorted({c.msgtype for c in reader.connections if c.topic == topic})
        if not types:
            if topic not in optional:
                missing.append(topic)
            continue
        wrong = [t for t in types if t != msgtype]
        if wrong:
            hint = _HINTS.get((msgtype, wrong[0]), '')
            problems.append(f'topic {topic} carries {wrong[0]}, expected {msgtype}{hint}')
    if missing:
        present = sorted({c.topic for c in reader.connections})
        names = (
            f'topic {missing[0]} is' if len(missing) == 1 else f'topics {", ".join(missing)} are'
        )
        problems.insert(0, f'{names} missing (topics in the bag: {present})')
    return problems


_HINTS = {
    (FLOAT64_TYPE, WRENCH_TYPE): ' (a WrenchStamped scale? scale type wrench)',
    (WRENCH_TYPE, FLOAT64_TYPE): ' (a Float64 scale in grams? scale type float64)',
    (IMAGE_TYPE, 'sensor_msgs/msg/CompressedImage'): (
        ' (compressed depth images cannot be read: record the raw depth topic)'
    ),
}
"""Hints for the (expected, found) message types a cell's bag most often mixes up."""


def _truth(custom: dict[str, str], key: str, n: int, path: Path) -> FloatArray | None:
    if key not in custom:
        return None
    try:
        values = np.asarray(json.loads(custom[key]), dtype=np.float64)
    except (ValueError, TypeError) as err:
        raise BagMessageError(f'{path}: custom_data {key!r} is not a JSON array: {err}') from err
    if len(values) != n:
        raise BagMessageError(f'{path}: custom_data {key!r} has {len(values)} rows, {n} images')
    return values


def _calibration(custom: dict[str, str], path: Path) -> CellCalibration | None:
    """The ``calibration`` key's cell calibration; None if the bag has none (older bags)."""
    if 'calibration' not in custom:
        return None
    where = f"{path}: custom_data 'calibration'"
    try:
        raw = json.loads(custom['calibration'])
    except ValueError as err:
        raise BagMessageError(f'{where} is not JSON: {err}') from err
    if not isinstance(raw, dict):
        raise BagMessageError(f'{where} must be a JSON object, got {type(raw).__name__}')
    try:
        return CellCalibration.from_dict(raw, where=where)
    except CalibrationError as err:
        raise BagMessageError(str(err)) from err


def bag_calibration(path: Path) -> CellCalibration | None:
    """The cell calibration a bag records (custom_data ``calibration``), None if none."""
    reader = open_bag(path)
    try:
        return _calibration(dict(reader.storage.metadata.custom or {}), path)
    finally:
        reader.close()


_FORMAT_PROBLEMS = (
    'Serialization format',
    'Storage plugin',
    'Compression format',
    'Unrecognized storage format',
    'Rosbag2 version',
)
"""Starts of rosbags' messages for intact bags in a form it cannot read (not damage)."""


def _check_format(path: Path) -> None:
    """Refuse what is not a ROS 2 CDR bag before opening it, saying what it is instead."""
    if path.suffix == '.bag':
        raise BagFormatError(
            f'{path}: a ROS 1 bag; convert it to a ROS 2 bag first (e.g. `rosbags-convert '
            '--src BAG --dst DIR`)'
        )
    meta = path / 'metadata.yaml'
    if not meta.is_file():
        return
    try:
        text = meta.read_text(encoding='utf-8')
        info = YAML(typ='safe').load(text)['rosbag2_bagfile_information']
        topics = [t['topic_metadata'] for t in info.get('topics_with_message_count') or []]
        formats = {str(t['name']): str(t.get('serialization_format', 'cdr')) for t in topics}
    except (OSError, UnicodeDecodeError, YAMLError, KeyError, TypeError) as err:
        raise BagDamagedError(f'{path}: unreadable metadata.yaml: {err}') from err
    other = {name: fmt for name, fmt in formats.items() if fmt != 'cdr'}
    if other:
        listed = ', '.join(f'{name} ({fmt})' for name, fmt in sorted(other.items()))
        raise BagFormatError(
            f'{path}: topics serialised in a format other than CDR: {listed}; only CDR '
            '(what rosbag2 records from ROS 2 topics) can be read'
        )


def open_bag(path: Path) -> Reader:
    """An open rosbag2 reader of ``path``; BagError subclasses say why a bag cannot be read."""
    if not path.exists():
        raise BagNotFoundError(f'{path}: no such bag')
    if path.is_dir() and not (path / 'metadata.yaml').exists():
        raise BagDamagedError(f'{path}: not a rosbag2 bag (no metadata.yaml)')
    _check_format(path)
    try:
        reader = Reader(path)
        reader.open()
    except ReaderError as err:
        if str(err).startswith(_FORMAT_PROBLEMS):
            raise BagFormatError(f'{path}: cannot read this bag: {err}') from err
        raise _damaged(path, err) from err
    except _DAMAGE as err:
        raise _damaged(path, err) from err
    return reader


def _damaged(path: Path, err: BaseException) -> BagDamagedError:
    return BagDamagedError(
        f'{path}: cannot open bag: {err} (a truncated recording may be salvaged with '
        '`mcap recover` or `ros2 bag reindex`)'
    )


@dataclass(frozen=True)
class ReadConfig:
    """How to read a bag besides its topics: the region of interest and the scale's form."""

    roi: Roi = field(default_factory=Roi)
    """Crop of every image until the bag's ``depth/roi`` topic says otherwise (the node's
    ``roi_*`` parameters); the default is the whole frame."""
    scale_mode: ScaleMode = 'per_grasp'
    """``per_grasp`` (a message per grasp) or ``stream`` (a continuous reading)."""
    settle: SettleConfig = field(default_factory=SettleConfig)
    """The settle rule of a stream (the node's ``scale_settle_*`` parameters)."""
    calibration: CellCalibration | None = None
    """The cell calibration a bag that records none will be used under (``trendid train
    --calibration``): its images are checked under it (module docstring); the session still
    records none (the caller gives it)."""


def read_session(
    path: Path | str,
    *,
    topics: TopicConfig = TopicConfig(),  # noqa: B008 (frozen, immutable default)
    config: ReadConfig = ReadConfig(),
) -> ReadResult:
    """Read the bag at ``path`` (a rosbag2 directory, or a bare .mcap or .db3 file)."""
    path = Path(path)
    reader = open_bag(path)
    try:
        return _read(reader, path, topics, config)
    finally:
        reader.close()


def _read(reader: Reader, path: Path, topics: TopicConfig, config: ReadConfig) -> ReadResult:
    by_topic = topics.cycle_topics()
    problems = topic_problems(
        reader, {t: m for t, (_, m) in by_topic.items()}, optional={topics.roi}
    )
    if problems:
        raise BagTopicError(f'{path}: {"; ".join(problems)}')
    kinds = {c.id: by_topic[c.topic][0] for c in reader.connections if c.topic in by_topic}
    wanted = [c for c in reader.connections if c.id in kinds]
    pairer: GraspPairer[int] = GraspPairer()
    feed = ScaleFeed(config.scale_mode, config.settle)
    roi = config.roi
    overlapped = 0
    images: dict[int, ImageArray] = {}  # only those that may still pair, and the paired
    numbers: dict[int, int] = {}  # their message numbers on the image topic
    stamps: list[float] = []
    shape: tuple[int, ...] | None = None
    grasps: list[LabelledGrasp[int]] = []
    rejections: list[tuple[str, Rejection]] = []
    unpaired: list[int] = []
    counts = {c.topic: 0 for c in wanted}
    try:
        for conn, t_ns, raw in reader.messages(connections=wanted):
            kind = kinds[conn.id]
            counts[conn.topic] += 1
            t_s = ns_to_seconds(t_ns)
            msg = deserialize(raw, conn, counts[conn.topic], path)
            out: Any
            if kind == 'roi':
                roi = Roi(int(msg.x_offset), int(msg.y_offset), int(msg.width), int(msg.height))
                continue
            if kind == 'image':
                image = _image(msg, conn, counts[conn.topic], path, shape, roi)
                shape = image.shape
                images[len(stamps)] = image
                numbers[len(stamps)] = counts[conn.topic]
                stamps.append(ns_to_seconds(stamp_ns(msg.header)))
                out = pairer.on_image(t_s, len(stamps) - 1, stamps[-1])
            elif kind == 'executed':
                out = pairer.on_executed_depth(t_s, float(msg.data))
            else:
                sample_ns = stamp_ns(msg.header) if hasattr(msg, 'header') else 0
                fed = feed.on_scale(
                    pairer,
                    t_s,
                    weight_g(msg, topics.scale_msg_type),
                    ns_to_seconds(sample_ns) if sample_ns else None,
                )
                out, overlapped = fed.paired, overlapped + fed.overlapped
            if isinstance(out, Rejection):
                rejections.append((conn.topic, out))
            elif out is not None:
                grasps.append(out)
            for ref in pairer.drain_unpaired():
                unpaired.append(ref)
                del images[ref]
    except _DAMAGE as err:
        raise BagDamagedError(f'{path}: damaged bag, reading stopped: {err}') from err
    _check_complete(path, wanted, counts)
    unpaired = sorted(unpaired + pairer.finish())
    custom = dict(reader.storage.metadata.custom or {})
    calibration = _calibration(custom, path) or config.calibration
    bad: list[str] = []
    if calibration is not None:
        kept = []
        for g in grasps:
            why = volume_problem(images[g.ref], calibration)
            if why is None:
                kept.append(g)
            else:
                bad.append(f'{path}: image {numbers[g.ref]} on {topics.image}: {why}')
        grasps = kept
    return ReadResult(
        session=_session(reader, path, images, len(stamps), shape, grasps),
        report=pairer.report,
        rejections=rejections,
        unpaired_stamps_s=[stamps[i] for i in unpaired],
        message_counts=counts,
        scale=feed.detector.report if feed.detector is not None else None,
        overlapped_steps=overlapped,
        bad=bad,
    )


def read_images(path: Path, topic: str, roi: Roi = Roi()) -> list[ImageArray]:  # noqa: B008
    """Every depth image on ``topic`` of the bag at ``path``, cropped to ``roi`` (mm, NaN).

    BagTopicError names the bag's topics when ``topic`` is not an image topic of it.
    """
    reader = open_bag(path)
    try:
        problems = topic_problems(reader, {topic: IMAGE_TYPE}, optional=set())
        if problems:
            raise BagTopicError(f'{path}: {"; ".join(problems)}')
        conns = [c for c in reader.connections if c.topic == topic]
        images = []
        for index, (conn, _t, raw) in enumerate(reader.messages(connections=conns)):
            msg = deserialize(raw, conn, index, path)
            images.append(_image(msg, conn, index, path, None, roi))
        return images
    except _DAMAGE as err:
        raise _damaged(path, err) from err
    finally:
        reader.close()


def _check_complete(path: Path, conns: list[Connection], counts: dict[str, int]) -> None:
    """Fewer messages than the bag's index declares: damaged chunks that were skipped."""
    declared: dict[str, int] = {}
    for conn in conns:
        declared[conn.topic] = declared.get(conn.topic, 0) + conn.msgcount
    for topic, n in declared.items():
        if counts[topic] != n:
            raise BagDamagedError(
                f'{path}: damaged bag: read {counts[topic]} of the {n} messages its index '
                f'declares on {topic}'
            )


def deserialize(raw: bytes, conn: Connection, index: int, path: Path) -> Any:
    """Message ``index`` of ``conn`` (BagMessageError naming it if its CDR is malformed)."""
    try:
        return TYPESTORE.deserialize_cdr(raw, conn.msgtype)
    except Exception as err:  # rosbags raises assorted errors on malformed CDR
        raise BagMessageError(
            f'{path}: message {index} on {conn.topic} is not a valid {conn.msgtype}: {err}'
        ) from err


def _image(
    msg: Any, conn: Connection, index: int, path: Path, shape: tuple[int, ...] | None, roi: Roi
) -> ImageArray:
    try:
        image = crop(image_mm(msg), roi)
    except (BagMessageError, RoiError) as err:
        raise BagMessageError(f'{path}: image {index} on {conn.topic}: {err}') from err
    if shape is not None and image.shape != shape:
        raise BagMessageError(
            f'{path}: image {index} on {conn.topic} is {image.shape[1]}x{image.shape[0]}, '
            f'the first image is {shape[1]}x{shape[0]}'
        )
    return image


def _session(
    reader: Reader,
    path: Path,
    images: dict[int, ImageArray],
    n_images: int,
    shape: tuple[int, ...] | None,
    grasps: list[LabelledGrasp[int]],
) -> Session:
    custom = dict(reader.storage.metadata.custom or {})
    refs = [g.ref for g in grasps]
    latent = _truth(custom, 'latent', n_images, path)
    expected = _truth(custom, 'expected_g', n_images, path)
    calibration = _calibration(custom, path)
    try:
        return Session(
            name=custom.get('session', path.name.removesuffix('.mcap').removesuffix('.db3')),
            images_mm=np.stack([images[i] for i in refs])
            if refs
            else np.zeros((0, *(shape or (0, 0))), np.float32),
            depths_mm=np.array([g.depth_mm for g in grasps], dtype=np.float64),
            weights_g=np.array([g.weight_g for g in grasps], dtype=np.float64),
            times_s=np.array([g.t_s for g in grasps], dtype=np.float64),
            facts={k: v for k, v in custom.items() if k not in RESERVED_KEYS},
            latent=latent[refs] if latent is not None else None,
            expected_g=expected[refs] if expected is not None else None,
            calibration=calibration,
        )
    except ValueError as err:
        raise BagError(f'{path}: {err}') from err
