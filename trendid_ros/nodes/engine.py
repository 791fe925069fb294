"""The node's compute, ROS-free: the decision on an image, and the Trend worker thread.

Decision (on the executor thread, never waits for an update): features f = F(image) (with the
footprint volumes under the cell calibration for a model that sees them); for the
K candidate depths a_k evenly spaced in [depth_min_mm, depth_max_mm],
(mu_k, sigma_k) = TrendPosterior.predict(f, a_k, t) with the newest posterior, and the
policy's choice k* (``max_in_tolerance``: argmax_k P(|w - target| <= tol); ``explore``:
uniform; ``average_quantity``: the lightest candidate meeting the pack's aim). A decision is
for one grasp of a pack (:class:`~trendid_ros.core.packs.GraspAim`: a top-up aims at the
pack's deficit, the target of every policy).

Trend worker (its own thread): takes labelled grasps in order from an unbounded FIFO (one
per grasp cycle, so it holds only the backlog). For each it first appends the grasp to the
journal (write, flush, fsync: on disk before anything acts on it, and off the decision
thread, where a 640x480 record's compression and fsync would hold decisions up for tens of
ms), then scores it against the posterior it had before (the online NLL), applies
``LotTracker.add`` and swaps the new immutable posterior in with one reference assignment,
which the next decision reads. When the tracker's detector fires (a lot change), the worker
reports that the library changed (the ended lot joined it; the node saves it), journals a
``lot`` record (after the grasp that fired it) and reports the change. Everything the worker
tells its owner goes through one :class:`WorkerReports` object. A reset (an announced lot
change) goes through the same FIFO (its journal record too), so it is journaled in order
with the grasps, but decisions see the new lot's prior at once: ``reset`` swaps the prior
posterior in before it returns, and grasps queued before it are journaled without being
applied (the reset discards them anyway, as a journal refit does); the worker then runs
``LotTracker.new_lot`` and reports the library and the change. Stopping journals what is
still queued, without updating, and closes the current lot into the library
(``LotTracker.close``, reported). A journal refit at start (:meth:`TrendWorker.resume`)
runs the same ``LotTracker.add`` in the caller's thread, so a restarted node reaches the same
state; a change detected during the refit (the node died between the grasp and its ``lot``
record) is journaled and reported then.

Model swap (:mod:`.swap_service`): ``hold`` applies what is queued, signals, then journals
(and counts) every grasp and reset but keeps it unapplied; ``release`` applies what was kept
(a refused swap); ``hand_over`` ends the thread and gives what was kept (journaled) and what
is queued (not yet) to the next worker's ``take``, which applies them in order, recomputing
the features of a grasp decided under another model from its image
(:attr:`LabelledItem.model`).
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from trendid_ros.core.calibration import CalibrationError, CellCalibration
from trendid_ros.core.lots import LotEvent, LotRecord, LotTracker
from trendid_ros.core.model import GraspModel, TrendPosterior
from trendid_ros.core.model.errors import ModelInputError, TrendDivergedError
from trendid_ros.core.packs import GraspAim, PackDone
from trendid_ros.core.policy import QuantityAim, choose_depth
from trendid_ros.core.session import FloatArray, Grasp, ImageArray
from trendid_ros.core.volume import VolumeInputError
from trendid_ros.nodes.journal import Journal, JournalError, LotMark
from trendid_ros.nodes.params import NodeParams, pack_config

FeatArray = npt.NDArray[np.float32]


@dataclass(frozen=True)
class Decision:
    """The node's answer to one image."""

    depths_mm: FloatArray
    """(K,) candidate depths, mm."""
    mu_g: FloatArray
    """(K,) predicted mean weight, g."""
    sigma_g: FloatArray
    """(K,) predicted std, g."""
    index: int
    """Chosen candidate."""
    feat: FeatArray
    """(Df,) features of the image (kept for the Trend update)."""
    model: GraspModel | None = None
    """The model the features are of (a swap recomputes them under the new one)."""
    calibration: CellCalibration | None = None
    """The cell calibration the features were computed under."""
    aim: GraspAim | None = None
    """The grasp's pack and aim (None: one grasp a pack, aimed at target_weight_g)."""

    @property
    def target_g(self) -> float:
        """What the grasp aims at, grams (a top-up: the pack's deficit)."""
        return self.aim.target_g if self.aim is not None else math.nan

    @property
    def depth_mm(self) -> float:
        """Chosen insertion depth, mm."""
        return float(self.depths_mm[self.index])


