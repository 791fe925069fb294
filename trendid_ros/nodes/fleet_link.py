# mypy: disable-error-code="no-untyped-call"
"""Shared lot knowledge: closed lots on the absolute fleet topic ``/fleet/lots``.

A cell publishes the `LotRecord` of every lot it closes, and at configure every record of its
library that is not a training seed, so a late joiner gets the plant's lots from any cell
alive. Every record heard goes through :func:`record_from_msg` on the executor thread: another
``format_version`` or a malformed record (beyond ``MAX_ABS``, ...) is refused and counted,
another model's or one under ``fleet_min_grasps`` ignored, the rest handed to the Trend worker
(``learn``), which adds a new lot to the library and relays it once (so it outlives its
sender). The checks and the counters: docs/INTERFACE.md ("The fleet").
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterable

import numpy as np
from builtin_interfaces.msg import Time
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from trendid_interfaces.msg import LotRecord as LotRecordMsg

from trendid_ros.core.lots import LotLibraryError, LotRecord

FLEET_TOPIC = '/fleet/lots'
"""The plant's topic of closed lots (absolute: cells in every namespace share it)."""
FLEET_HISTORY = 1000
"""Records each cell's writer keeps for late joiners (keep last)."""
FLEET_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=FLEET_HISTORY,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""Reliable, transient local, keep last FLEET_HISTORY (readers and writers alike)."""
MAX_ABS = 1e6
"""Largest magnitude of a state or covariance entry a record may hold."""
MAX_ID = 256
"""Longest lot_id, cell, material or batch code, characters."""

UNKNOWN_VERSION = 'fleet_unknown_version'
MALFORMED = 'fleet_malformed'


class FleetRefusedError(ValueError):
    """A fleet message refused: ``reason`` (a rejection key) and what was wrong."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f'{reason}: {detail}')
        self.reason = reason
        self.detail = detail


def record_to_msg(r: LotRecord, stamp: Time) -> LotRecordMsg:
    """The message of a record (``stamp``: when it is published)."""
    msg = LotRecordMsg(
        format_version=LotRecordMsg.FORMAT_VERSION,
        lot_id=r.lot_id,
        material=r.material,
        batch=r.batch,
        cell=r.cell,
        model_fingerprint=r.model_fingerprint,
        t_start_s=float(r.t_start_s),
        t_end_s=float(r.t_end_s),
        grasps=int(r.grasps),
        start_state=[float(x) for x in r.start_state],
        final_state=[float(x) for x in r.final_state],
        final_covariance=[float(x) for x in np.ravel(r.final_cov)],
    )
    msg.header.stamp = stamp
    return msg


def record_from_msg(msg: LotRecordMsg, state_dim: int | None = None) -> LotRecord:
    """The record (source ``fleet``) of a message; FleetRefusedError (module docstring).

    ``state_dim``: 2d of the receiving model (None: not checked).
    """
    if msg.format_version != LotRecordMsg.FORMAT_VERSION:
        raise FleetRefusedError(
            UNKNOWN_VERSION,
            f'format_version {msg.format_version}, this node reads {LotRecordMsg.FORMAT_VERSION}',
        )
    who = f'lot {msg.lot_id[:MAX_ID]!r} from {msg.cell[:MAX_ID]!r}'
    for name in ('lot_id', 'cell', 'model_fingerprint'):
        if not getattr(msg, name):
            raise FleetRefusedError(MALFORMED, f'{who}: empty {name}')
    for name in ('lot_id', 'cell', 'material', 'batch'):
        if len(getattr(msg, name)) > MAX_ID:
            raise FleetRefusedError(MALFORMED, f'{who}: {name} longer than {MAX_ID} characters')
    k = len(msg.start_state)
    if k == 0 or len(msg.final_state) != k or len(msg.final_covariance) != k * k:
        raise FleetRefusedError(
            MALFORMED,
            f'{who}: state lengths {k}, {len(msg.final_state)} and covariance '
            f'{len(msg.final_covariance)} do not make a 2d state and its 2d x 2d covariance',
        )
    if state_dim is not None and k != state_dim:
        raise FleetRefusedError(MALFORMED, f'{who}: {k} state values, the model has {state_dim}')
    if msg.grasps < 1:
        raise FleetRefusedError(MALFORMED, f'{who}: no grasps')
    if not (math.isfinite(msg.t_start_s) and math.isfinite(msg.t_end_s)):
        raise FleetRefusedError(MALFORMED, f'{who}: stamps not finite')
    if msg.t_end_s < msg.t_start_s:
        raise FleetRefusedError(MALFORMED, f'{who}: ends ({msg.t_end_s}) before it starts')
    arrays = [np.asarray(a, dtype=np.float64) for a in (msg.start_state, msg.final_state)]
    cov = np.asarray(msg.final_covariance, dtype=np.float64).reshape(k, k)
    for a in (*arrays, cov):
        if not np.isfinite(a).all() or np.abs(a).max() > MAX_ABS:
            raise FleetRefusedError(MALFORMED, f'{who}: values not finite or beyond {MAX_ABS:g}')
    scale = max(float(np.abs(cov).max()), 1e-300)
    if np.abs(cov - cov.T).max() > 1e-9 * scale or np.linalg.eigvalsh(cov).min() < -1e-9 * scale:
        raise FleetRefusedError(MALFORMED, f'{who}: covariance not symmetric and PSD')
    blob = {
        'lot_id': msg.lot_id,
        'material': msg.material,
        'batch': msg.batch,
        'cell': msg.cell,
        't_start_s': float(msg.t_start_s),
        't_end_s': float(msg.t_end_s),
        'grasps': int(msg.grasps),
        'start_state': arrays[0].tolist(),
        'final_state': arrays[1].tolist(),
        'final_cov': cov.tolist(),
        'model_fingerprint': msg.model_fingerprint,
        'source': 'fleet',
    }
    try:
        return LotRecord.from_json(blob, where=f'fleet {who}')
    except LotLibraryError as e:  # the core's own checks, should they ever be stricter
        raise FleetRefusedError(MALFORMED, str(e)) from e


