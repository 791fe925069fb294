"""The node's counters and its ``/diagnostics`` status (DiagnosticArray built directly).

Rejected inputs are counted by reason and logged at most once per ``THROTTLE_S`` per reason
(with the number suppressed since the last line), so a flood of bad messages neither spams
the log nor hides a new kind of problem.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

DECISION_WINDOW = 1000
"""Decisions over which the latency percentiles of ``/diagnostics`` are taken."""

FAULTS = ('journal_write_failed', 'internal_error')
"""Rejection reasons that are the node's own fault, not the input's: status ERROR."""

THROTTLE_S = 5.0
"""Shortest interval between two log lines of one rejection reason, seconds."""


class Rejections:
    """Counts of rejected inputs by reason, with per-reason throttled logging."""

    def __init__(self, log: Callable[[str], None], throttle_s: float = THROTTLE_S) -> None:
        self._log = log
        self._throttle_s = throttle_s
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}
        """Rejections so far by reason."""
        self._last_log: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def reject(self, reason: str, detail: str) -> None:
        """Count one rejection and log it unless this reason was logged within the throttle."""
        now = time.monotonic()
        with self._lock:
            self.counts[reason] = self.counts.get(reason, 0) + 1
            if now - self._last_log.get(reason, -math.inf) < self._throttle_s:
                self._suppressed[reason] = self._suppressed.get(reason, 0) + 1
                return
            self._last_log[reason] = now
            more = self._suppressed.pop(reason, 0)
        extra = f' (+{more} more since the last report)' if more else ''
        self._log(f'rejected input [{reason}]: {detail}{extra}')

    def snapshot(self) -> dict[str, int]:
        """A copy of the counts."""
        with self._lock:
            return dict(self.counts)


@dataclass
class NodeStats:
    """What ``/diagnostics`` reports besides the rejections (written by the node's threads)."""

    model: str = ''
    """Model checkpoint path."""
    model_info: str = ''
    """Short description of the model (trend dim, depth range)."""
    decisions: int = 0
    """Images answered with a decision."""
    labelled_total: int = 0
    """Labelled grasps paired (and journaled) since start, including those resumed."""
    resumed: int = 0
    """Labelled grasps refitted from the journal at start."""
    updates: int = 0
    """Trend updates applied (equals labelled_total once the worker has caught up)."""
    window: int = 0
    """Labelled grasps in the Trend tracker's window (bounded; older ones live in its prior)."""
    last_update_wall_s: float = math.nan
    """Wall-clock time of the last Trend update, UNIX seconds (reported to the ms)."""
    last_update_ms: float = math.nan
    """Duration of the last Trend update, milliseconds."""
    last_nll: float = math.nan
    """NLL of the last labelled grasp under the prediction made before its label, nats."""
    mean_nll: float = math.nan
    """Mean of those NLLs over the grasps since start or the last reset, nats."""
    decision_ms: deque[float] = field(default_factory=lambda: deque(maxlen=DECISION_WINDOW))
    """Durations of the latest decisions (image callback in to depth published), ms."""
    resets: int = 0
    """Trend resets since start."""
    pending: Callable[[], int] = field(default=lambda: 0)
    """Labelled grasps waiting for the Trend worker."""


def _fmt(v: float, spec: str = '.6g') -> str:
    return 'nan' if not math.isfinite(v) else format(v, spec)


def status_array(
    node_name: str, stats: NodeStats, rejected: dict[str, int], stamp: object
) -> DiagnosticArray:
    """The DiagnosticArray of one status ``<node>: grasp weight prediction``."""
    total_rejected = sum(rejected.values())
    lat = np.array(stats.decision_ms)
    s = DiagnosticStatus()
    s.name = f'{node_name}: grasp weight prediction'
    s.hardware_id = stats.model
    if stats.decisions == 0 and stats.labelled_total == 0:
        s.level, s.message = DiagnosticStatus.OK, 'ready, waiting for depth images'
    else:
        s.level = DiagnosticStatus.OK
        s.message = (
            f'{stats.decisions} decisions, {stats.labelled_total} labelled grasps, '
            f'{total_rejected} inputs rejected'
        )
    if stats.pending() > 10:
        s.level = DiagnosticStatus.WARN
        s.message += f'; Trend updates lag by {stats.pending()} grasps'
    faults = {k: v for k, v in rejected.items() if k in FAULTS and v}
    if faults:
        s.level = DiagnosticStatus.ERROR
        s.message += '; ' + ', '.join(f'{k} x{v}' for k, v in sorted(faults.items()))
    values = {
        'model': stats.model,
        'model_info': stats.model_info,
        'decisions': str(stats.decisions),
        'labelled_grasps_total': str(stats.labelled_total),
        'labelled_grasps_resumed': str(stats.resumed),
        'labelled_grasps_in_window': str(stats.window),
        'trend_updates': str(stats.updates),
        'trend_updates_pending': str(stats.pending()),
        'trend_resets': str(stats.resets),
        'last_update_time': _fmt(stats.last_update_wall_s, '.3f'),
        'last_update_ms': _fmt(stats.last_update_ms),
        'last_update_nll': _fmt(stats.last_nll),
        'mean_nll': _fmt(stats.mean_nll),
        'last_decision_ms': _fmt(lat[-1] if len(lat) else math.nan),
        'decision_ms_p50': _fmt(float(np.percentile(lat, 50)) if len(lat) else math.nan),
        'decision_ms_p99': _fmt(float(np.percentile(lat, 99)) if len(lat) else math.nan),
        'rejected_total': str(total_rejected),
    }
    values.update({f'rejected.{k}': str(v) for k, v in sorted(rejected.items())})
    s.values = [KeyValue(key=k, value=v) for k, v in values.items()]
    arr = DiagnosticArray()
    arr.header.stamp = stamp
    arr.status = [s]
    return arr


def values_of(arr: DiagnosticArray, node_name: str) -> dict[str, str] | None:
    """Key/values of this node's status in a DiagnosticArray (None if it holds none)."""
    for s in arr.status:
        if s.name.startswith(f'{node_name}:'):
            return {kv.key: kv.value for kv in s.values}
    return None