def candidate_depths(p: NodeParams) -> FloatArray:
    """a_k = depth_min + k (depth_max - depth_min) / (K - 1), k = 0..K-1."""
    return np.linspace(p.depth_min_mm, p.depth_max_mm, p.num_candidates)


class ImageVolumeError(ValueError):
    """An image without a footprint volume under the cell calibration: a rejected input.

    No valid pixel under the footprint, a floor nearer than the surface, a footprint larger
    than the image; not a fault of the node.
    """


def features_of(
    model: GraspModel, image_mm: ImageArray, calibration: CellCalibration | None
) -> FeatArray:
    """(Df,) features of one (H, W) image under the cell's calibration.

    ``calibration`` None: the model's training one (`GraspModel.features`; a model with inputs
    ``cnn`` ignores it). ImageVolumeError with the reason for an image the volume cannot be
    computed from; any other failure is the caller's fault and propagates.
    """
    try:
        feat: FeatArray = model.features(image_mm[None], calibration)[0]
    except ModelInputError as e:
        if isinstance(e.__cause__, VolumeInputError | CalibrationError):
            raise ImageVolumeError(str(e)) from e
        raise
    return feat


def decide(
    model: GraspModel,
    posterior: TrendPosterior,
    image_mm: ImageArray,
    t_s: float,
    p: NodeParams,
    rng: np.random.Generator,
    calibration: CellCalibration | None = None,
    aim: GraspAim | None = None,
) -> Decision:
    """Predict for the K candidates and choose one (module docstring).

    ``calibration``: the cell's (`features_of`; ImageVolumeError for an image without a
    footprint volume). ``aim``: the grasp's pack and aim (None: the first grasp of a pack of
    one, under the parameters' pack rule).
    """
    feat = features_of(model, image_mm, calibration)
    depths = candidate_depths(p)
    mu, sigma = posterior.predict(model, feat, depths, t_s)
    target, quantity = p.target_weight_g, None
    if aim is not None:
        target, quantity = aim.target_g, aim.quantity
    elif p.policy == 'average_quantity':
        tol = pack_config(p).tolerance
        quantity = QuantityAim(tol.nominal_g, tol.lower_t1_g, p.quantity_tail_bound)
    k = choose_depth(depths, mu, sigma, target, p.tolerance_g, p.policy, rng, quantity)
    return Decision(depths, mu, sigma, int(k), feat, model, calibration, aim)


def gaussian_nll(y: float, mu: float, sigma: float) -> float:
    """(y - mu)^2 / (2 sigma^2) + log(2 pi sigma^2) / 2, nats."""
    return 0.5 * ((y - mu) / sigma) ** 2 + math.log(sigma) + 0.5 * math.log(2 * math.pi)


@dataclass(frozen=True)
class LabelledItem:
    """One labelled grasp for the worker: features, executed depth, weight, time."""

    feat: FeatArray
    """(Df,) features of the grasp's image."""
    depth_mm: float
    """Executed depth, mm."""
    weight_g: float
    """Weight, g."""
    t_s: float
    """Grasp time (image stamp), s."""
    image_mm: ImageArray | None = None
    """The grasp's image, for the journal (None: not journaled)."""
    decided_depth_mm: float = math.nan
    """Depth the decision asked for, mm (journaled alongside)."""
    model: GraspModel | None = None
    """The model ``feat`` is of (None: the worker's); another one's: recomputed from the
    image under the worker's model (a grasp decided before a model swap)."""
    calibration: CellCalibration | None = None
    """The cell calibration ``feat`` was computed under."""
    pack: PackDone | None = None
    """The pack this grasp completed (journaled right after the grasp; None: none)."""


@dataclass(frozen=True)
class _Pack:
    """A pack done without a grasp (a timeout, a lot change), for the journal."""

    done: PackDone


@dataclass(frozen=True)
class Update:
    """What one Trend update did."""

    posterior: TrendPosterior
    """The new posterior."""
    nll: float
    """NLL of the grasp under the posterior before it (the online, prequential score)."""
    seconds: float
    """Time spent in ``LotTracker.add``."""
    since_reset: int
    """Labelled grasps applied in the current lot (since the start or the last lot change)."""
    component: str
    """Where the current lot started: a library lot_id or ``population``."""


@dataclass(frozen=True)
class LotChanged:
    """A lot change the worker made (detected in an update, or an announced reset)."""

    event: LotEvent
    """The tracker's event (reason, score, stamp, the lot that ended, onset)."""
    component: str
    """Where the new lot started: a library lot_id or ``population``."""
    changes: int
    """Lot changes so far (journal included), this one counted."""
    library_lots: int
    """Lots in the library after it (0 without a library)."""