Learn = Callable[[LotRecord, Callable[[bool], None]], None]
"""``learn(record, done)``: add the record to the library on the tracker's thread, then call
``done(added)`` there."""


class FleetLink:
    """A cell's publisher and subscription on the fleet topic (module docstring)."""

    def __init__(
        self,
        node: Node,
        fingerprint: str,
        state_dim: int,
        learn: Learn,
        reject: Callable[[str, str], None],
        topic: str = FLEET_TOPIC,
        min_grasps: int = 1,
    ) -> None:
        """Publish and listen on ``topic`` for ``node``; ``reject(reason, detail)`` counts.

        Lots of fewer than ``min_grasps`` weighed grasps are neither sent nor added.
        """
        self._min_grasps = min_grasps
        self._node = node
        self._fingerprint = fingerprint
        self._state_dim = state_dim
        self._learn = learn
        self._reject = reject
        self._lock = threading.Lock()
        self._counts = dict.fromkeys(
            ('heard', 'added', 'known', 'other_model', 'short', 'published'), 0
        )
        self._pub = node.create_publisher(LotRecordMsg, topic, FLEET_QOS)
        self._sub = node.create_subscription(LotRecordMsg, topic, self._on_msg, FLEET_QOS)

    def counts(self) -> dict[str, str]:
        """``/diagnostics``: ``fleet_lots_<heard|added|known|other_model|short|published>``."""
        with self._lock:
            return {f'fleet_lots_{k}': str(v) for k, v in self._counts.items()}

    def _count(self, key: str) -> None:
        with self._lock:
            self._counts[key] += 1

    def publish(self, record: LotRecord) -> None:
        """Send one record (any thread), unless it is shorter than ``min_grasps``."""
        if record.grasps < self._min_grasps:
            return
        self._pub.publish(record_to_msg(record, self._node.get_clock().now().to_msg()))
        self._count('published')

    def offer(self, records: Iterable[LotRecord]) -> None:
        """Send the records that are not training seeds (at configure: for late joiners)."""
        for r in records:
            if r.source != 'training':
                self.publish(r)

    def _on_msg(self, msg: LotRecordMsg) -> None:
        self._count('heard')
        try:
            record = record_from_msg(msg, self._state_dim)
        except FleetRefusedError as e:
            self._reject(e.reason, e.detail)
            return
        if record.model_fingerprint != self._fingerprint:
            self._count('other_model')
            return
        if record.grasps < self._min_grasps:
            self._count('short')
            return
        self._learn(record, lambda added: self._learned(record, added))

    def _learned(self, record: LotRecord, added: bool) -> None:
        if not added:
            self._count('known')
            return
        self._count('added')
        self.publish(record)  # the relay: the lot outlives its sender

    def retarget(self, fingerprint: str, state_dim: int) -> None:
        """Another model's lots from now on (a model swap; executor thread, as ``_on_msg``).

        Records of the old fingerprint are then ``other_model``, as any other model's.
        """
        self._fingerprint = fingerprint
        self._state_dim = state_dim

    def close(self) -> None:
        """Destroy the publisher and the subscription."""
        self._node.destroy_subscription(self._sub)
        self._node.destroy_publisher(self._pub)
