"""A shift from a bag recorded at a cell with the node (e.g. ``trendid replay --record``).

Read in log-time order (the recorder's reception order). The cell's topics (names and scale
type from :class:`TopicConfig`) give the labelled grasps, paired by the grasp-cycle rule of
:class:`~trendid_ros.core.pairing.GraspPairer` exactly as
:func:`~trendid_ros.bagio.read_session` pairs them, but keeping only each image's stamp (a
shift of full camera frames would not fit in memory): grasp time = the image's header stamp,
the executed depth from ``grasp/executed_depth``, else the node's ``grasp/insertion_depth``.

The node's own topics, found by their relative names under any namespace, add:

- ``grasp/prediction`` (``GraspPrediction``): the target and tolerance in force at each
  decision (a grasp takes the one of the newest prediction stamped at or before its image);
- ``trend/lot_change`` (``LotChange``): lot changes; a detected one starts its lot at the
  ``onset``-th newest grasp (the firing grasp is the newest), an announced one at the next;
- ``trend/stamped`` (``TrendState``), else ``trend/state``: the Trend after grasp i is the
  last state published after its weight and before the next weight (states published after
  an announced change and before the next grasp are the new lot's prior, left out).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from rosbags.interfaces import Connection
from rosbags.rosbag2 import Reader

from trendid_ros.bagio import BagError, TopicConfig
from trendid_ros.bagio.bag_messages import ns_to_seconds, stamp_ns, weight_g
from trendid_ros.bagio.layout import (
    FLOAT64_TYPE,
    GRASP_PREDICTION_TYPE,
    LOT_CHANGE_TYPE,
    MULTIARRAY_TYPE,
    TREND_STATE_TYPE,
)
from trendid_ros.bagio.reader import deserialize, open_bag
from trendid_ros.core.pairing import GraspPairer, LabelledGrasp
from trendid_ros.core.session import FloatArray
from trendid_ros.shift_report.data import (
    LotStart,
    ReportSourceError,
    ShiftData,
    TargetOptions,
    TrendTrace,
    next_lot_start,
    no_grasps,
    resolve_target,
)

NODE_TOPICS = {
    'insertion': ('grasp/insertion_depth', FLOAT64_TYPE),
    'prediction': ('grasp/prediction', GRASP_PREDICTION_TYPE),
    'lot_change': ('trend/lot_change', LOT_CHANGE_TYPE),
    'stamped': ('trend/stamped', TREND_STATE_TYPE),
    'state': ('trend/state', MULTIARRAY_TYPE),
}
"""The node's outputs read (kind: relative name, type), as docs/INTERFACE.md names them."""


def load_bag(path: Path, options: TargetOptions, topics: TopicConfig) -> ShiftData:
    """The shift in the bag at ``path`` (module docstring); ReportSourceError naming it."""
    try:
        reader = open_bag(path)
    except BagError as e:
        raise ReportSourceError(str(e)) from e
    try:
        return _read(reader, path, options, topics)
    except BagError as e:
        raise ReportSourceError(str(e)) from e
    finally:
        reader.close()


def _kinds(reader: Reader, path: Path, topics: TopicConfig) -> dict[int, str]:
    """Connection id -> kind of every connection read; every missing topic named at once."""
    conns = list(reader.connections)
    kinds: dict[int, str] = {}
    missing = []
    for topic, (kind, msgtype) in topics.cycle_topics().items():
        if kind == 'roi':  # not read: the report uses the images' stamps only
            continue
        found = [c for c in conns if c.topic == topic]
        wrong = sorted({c.msgtype for c in found if c.msgtype != msgtype})
        if wrong:
            hint = ' (give --scale-type wrench or float64)' if kind == 'weight' else ''
            raise ReportSourceError(
                f'{path}: topic {topic} carries {wrong[0]}, expected {msgtype}{hint}'
            )
        kinds.update(dict.fromkeys((c.id for c in found), kind))
        if not found and kind != 'executed':
            missing.append(topic)
    for kind, (name, msgtype) in NODE_TOPICS.items():
        found = [c for c in conns if _named(c, name) and c.msgtype == msgtype]
        if len({c.topic for c in found}) > 1:
            names = sorted({c.topic for c in found})
            raise ReportSourceError(f'{path}: several cells in one bag ({", ".join(names)})')
        kinds.update(dict.fromkeys((c.id for c in found), kind))
    have = set(kinds.values())
    if 'executed' not in have and 'insertion' not in have:
        missing.append(f"{topics.executed_depth} (or the node's grasp/insertion_depth)")
    if missing:
        present = sorted({c.topic for c in conns})
        raise ReportSourceError(
            f'{path}: missing {", ".join(missing)} (topics in the bag: {present})'
        )
    if 'executed' in have:  # the robot's depth counts; the node's is only its command
        kinds = {i: k for i, k in kinds.items() if k != 'insertion'}
    if 'stamped' in have:  # the same state as trend/state, published with it
        kinds = {i: k for i, k in kinds.items() if k != 'state'}
    return kinds


