"""The node's counters and its ``/diagnostics`` status (DiagnosticArray built directly).

Rejected inputs are counted by reason and logged at most once per ``THROTTLE_S`` per reason
(with the number suppressed since the last line), so a flood of bad messages neither spams
the log nor hides a new kind of problem. The level (ERROR: a failing journal or library
write, an internal error, a Trend worker stuck for ``STALL_S``; WARN: rejections or a
rollback in the last period, more than ``LAG_WARN`` grasps waiting, an unusable library at
start; else OK), ``hardware_id`` and the keys: docs/INTERFACE.md (``/diagnostics``). The
current lot's packs against the average-quantity rules (``lot_pack*``, ``lot_giveaway_*``,
``lot_compliance``: `core.average_quantity.compliance`) are keys too; a lot that does not
comply changes no level (a lot's first packs decide little), the keys say it.
"""

from __future__ import annotations

import math
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from trendid_ros.core.average_quantity import Tolerance, compliance
from trendid_ros.core.packs import PackDone

if TYPE_CHECKING:  # the model code loads torch; the status needs only the config's type
    from trendid_ros.core.model import ModelConfig
    from trendid_ros.nodes.cell_session import CellSession

DECISION_WINDOW = 1000
"""Decisions over which the latency percentiles of ``/diagnostics`` are taken."""

FAULTS = ('journal_write_failed', 'library_write_failed', 'internal_error')
"""Rejection reasons that are the node's own fault, not the input's: status ERROR."""

STALL_S = 10.0
"""The Trend worker counts as stuck when grasps wait and it finished none for this long, s."""

LAG_WARN = 10
"""More grasps than this waiting for the Trend worker: status WARN."""

THROTTLE_S = 5.0
"""Shortest interval between two log lines of one rejection reason, seconds."""

LAST_REJECTION_CHARS = 500
"""Longest ``last_rejection`` value in ``/diagnostics``, characters."""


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
        self.last = ''
        """``reason: detail`` of the newest rejection (empty: none yet), never throttled."""

    def reject(self, reason: str, detail: str) -> None:
        """Count one rejection and log it unless this reason was logged within the throttle."""
        now = time.monotonic()
        with self._lock:
            self.counts[reason] = self.counts.get(reason, 0) + 1
            self.last = f'{reason}: {detail}'[:LAST_REJECTION_CHARS]
            if now - self._last_log.get(reason, -math.inf) < self._throttle_s:
                self._suppressed[reason] = self._suppressed.get(reason, 0) + 1
                return
            self._last_log[reason] = now
            more = self._suppressed.pop(reason, 0)
        extra = f' (+{more} more since the last report)' if more else ''
        self._log(f'rejected input [{reason}]: {detail}{extra}')

    def internal(self, where: str, e: Exception) -> None:
        """Count an ``internal_error``: ``where`` failed with ``e`` (logged with its traceback)."""
        self.reject('internal_error', f'{where} failed: {e!r}\n{traceback.format_exc(limit=4)}')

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
    model_fingerprint: str = ''
    """`model_fingerprint` of the model in force (its lot library's)."""
    swaps: int = 0
    """Model swaps done (``~/load_model``) since configure."""
    swaps_refused: int = 0
    """Model swaps refused since configure (the old model served on)."""
    last_swap_s: float = math.nan
    """Duration of the last swap done, request to switch, s."""
    last_swap: str = ''
    """The last swap asked: ``<path>: in force`` or ``<path>: refused: <why>``."""
    calibration: str = ''
    """The cell calibration in force: its JSON object, or why there is none
    (`cell_calibration.describe`)."""
    calibration_source: str = ''
    """Where each calibration field came from (``field source, ...``)."""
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
    last_update_s: float = math.nan
    """Time of the last Trend update on the node's clock (ROS time: sim time with
    use_sim_time), seconds (reported to the ms)."""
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
    lifecycle_state: str = 'active'
    """Lifecycle state of the node: active or inactive (configured, not answering)."""
    journal_failing: bool = False
    """The last journal append failed."""
    stalled_s: float = 0.0
    """Seconds the Trend worker has had grasps waiting without finishing one (0: draining)."""
    grasps_in_lot: int = 0
    """Labelled grasps applied in the current lot."""
    lot_detection: str = 'on'
    """Lot-change detection: on or off."""
    lot_changes_detected: int = 0
    """Lot changes the node detected, the journal's included."""
    lot_changes_announced: int = 0
    """Announced lot changes (resets), the journal's included."""
    last_lot_score: float = math.nan
    """Score of the last lot change (0 when announced)."""
    last_lot_time_s: float = math.nan
    """When the last lot change took effect (image stamp, or the node's clock for a reset)."""
    fleet: Callable[[], dict[str, str]] = field(default=lambda: {})
    """The fleet link's counters (``fleet_lots_*``, fleet.py); empty: lots not shared."""
    component: str = ''
    """Where the current lot started: a library lot_id or population."""
    library: str = 'off'
    """The lot library: off, in memory, file, seeded (no file yet) or damaged."""
    library_lots: int = 0
    """Lots in the library."""
    library_problem: str = ''
    """Why the library file could not be used at start (empty: it could)."""
    library_failing: bool = False
    """The last lot library save failed."""
    quantity: Tolerance | None = None
    """Qn and T1 in force (the parameters'; None: not configured)."""
    lot_packs: list[PackDone] = field(default_factory=list)
    """The current lot's packs done (replaced whole by the worker thread's reports)."""
    packs_total: int = 0
    """Packs done since configure."""
    packs_timed_out: int = 0
    """Of them, done by a top-up timeout."""
    pack_open: Callable[[], tuple[int, float, int] | None] = field(default=lambda: None)
    """(id, weight g, grasps) of a pack waiting for its top-up; None: none."""

    def show_session(self, session: CellSession[Any]) -> None:
        """A cell session put in force: its model, Trend and library."""
        w, store, cfg = session.worker, session.store, session.model.config
        self.model, self.model_info = session.path, model_info(cfg)
        self.model_fingerprint = session.fingerprint
        self.pending, self.component = w.pending, w.component
        self.window, self.grasps_in_lot = w.posterior.n_grasps, w.since_reset
        if store is not None:
            self.library, self.library_lots = store.source, len(store.library)