@dataclass(frozen=True)
class _Reset:
    t_s: float
    """When the reset was asked (node clock, or the announcement's stamp), s."""
    material: str = ''
    """The new lot's material ('' = unchanged)."""
    batch: str = ''
    """The new lot's batch code ('' = none)."""


@dataclass(frozen=True)
class _Learn:
    """A lot another cell closed (fleet), for the library (``done(added)`` on the worker)."""

    record: LotRecord
    done: Callable[[bool], None]


@dataclass(frozen=True)
class _Hold:
    """From here on journal, but do not apply (a model swap is being prepared)."""

    on_held: Callable[[], None]
    """Runs on the worker thread once everything queued before is applied."""


@dataclass(frozen=True)
class _Journaled:
    """An item an earlier worker journaled (and counted) but did not apply."""

    item: object


_STOP = object()
_RELEASE = object()


class WorkerReports(Protocol):
    """What a :class:`TrendWorker` tells its owner (one object, five reports).

    On the worker thread, or on the caller's in :meth:`TrendWorker.apply` and
    :meth:`TrendWorker.resume` (the refit).
    """

    def labelled(self) -> None:
        """A grasp was journaled (or taken, without a journal), before its update."""

    def updated(self, update: Update | None) -> None:
        """An update was applied; None: an announced lot change (a reset) was."""

    def lot_changed(self, change: LotChanged) -> None:
        """A lot change, reported before that change's :meth:`updated`."""

    def library_changed(self) -> None:
        """A lot joined the tracker's library (one ended, or was heard): time to save it."""

    def packed(self, done: PackDone) -> None:
        """A pack that is done was journaled (or taken, without a journal), in order."""

    def failed(self, error: Exception) -> None:
        """A journal write, a library save or an update raised; the worker goes on."""