def _named(conn: Connection, name: str) -> bool:
    return conn.topic == f'/{name}' or conn.topic.endswith(f'/{name}')


def _read(reader: Reader, path: Path, options: TargetOptions, topics: TopicConfig) -> ShiftData:
    kinds = _kinds(reader, path, topics)
    wanted = [c for c in reader.connections if c.id in kinds]
    pairer: GraspPairer[float] = GraspPairer()
    t_s: list[float] = []
    weights: list[float] = []
    predictions: list[tuple[float, float, float]] = []  # (stamp, target_g, tolerance_g)
    starts: list[LotStart] = []
    trend: dict[int, FloatArray] = {}  # grasp index -> the Trend z after it
    prior_pending = False  # an announced change came after the newest grasp
    counts = dict.fromkeys(kinds.values(), 0)
    for conn, t_ns, raw in reader.messages(connections=wanted):
        kind = kinds[conn.id]
        counts[kind] += 1
        t = ns_to_seconds(t_ns)
        msg = deserialize(raw, conn, counts[kind], path)  # BagError: a ReportSourceError
        if kind == 'image':
            stamp = ns_to_seconds(stamp_ns(msg.header))
            pairer.on_image(t, stamp, stamp)
        elif kind in ('executed', 'insertion'):
            pairer.on_executed_depth(t, float(msg.data))
        elif kind == 'weight':
            out = pairer.on_weight(t, weight_g(msg, topics.scale_msg_type))
            if isinstance(out, LabelledGrasp):
                t_s.append(out.t_s)
                weights.append(out.weight_g)
                prior_pending = False
        elif kind == 'prediction':
            stamp = ns_to_seconds(stamp_ns(msg.header))
            predictions.append((stamp, 1000.0 * msg.target_kg, 1000.0 * msg.tolerance_kg))
        elif kind == 'lot_change':
            starts.append(
                next_lot_start(starts, t_s, msg.reason, float(msg.score), int(msg.onset))
            )
            prior_pending = prior_pending or msg.reason != 'detected'
        elif t_s and not prior_pending:  # a Trend state after the newest grasp
            trend[len(t_s) - 1] = _trend_z(msg, kind)
        pairer.drain_unpaired()
    pairer.finish()
    if not t_s:
        raise no_grasps(path, 'bag')
    times = np.asarray(t_s, dtype=np.float64)
    notes = _pairing_notes(pairer)
    target, tol, where = _targets(predictions, times, options, path)
    return ShiftData(
        kind='bag',
        path=path,
        t_s=times,
        weight_g=np.asarray(weights, dtype=np.float64),
        target_g=target,
        tolerance_g=tol,
        target_from=where,
        lot_starts=tuple(starts),
        trend=_trace(trend, times, 'stamped' in counts),
        notes=tuple(notes),
    )


def _trend_z(msg: Any, kind: str) -> FloatArray:
    """Z of a ``TrendState`` or of a ``trend/state`` 2 x d array (z then z_dot)."""
    if kind == 'stamped':
        return np.asarray(msg.z, dtype=np.float64)
    data = np.asarray(msg.data, dtype=np.float64)
    dims = msg.layout.dim
    d = int(dims[1].size) if len(dims) == 2 else len(data) // 2
    off = int(msg.layout.data_offset)
    return data[off : off + d].copy()


def _trace(trend: dict[int, FloatArray], times: FloatArray, stamped: bool) -> TrendTrace | None:
    rows = sorted((i, z) for i, z in trend.items() if len(z))
    if not rows or len({len(z) for _, z in rows}) != 1:
        return None
    topic = 'trend/stamped' if stamped else 'trend/state'
    return TrendTrace(
        times[[i for i, _ in rows]],
        np.stack([z for _, z in rows]),
        False,
        f"the node's {topic}: the Trend z after each labelled grasp's update",
    )


def _pairing_notes(pairer: GraspPairer[float]) -> list[str]:
    report = pairer.report
    rejected = ', '.join(f'{r.value} {n}' for r, n in report.rejected.items() if n)
    notes = []
    if rejected:
        notes.append(f'inputs that paired with no decision (left out): {rejected}')
    if report.unpaired_images:
        notes.append(f'{report.unpaired_images} images without a weight (no grasp)')
    return notes


def _targets(
    predictions: list[tuple[float, float, float]],
    times: FloatArray,
    options: TargetOptions,
    path: Path,
) -> tuple[FloatArray, FloatArray, str]:
    target: FloatArray | None = None
    tol: FloatArray | None = None
    if predictions:
        rows = np.asarray(sorted(predictions, key=lambda p: p[0]), dtype=np.float64)
        at = np.searchsorted(rows[:, 0], times, side='right') - 1
        at = np.maximum(at, 0)  # a grasp before the first prediction: the first one's
        if np.all(np.isfinite(rows[:, 1:])):
            target, tol = rows[at, 1], rows[at, 2]
    where = "recorded in the node's grasp/prediction (the target in force at each decision)"
    return resolve_target(target, tol, where, options, len(times), f'the bag {path}')