def model_info(cfg: ModelConfig) -> str:
    """:attr:`NodeStats.model_info` of a model: Trend dim, depth range, input, region size."""
    region = f'{cfg.region_mm:g} mm' if cfg.region_mm else 'size unknown'
    return (
        f'trend_dim {cfg.trend_dim}, depths {cfg.depth_min_mm:g}-{cfg.depth_max_mm:g} mm, '
        f'input {cfg.input_px} px, region {region}'
    )


def _fmt(v: float, spec: str = '.6g') -> str:
    return 'nan' if not math.isfinite(v) else format(v, spec)


def _counts(counts: dict[str, int]) -> str:
    return ', '.join(f'{k} x{v}' for k, v in sorted(counts.items()))


def status_array(
    node_name: str,
    hardware_id: str,
    stats: NodeStats,
    rejected: dict[str, int],
    recent: dict[str, int],
    stamp: object,
    last_rejection: str = '',
) -> DiagnosticArray:
    """The DiagnosticArray of one status ``<node>: grasp weight prediction`` (module doc).

    ``rejected``: counts since start by reason; ``recent``: those of the last period;
    ``last_rejection``: :attr:`Rejections.last` (what ``trendid replay`` prints for an image
    the node refused).
    """
    total_rejected = sum(rejected.values())
    lat = np.array(stats.decision_ms)
    pending = stats.pending()
    s = DiagnosticStatus()
    s.name = f'{node_name}: grasp weight prediction'
    s.hardware_id = hardware_id
    if stats.lifecycle_state != 'active':
        message = [f'{stats.lifecycle_state}: not answering depth images']
    elif stats.decisions == 0 and stats.labelled_total == 0:
        message = ['ready, waiting for depth images']
    else:
        message = [
            f'{stats.decisions} decisions, {stats.labelled_total} labelled grasps, '
            f'{total_rejected} inputs rejected'
        ]
    errors, warnings = [], []
    if stats.journal_failing:
        errors.append(f'journal write failing (x{rejected.get("journal_write_failed", 0)})')
    if stats.library_failing:
        errors.append(f'lot library save failing (x{rejected.get("library_write_failed", 0)})')
    if stats.library_problem:
        warnings.append(stats.library_problem)
    if recent.get('internal_error'):
        errors.append(f'internal_error x{recent["internal_error"]} in the last period')
    if stats.stalled_s >= STALL_S:
        errors.append(
            f'Trend worker stuck: {pending} grasps waiting, none done for {stats.stalled_s:.0f} s'
        )
    inputs = {k: v for k, v in recent.items() if k not in FAULTS}
    if inputs:
        warnings.append(f'rejected in the last period: {_counts(inputs)}')
    if pending > LAG_WARN:
        warnings.append(f'Trend updates lag by {pending} grasps')
    s.level = DiagnosticStatus.OK
    if errors or warnings:
        s.level = DiagnosticStatus.ERROR if errors else DiagnosticStatus.WARN
    s.message = '; '.join(message + errors + warnings)
    values = {
        'model': stats.model,
        'model_info': stats.model_info,
        'model_fingerprint': stats.model_fingerprint,
        'model_swaps': str(stats.swaps),
        'model_swaps_refused': str(stats.swaps_refused),
        'model_swap_last_s': _fmt(stats.last_swap_s, '.3f'),
        'model_swap_last': stats.last_swap,
        'calibration': stats.calibration,
        'calibration_source': stats.calibration_source,
        'lifecycle_state': stats.lifecycle_state,
        'decisions': str(stats.decisions),
        'labelled_grasps_total': str(stats.labelled_total),
        'labelled_grasps_resumed': str(stats.resumed),
        'labelled_grasps_in_window': str(stats.window),
        'trend_updates': str(stats.updates),
        'trend_updates_pending': str(pending),
        'trend_worker_stalled_s': _fmt(stats.stalled_s, '.3f'),
        'trend_resets': str(stats.resets),
        'journal_failing': str(stats.journal_failing).lower(),
        'grasps_in_lot': str(stats.grasps_in_lot),
        'lot_detection': stats.lot_detection,
        'lot_changes_detected': str(stats.lot_changes_detected),
        'lot_changes_announced': str(stats.lot_changes_announced),
        'last_lot_change_score': _fmt(stats.last_lot_score),
        'last_lot_change_time': _fmt(stats.last_lot_time_s, '.3f'),
        'lot_component': stats.component,
        'lot_library': stats.library,
        'lot_library_lots': str(stats.library_lots),
        'lot_library_failing': str(stats.library_failing).lower(),
        'last_update_time': _fmt(stats.last_update_s, '.3f'),
        'last_update_ms': _fmt(stats.last_update_ms),
        'last_update_nll': _fmt(stats.last_nll),
        'mean_nll': _fmt(stats.mean_nll),
        'last_decision_ms': _fmt(lat[-1] if len(lat) else math.nan),
        'decision_ms_p50': _fmt(float(np.percentile(lat, 50)) if len(lat) else math.nan),
        'decision_ms_p99': _fmt(float(np.percentile(lat, 99)) if len(lat) else math.nan),
        'rejected_total': str(total_rejected),
        'rejected_last_period': str(sum(recent.values())),
        'last_rejection': last_rejection,
    }
    values.update(pack_values(stats))
    values.update(stats.fleet())
    values.update({f'rejected.{k}': str(v) for k, v in sorted(rejected.items())})
    s.values = [KeyValue(key=k, value=v) for k, v in values.items()]
    arr = DiagnosticArray()
    arr.header.stamp = stamp
    arr.status = [s]
    return arr


