# mypy: disable-error-code="no-untyped-call"
"""A configured node's lots: the library, the LotTracker and its Trend worker, the fleet link.

:class:`LotWiring` is made at configure, in this order: the library (``lot_library``:
``state_dir/lots.json`` through :class:`LotStore`; else none), the :class:`LotTracker` with the
lot parameters, the :class:`TrendWorker` over it reporting to one :class:`NodeReports` (with
the journal), and the fleet link (``fleet_topic``, given a library and a Trend model: every lot
this cell closes is published, every lot heard is learned on the worker thread, then counted in
``library_lots``). A library file of another model is re-seeded from the journal (the
calibration at configure; :mod:`.model_swap`) and saved. :meth:`LotWiring.refit` puts the
journal's current lot back (its features under the cell calibration at configure);
:meth:`LotWiring.swap_in` (a model swap, on the executor thread) replaces the worker and
library with a prepared model's and points the fleet link at its fingerprint, offering its
re-seeded lots; :meth:`LotWiring.close` (cleanup) stops the worker (it journals what is
queued and closes the lot into the library), then the link.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from rclpy.node import Node

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.lots import LotConfig, LotRecord, LotTracker
from trendid_ros.core.model import GraspModel, TrackerConfig
from trendid_ros.nodes.calibration_state import CalibrationState
from trendid_ros.nodes.diagnostics import NodeStats, Rejections
from trendid_ros.nodes.engine import (
    LotChanged,
    TrendWorker,
)
from trendid_ros.nodes.fleet_link import FleetLink
from trendid_ros.nodes.journal import Journal
from trendid_ros.nodes.lot_store import LotStore
from trendid_ros.nodes.model_swap import Prepared, current_lot, journal_lots, reseed_text
from trendid_ros.nodes.node_start import NodeStartError
from trendid_ros.nodes.params import NodeParams
from trendid_ros.nodes.worker_reports import NodeReports


class LotWiring:
    """The lot side of one configured node (module docstring)."""

    def __init__(
        self,
        node: Node,
        model: GraspModel,
        p: NodeParams,
        journal: Journal | None,
        stats: NodeStats,
        rejections: Rejections,
        on_trend: Callable[[], None],
        on_lot: Callable[[LotChanged], None],
        cal: CalibrationState | None = None,
    ) -> None:
        """Wire the lots of ``node`` (``on_trend``, ``on_lot``: :class:`NodeReports`).

        ``cal``: the cell calibration at configure (without one yet, a library of another
        model is not re-seeded but its records dropped).
        """
        calibration = cal.calibration if cal is not None else None
        self._model = model
        self._rejections = rejections
        self._stats = s = stats
        self._logger = node.get_logger()
        self._node = node
        self.cell = cell = node.get_fully_qualified_name()
        """The cell's name (its lots' ``cell``)."""
        self._reports_args = (s, rejections, self._logger, node.get_clock())
        self._callbacks = (on_trend, on_lot)
        self.store: LotStore | None = None
        """The lot library and its file (None: ``lot_library`` false)."""
        if p.lot_library:
            start = journal.lot_start_s if journal is not None else math.nan
            grasps_of = None
            if journal is not None and cal is not None and not cal.refit_missing():
                grasps_of = lambda: journal_lots(journal, None, cell, model, calibration).by_id  # noqa: E731
            self.store = LotStore.open(p.state_dir, model, cell, start, grasps_of)
            if self.store.problem:
                self._logger.error(self.store.problem)
                s.library_problem = self.store.problem
            if self.store.reseeded is not None:
                self._logger.info(f'lot library {self.store.path}: {reseed_text(self.store)}')
                self._save_reseeded(self.store)
            s.library = self.store.source
            s.library_lots = len(self.store.library.records)
        cfg = LotConfig(
            detect=p.lot_detection, threshold=p.lot_change_threshold, library=p.lot_library
        )
        library = self.store.library if self.store is not None else None
        tracker = LotTracker(model, TrackerConfig(), cfg, library, cell=cell)
        s.lot_detection = 'on' if p.lot_detection else 'off'
        s.component = tracker.component
        if journal is not None:
            s.lot_changes_detected = journal.report.lots
            s.lot_changes_announced = journal.report.resets
        self.reports = self.reports_for(self.store)
        """What the worker reports to."""
        self.worker = TrendWorker(tracker, self.reports, journal)
        """The Trend worker (started by the node once configured)."""
        s.pending = self.worker.pending
        self.fleet: FleetLink | None = None
        """The fleet link (None: no ``fleet_topic``, no library or no Trend)."""
        if p.fleet_topic and self.store is not None and model.trend_dim > 0:
            self.fleet = FleetLink(
                node,
                self.store.library.fingerprint,
                2 * model.trend_dim,
                self._learn,
                rejections.reject,
                p.fleet_topic,
                p.fleet_min_grasps,
            )
            self.fleet.offer(self.store.library.records)  # for late joiners: what it knows
            s.fleet = self.fleet.counts
            self.reports.fleet = self.fleet

    def reports_for(self, store: LotStore | None) -> NodeReports:
        """A :class:`NodeReports` of this node saving to ``store`` (a worker's)."""
        return NodeReports(*self._reports_args, store, *self._callbacks)

    def _save_reseeded(self, store: LotStore) -> None:
        try:
            store.save()
        except Exception as e:
            self._stats.library_failing = True
            self._rejections.reject('library_write_failed', f'lot library {store.path}: {e}')

    def swap_in(self, prepared: Prepared) -> None:
        """A prepared model's worker and library in place of these (executor thread).

        The old worker hands over what it kept and what is queued; the new one starts.
        """
        old, new = self.worker, prepared.worker
        new.take(old.hand_over(), old.changes)
        assert isinstance(prepared.reports, NodeReports)
        self.worker, self.reports, self.store = new, prepared.reports, prepared.store
        self._model = prepared.model
        s = self._stats
        s.pending = new.pending
        s.component = new.component
        s.window = new.posterior.n_grasps
        s.grasps_in_lot = new.since_reset
        if self.store is not None:
            s.library = self.store.source
            s.library_lots = len(self.store.library)
        if self.fleet is not None and self.store is not None:
            self.fleet.retarget(self.store.library.fingerprint, 2 * prepared.model.trend_dim)
            self.reports.fleet = self.fleet
            self.fleet.offer(self.store.library.records)
        new.start()

    def _learn(self, record: LotRecord, done: Callable[[bool], None]) -> None:
        """A lot heard on the fleet topic, for the worker; the library count follows."""

        def learned(added: bool) -> None:
            if added and self.store is not None:
                self._stats.library_lots = len(self.store.library)
            done(added)

        self.worker.learn(record, learned)

    def refit(
        self, journal: Journal, calibration: CellCalibration | None, missing: str = ''
    ) -> float:
        """The Trend state from the journal: the current lot's grasps (TrendWorker.resume).

        Features under ``calibration``, the cell's at configure (`engine.features_of`); a
        grasp whose image has no footprint volume under it is left out, counted as
        ``image_volume`` and logged. ``missing``: why the model has no calibration yet (the
        camera scale comes with camera_info, once active): NodeStartError if the lot has
        grasps to refit. Returns the newest image stamp of those grasps, s (-inf: none).
        """
        if missing and journal.count_since_reset:
            raise NodeStartError(
                f'the journal holds {journal.count_since_reset} grasps of the current lot to '
                f'refit and {missing}: set roi_mm_per_px (camera_info is heard only once active)'
            )
        t0 = time.perf_counter()
        lot = current_lot(journal, self._model, calibration)
        for reason in lot.no_volume:
            self._rejections.reject('image_volume', reason)
        self.worker.resume(lot.current, lot.last_change, lot.onset)
        s = self._stats
        s.window = self.worker.posterior.n_grasps
        s.grasps_in_lot = self.worker.since_reset
        s.component = self.worker.component
        n = journal.count_since_reset
        s.resumed = s.labelled_total = n
        r = journal.report
        store = self.store
        self._logger.info(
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
        return lot.newest_s

    def close(self) -> None:
        """Stop the worker (it journals what is queued, closes the lot), then the link."""
        self.worker.stop()
        if self.fleet is not None:
            self.fleet.close()
