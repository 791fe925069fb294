# mypy: disable-error-code="no-untyped-call"
"""The node's side of the Trend worker (:class:`~trendid_ros.nodes.engine.WorkerReports`).

:class:`NodeReports` runs on the worker thread (in the journal refit: on configure's). It
counts into the node's :class:`NodeStats` and logs; what goes out on a topic it hands on:
``on_trend()`` after each update (the node publishes ``trend/state`` and ``/diagnostics``),
``on_lot(change)`` on each lot change (``trend/lot_change``), after which the lot that ended
goes to the fleet link. A grasp counts in ``labelled_grasps_total`` once it is journaled
(so the count is of grasps on disk; a failed append sets ``journal_failing`` until the next
one succeeds). The mean NLL is over the grasps since the start or the last lot change, and
so are the packs of ``lot_pack*`` (a pack counts once journaled, in the journal's order). A
changed library is saved to ``lots.json`` (a failure is counted as ``library_write_failed``
and sets ``library_failing`` until a save succeeds). Failures are counted by kind:
``trend_update_rolled_back``, ``journal_write_failed``, else ``internal_error``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from rclpy.clock import Clock
from rclpy.impl.rcutils_logger import RcutilsLogger

from trendid_ros.core.model.errors import TrendDivergedError
from trendid_ros.core.packs import PackDone
from trendid_ros.nodes.diagnostics import NodeStats, Rejections
from trendid_ros.nodes.engine import LotChanged, Update
from trendid_ros.nodes.fleet_link import FleetLink
from trendid_ros.nodes.journal import JournalError
from trendid_ros.nodes.lot_store import LotStore


class NodeReports:
    """What the worker reports, counted into ``stats`` (module docstring)."""

    def __init__(
        self,
        stats: NodeStats,
        rejections: Rejections,
        logger: RcutilsLogger,
        clock: Clock,
        store: LotStore | None,
        on_trend: Callable[[], None],
        on_lot: Callable[[LotChanged], None],
    ) -> None:
        """Count into ``stats``, reject into ``rejections``; ``store``: the lot library."""
        self._stats = stats
        self._rejections = rejections
        self._logger = logger
        self._clock = clock
        self._store = store
        self._on_trend = on_trend
        self._on_lot = on_lot
        self.fleet: FleetLink | None = None
        """Where a lot that ended is shared (set once the link exists; None: not shared)."""
        self.seen = time.monotonic()
        """When the worker last finished something, or was handed work while idle (the
        node's ``_on_weight`` sets it then), time.monotonic s."""
        self._nll_sum = 0.0
        self._nll_n = 0
        """NLLs summed in _nll_sum: the grasps since start or the last lot change."""
        self._journal_failed = False

    def stalled_s(self, pending: int) -> float:
        """How long ``pending`` queued grasps have waited with nothing finished, s (0: none)."""
        return max(0.0, time.monotonic() - self.seen) if pending else 0.0

    def labelled(self) -> None:
        """A grasp was journaled: count it."""
        self.seen = time.monotonic()
        self._stats.labelled_total += 1
        self._stats.journal_failing = self._journal_failed
        self._journal_failed = False

    def updated(self, update: Update | None) -> None:
        """Record the update (None: a reset), then the node publishes the Trend."""
        self.seen = time.monotonic()
        s = self._stats
        if update is None:
            s.window, self._nll_sum, s.mean_nll, s.last_nll = 0, 0.0, math.nan, math.nan
            self._nll_n = s.grasps_in_lot = 0
        else:
            s.updates += 1
            s.window = update.posterior.n_grasps
            s.grasps_in_lot = update.since_reset
            s.component = update.component
            s.last_update_s = self._clock.now().nanoseconds * 1e-9
            s.last_update_ms = 1e3 * update.seconds
            s.last_nll = update.nll
            self._nll_sum += update.nll
            self._nll_n += 1
            s.mean_nll = self._nll_sum / self._nll_n
        self._on_trend()

    def lot_changed(self, change: LotChanged) -> None:
        """Count and log the change; the node publishes it; share the lot that ended."""
        e, s = change.event, self._stats
        s.lot_changes_detected += e.reason == 'detected'
        s.lot_changes_announced += e.reason != 'detected'
        s.last_lot_score = e.score
        s.last_lot_time_s = e.t_s
        s.component = change.component
        s.library_lots = change.library_lots
        self._nll_sum, self._nll_n = 0.0, 0  # the firing grasp opens the new lot's mean
        s.lot_packs = []  # its packs are the old lot's (journaled before the change)
        ended = e.ended.lot_id if e.ended is not None else ''
        self._logger.info(
            f'lot change {change.changes} ({e.reason}'
            + (f', score {e.score:.3g}, onset {e.onset} grasps' if e.reason == 'detected' else '')
            + f') at {e.t_s:.3f} s: the lot {ended or "(not recorded)"} ended after '
            f'{e.grasps_in_lot} grasps; the new lot starts from {change.component}'
            + (f' ({change.library_lots} lots in the library)' if self._store is not None else '')
        )
        self._on_lot(change)
        if self.fleet is not None and e.ended is not None:
            self.fleet.publish(e.ended)

    def packed(self, done: PackDone) -> None:
        """Count a pack that is done into the current lot's."""
        s = self._stats
        s.lot_packs.append(done)  # one writer (this thread); readers copy it
        s.packs_total += 1
        s.packs_timed_out += done.reason == 'timeout'

    def library_changed(self) -> None:
        """Save the library; a failure is counted (the cell goes on)."""
        store = self._store
        if store is None:
            return
        try:
            store.save()
        except Exception as e:
            self._stats.library_failing = True
            self._rejections.reject('library_write_failed', f'lot library {store.path}: {e}')
            return
        self._stats.library_failing = False

    def failed(self, error: Exception) -> None:
        """Count the failure by kind (module docstring)."""
        self.seen = time.monotonic()
        if isinstance(error, TrendDivergedError):  # the tracker rolled it back
            self._rejections.reject('trend_update_rolled_back', str(error))
        elif isinstance(error, JournalError):
            self._journal_failed = True  # read by labelled(), which follows on this thread
            self._rejections.reject('journal_write_failed', str(error))
        else:
            self._rejections.internal('Trend update', error)