def pack_values(stats: NodeStats) -> dict[str, str]:
    """The ``/diagnostics`` keys of the packs and the current lot's compliance."""
    q, packs, o = stats.quantity, list(stats.lot_packs), stats.pack_open()
    nominal = q.nominal_g if q is not None else math.nan
    t1 = q.t1_g if q is not None else math.nan
    c = compliance([p.weight_g for p in packs], nominal, t1, [p.grasps for p in packs])
    return {
        'quantity_nominal_g': _fmt(nominal),
        'quantity_t1_g': _fmt(t1),
        'quantity_t1_source': q.source if q is not None else '',
        'packs_total': str(stats.packs_total),
        'packs_timed_out': str(stats.packs_timed_out),
        'pack_open_id': str(o[0]) if o is not None else '',
        'pack_open_weight_g': _fmt(o[1]) if o is not None else 'nan',
        'pack_open_grasps': str(o[2]) if o is not None else '0',
        'lot_packs': str(c.packs),
        'lot_pack_grasps_per_pack': _fmt(c.grasps_per_pack, '.4g'),
        'lot_pack_mean_g': _fmt(c.mean_g),
        'lot_packs_below_t1': str(c.below_t1),
        'lot_packs_below_t1_fraction': _fmt(c.below_t1_fraction, '.4g'),
        'lot_pack_rejects': str(c.rejects),
        'lot_giveaway_g': _fmt(c.giveaway_g, '.4g'),
        'lot_giveaway_pct': _fmt(c.giveaway_pct, '.4g'),
        'lot_compliance': c.verdict,
    }


def since(now: dict[str, int], before: dict[str, int]) -> dict[str, int]:
    """Counts added between two snapshots, by reason (reasons with none left out)."""
    return {k: v - before.get(k, 0) for k, v in now.items() if v > before.get(k, 0)}


def status_of(arr: DiagnosticArray, node_name: str) -> DiagnosticStatus | None:
    """The status of ``node_name`` in a DiagnosticArray (None if it holds none)."""
    for s in arr.status:
        if s.name.startswith(f'{node_name}:'):
            return s
    return None


def values_of(arr: DiagnosticArray, node_name: str) -> dict[str, str] | None:
    """Key/values of this node's status in a DiagnosticArray (None if it holds none)."""
    s = status_of(arr, node_name)
    return None if s is None else {kv.key: kv.value for kv in s.values}