class TrendWorker:
    """Applies labelled grasps to a LotTracker on a thread of its own (module docstring)."""

    def __init__(
        self, tracker: LotTracker, reports: WorkerReports, journal: Journal | None = None
    ) -> None:
        """Worker for ``tracker`` (and its model), reporting to ``reports``.

        ``journal``: where grasps and lot changes are appended (None: not journaled); the lot
        changes it holds count in :attr:`changes`.
        """
        self._model = tracker.model
        self._tracker = tracker
        self._reports = reports
        self._journal = journal
        self.changes = journal.report.lots + journal.report.resets if journal is not None else 0
        """Lot changes so far, the journal's included."""
        self._stopping = False
        self._busy = False
        self._fifo: deque[object] = deque()
        self._cv = threading.Condition()
        self._thread = threading.Thread(target=self._run, name='trend-worker', daemon=True)
        self._resets_queued = 0
        self._holding = False
        self._handing_over = False
        self._held: list[object] = []
        self._prior: TrendPosterior = tracker.prior
        """Where every new lot starts (a fresh lot's prior: the population's); taken before
        any refit."""
        self.posterior: TrendPosterior = tracker.posterior
        """The newest posterior (replaced whole, so reading it is thread-safe)."""
        self.component: str = tracker.component
        """Where the current lot started (replaced whole)."""

    def apply(self, item: LabelledItem) -> Update:
        """One update, in the caller's thread (the worker's, or the benchmark's)."""
        item = self._own_features(item)
        before = self.posterior
        mu, sigma = before.predict(self._model, item.feat, np.array([item.depth_mm]), item.t_s)
        nll = gaussian_nll(item.weight_g, float(mu[0]), float(sigma[0]))
        t0 = time.perf_counter()
        step = self._tracker.add(item.feat, item.depth_mm, item.weight_g, item.t_s)
        seconds = time.perf_counter() - t0
        with self._cv:
            if not self._resets_queued:  # else a reset came meanwhile: decisions keep its prior
                self.posterior = step.posterior
                self.component = step.component
        update = Update(step.posterior, nll, seconds, self._tracker.grasps_in_lot, step.component)
        if step.change is not None:
            self._changed(step.change, step.posterior)
        return update

    def _own_features(self, item: LabelledItem) -> LabelledItem:
        """``item`` with features of this worker's model (recomputed if another's)."""
        if item.model is None or item.model is self._model or item.image_mm is None:
            return item
        feat = features_of(self._model, item.image_mm, item.calibration)
        return dataclasses.replace(item, feat=feat, model=self._model)

    def _changed(self, event: LotEvent, post: TrendPosterior) -> None:
        """After a lot change: report the library, journal a detected one, report it."""
        self.changes += 1
        self._library_changed()
        if event.reason == 'detected' and self._journal is not None:
            start = math.nan  # the stamp of the new lot's first grasp
            if 0 < event.onset <= post.n_grasps:
                start = float(post.times_s[-event.onset])
            mark = LotMark(
                'detected',
                event.t_s,
                event.score,
                event.onset,
                start,
                event.grasps_in_lot,
                event.ended.lot_id if event.ended is not None else '',
                self._tracker.component,
            )
            try:
                self._journal.append_reset(mark)
            except JournalError as e:
                self._reports.failed(e)
        library = self._tracker.library
        self._reports.lot_changed(
            LotChanged(
                event,
                self._tracker.component,
                self.changes,
                len(library.records) if library is not None else 0,
            )
        )

    def _library_changed(self) -> None:
        try:
            self._reports.library_changed()
        except Exception as e:  # the cell goes on; diagnostics report the fault
            self._reports.failed(e)

    def resume(self, items: list[LabelledItem], mark: LotMark | None, onset: int = 0) -> None:
        """Rebuild the current lot from the journal (its grasps and the change it began with).

        ``onset``: the first items, journaled before ``mark`` (a detected change's onset).

        `LotTracker.resume` puts the lot's start back as the live tracker had it (the onset
        grasps refitted from the journaled component, the ended lot masked); the rest go
        through `LotTracker.add` as they did live: an update that diverges is skipped (it was
        rolled back live too), and a change detected on the way (the node died before
        journaling it) is journaled and reported.
        """
        if mark is not None and mark.reason == 'announced' and (mark.batch or mark.material):
            self._tracker.new_lot('announced', mark.t_s, mark.material or None, mark.batch)
            self.posterior = self._tracker.posterior
            self.component = self._tracker.component
        if not items:
            return
        grasps = [(i.feat, i.depth_mm, i.weight_g, i.t_s) for i in items]
        t = self._tracker
        t.resume(
            grasps[:onset],
            onset,
            mark.component if mark is not None else '',
            mark.ended_lot if mark is not None else '',
        )
        for g in grasps[onset:]:
            try:
                step = t.add(*g)
            except TrendDivergedError as e:
                self._reports.failed(e)
                continue
            if step.change is not None:
                self._changed(step.change, step.posterior)
        self.posterior = t.posterior
        self.component = t.component

    def new_lot_now(self, t_s: float, material: str = '', batch: str = '') -> None:
        """An announced lot change, in the caller's thread (the worker runs this).

        ``material`` '' keeps the current one; ``batch``: the new lot's batch code (it starts
        from a library lot of that batch, `LotTracker.new_lot`).
        """
        event = self._tracker.new_lot('announced', t_s, material or None, batch)
        self.posterior = self._tracker.posterior
        self.component = self._tracker.component
        self._changed(event, self.posterior)
        self._reports.updated(None)

    @property
    def since_reset(self) -> int:
        """Labelled grasps applied in the current lot."""
        return self._tracker.grasps_in_lot

    def start(self) -> None:
        """Start the worker thread."""
        self._thread.start()

    def submit(self, item: LabelledItem) -> None:
        """Queue a labelled grasp (returns at once)."""
        self._put(item)

    def submit_pack(self, done: PackDone) -> None:
        """Queue a pack done without a grasp (journaled in order with the grasps)."""
        self._put(_Pack(done))

    def reset(self, t_s: float, material: str = '', batch: str = '') -> None:
        """Back to the prior for every decision from now on; the lot change itself is queued.

        The grasps queued before it are journaled, then discarded with the tracker's state.
        ``t_s``: when it was asked (the node's clock), s. ``material``, ``batch``: the new
        lot's facts (`new_lot_now`); decisions use the batch's start once the worker has
        taken the change (the population prior until then).
        """
        with self._cv:
            self._resets_queued += 1
            self.posterior = self._prior
            self._fifo.append(_Reset(t_s, material, batch))
            self._cv.notify_all()

    def learn(self, record: LotRecord, done: Callable[[bool], None]) -> None:
        """Queue a lot another cell closed (fleet.py).

        It is added on the worker thread (the library saved when it is new), then
        ``done(added)`` runs there.
        """
        self._put(_Learn(record, done))

    def _learn_now(self, item: _Learn) -> None:
        added = self._tracker.add_record(item.record)
        if added:
            self._library_changed()
        item.done(added)

    def hold(self, on_held: Callable[[], None]) -> None:
        """Apply what is queued, then ``on_held()`` (worker thread); then journal, not apply.

        For a model swap: from ``on_held`` on, grasps and resets are journaled (durable, as
        ever) and kept for :meth:`hand_over` (or :meth:`release`).
        """
        self._put(_Hold(on_held))

    def release(self) -> None:
        """Back from :meth:`hold` (a refused swap): what was kept is applied, in order."""
        self._put(_RELEASE)  # after what is queued: the worker keeps that too, then applies

    def hand_over(self, timeout_s: float = 10.0) -> list[object]:
        """End the thread of a holding worker; what it kept, then what is queued, in order.

        The worker is done: nothing of it runs again (no :meth:`stop`, no lot closed).
        """
        with self._cv:
            self._handing_over = True
            self._cv.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        with self._cv:
            items: list[object] = [_Journaled(i) for i in self._held]
            items += [i for i in self._fifo if i is not _STOP]
            self._held.clear()
            self._fifo.clear()
        return items

    def take(self, items: list[object], changes: int) -> None:
        """Before :meth:`start`: a predecessor's items first (:meth:`hand_over`).

        ``changes``: its lot-change count. A reset among them puts decisions on the prior.
        """
        resets = sum(isinstance(getattr(i, 'item', i), _Reset) for i in items)
        with self._cv:
            self.changes = changes
            self._fifo.extendleft(reversed(items))
            self._resets_queued += resets
            if resets:
                self.posterior = self._prior

    def pending(self) -> int:
        """Queued items not yet applied."""
        with self._cv:
            return len(self._fifo)

    def stop(self, timeout_s: float = 10.0) -> None:
        """Journal what is queued (no more updates), end the thread, close the current lot.

        The lot joins the library (saved) only if the thread ended (else it may still be
        updating the tracker).
        """
        with self._cv:
            self._stopping = True
            self._fifo.append(_STOP)
            self._cv.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        if self._thread.is_alive():
            return
        try:
            closed = self._tracker.close()
        except Exception as e:
            self._reports.failed(e)
            return
        if closed is not None:
            self._library_changed()

    def wait_idle(self, timeout_s: float) -> bool:
        """Block until the FIFO is empty and no update runs; False on timeout."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while self._fifo or self._busy:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)
        return True

    def _journal_item(self, item: object) -> None:
        """Append a grasp or a reset record to the journal (durably) before acting on it."""
        journal = self._journal
        try:
            if journal is not None and isinstance(item, _Reset):
                t = self._tracker
                mark = LotMark(
                    'announced',
                    item.t_s,
                    grasps_in_lot=t.grasps_in_lot,
                    material=item.material,
                    batch=item.batch,
                )
                journal.append_reset(dataclasses.replace(mark, ended_lot=t.lot_id))
            elif (
                journal is not None
                and isinstance(item, LabelledItem)
                and item.image_mm is not None
            ):
                grasp = Grasp(item.image_mm, item.depth_mm, item.weight_g, item.t_s)
                journal.append_grasp(grasp, item.decided_depth_mm)
        except JournalError as e:
            self._reports.failed(e)  # the cell goes on; diagnostics report the fault
        if isinstance(item, LabelledItem):
            self._reports.labelled()
        done = item.pack if isinstance(item, LabelledItem) else None
        if isinstance(item, _Pack):
            done = item.done
        if done is not None:
            try:
                if journal is not None:
                    journal.append_pack(done)
            except JournalError as e:
                self._reports.failed(e)
            self._reports.packed(done)

    def _reset_queued(self) -> bool:
        with self._cv:
            return self._resets_queued > 0

    def _put(self, item: object) -> None:
        with self._cv:
            self._fifo.append(item)
            self._cv.notify_all()

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._fifo and not self._handing_over:
                    self._cv.wait()
                if self._handing_over:
                    return
                item = self._fifo.popleft()
                self._busy = item is not _STOP
            if item is _STOP:
                return
            try:
                if isinstance(item, _Journaled):
                    item = item.item
                else:
                    self._journal_item(item)
                if self._stopping:
                    continue
                if isinstance(item, _Hold):
                    self._holding = True
                    item.on_held()
                    continue
                if item is _RELEASE:
                    with self._cv:
                        self._fifo.extendleft(reversed([_Journaled(i) for i in self._held]))
                        self._held.clear()
                    self._holding = False
                    continue
                if self._holding:
                    with self._cv:
                        self._held.append(item)
                    continue
                if isinstance(item, _Reset):
                    with self._cv:
                        self._resets_queued -= 1
                    self.new_lot_now(item.t_s, item.material, item.batch)
                elif isinstance(item, LabelledItem) and not self._reset_queued():
                    self._reports.updated(self.apply(item))
                elif isinstance(item, _Learn):
                    self._learn_now(item)
            except Exception as e:  # an update must never end the worker
                self._reports.failed(e)
            finally:
                with self._cv:
                    self._busy = False
                    self._cv.notify_all()
