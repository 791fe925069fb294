"""What a configured node runs under one model: its :class:`CellSession`, made by one factory.

A session holds everything that depends on the model: the model (its path, depth range and
region envelope), the cell calibration state (:class:`CalibrationState`, its context the
model's training calibrations and the camera's f), the lot library (:class:`LotStore`), the
Trend worker and its `LotTracker` (the current lot refitted from the journal) with what it
reports to, and the fingerprint the library and the fleet link go by. It makes no ROS entity
(no rclpy node, publisher or service): the node installs a session whole, on its executor
thread, and only the session's worker and calibration change it after that.

:func:`open_session` makes one, for configure ("a swap from nothing", ``previous`` None) and
for a model swap (:mod:`.swap_service`, ``previous`` the session in force, its worker held):

1. the calibration under the new model (the camera's f carried over from ``previous``);
2. the journal's lots under the new model (:func:`journal_lots`, `Journal.lots`: the cut rule
   and the calibration in force are `journal.read_lots`'): a swap reads the journal up to
   ``end`` (the size when the worker held), every lot; configure refits the current lot as
   the journal found it on opening and reads every lot only to re-seed a library file of
   another model;
3. the library: configure opens ``state_dir/lots.json`` (`LotStore.open`); a swap re-seeds
   the session's library (`core.lots.reseed`: the new model's training seeds, each old lot
   refitted from its journal grasps, the rest dropped), source ``reseeded``;
4. the `LotTracker` and the `TrendWorker` over it (not started), the current lot refitted
   (`TrendWorker.resume`) exactly alike in both, so a swapped node and a fresh node on the
   same state_dir agree to the last bit;
5. a re-seeded library saved (last: a failure before leaves the old file; a swap fails,
   configure counts it and goes on).

Without a ``state_dir`` there is no journal: the current lot starts afresh and the in-memory
library holds the model's training seeds.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Generic, TypeVar

from trendid_ros.core.calibration import CalibrationError, CellCalibration
from trendid_ros.core.lots import LotConfig, LotLibrary, LotTracker, model_fingerprint
from trendid_ros.core.lots.reseed import GraspRow, reseed
from trendid_ros.core.model import GraspModel, TrackerConfig
from trendid_ros.core.session import Grasp
from trendid_ros.nodes.calibration_state import CalibrationState
from trendid_ros.nodes.cell_calibration import CalibrationContext, resolve
from trendid_ros.nodes.cell_calibration import check as check_params
from trendid_ros.nodes.engine import (
    ImageVolumeError,
    LabelledItem,
    TrendWorker,
    WorkerReports,
    features_of,
)
from trendid_ros.nodes.journal import Journal, JournaledLot, LotMark, grasp_of
from trendid_ros.nodes.lot_store import LotStore
from trendid_ros.nodes.params import NodeParams

R = TypeVar('R', bound=WorkerReports)


class SwapRefusedError(ValueError):
    """The model cannot serve this node (the message says why); nothing changed."""


class SessionError(RuntimeError):
    """A session cannot be opened (the message says why)."""


def load_checked(
    loader: Callable[[str], GraspModel], path: str, p: NodeParams, camera_focal_px: float
) -> GraspModel:
    """The model of ``path`` if it can serve ``p`` (`check`); SwapRefusedError if not."""
    if not path or not Path(path).is_file():
        raise SwapRefusedError(f'model_path {path!r}: no such file')
    try:
        model = loader(path)
    except Exception as e:  # a checkpoint error, or what the loader says
        raise SwapRefusedError(str(e)) from e
    check(model, p, camera_focal_px)
    return model


def check(model: GraspModel, p: NodeParams, camera_focal_px: float) -> None:
    """SwapRefusedError unless ``model`` fits ``p``: range, region, a complete calibration.

    ``camera_focal_px``: the newest accepted ``camera_info`` f (0: none).
    """
    cfg = model.config
    ctx = CalibrationContext(cfg.inputs, model.calibrations, camera_focal_px)
    rng = (float(cfg.depth_min_mm), float(cfg.depth_max_mm))
    bad = check_params(p, rng, float(cfg.region_mm), ctx)
    if bad:
        raise SwapRefusedError('; '.join(f'{k}: {v}' for k, v in bad.items()))
    if not ctx.uses_volume:
        return
    r = resolve(p, ctx)
    try:
        cal = r.calibration()
    except CalibrationError as e:
        raise SwapRefusedError(f'the cell calibration is invalid for this model: {e}') from e
    if cal is None:
        raise SwapRefusedError(
            f'the model computes footprint volumes (inputs {cfg.inputs}) and needs a cell '
            f'calibration; missing: {", ".join(r.missing)} (calibration_* parameters, '
            'roi_mm_per_px or camera_info)'
        )


@dataclass
class RefitLots:
    """The journal's lots under one model (:func:`journal_lots`, :func:`current_lot`)."""

    by_id: dict[str, list[GraspRow]] = field(default_factory=dict)
    """lot_id -> its grasps with features (every lot, the current one included)."""
    current: list[LabelledItem] = field(default_factory=list)
    """The current lot's grasps (what a restart refits)."""
    onset: int = 0
    """Of them, those journaled before the change the lot began with (its onset)."""
    start_s: float = math.nan
    """Stamp of the current lot's first grasp (NaN: none)."""
    newest_s: float = -math.inf
    """Newest stamp of the current lot's grasps (-inf: none)."""
    change: LotMark | None = None
    """The change the current lot began with (None: none)."""
    no_volume: list[str] = field(default_factory=list)
    """Why grasps were left out (no footprint volume under the calibration)."""

    def take_current(self, lot: JournaledLot[LabelledItem | None]) -> None:
        """``lot`` (with features) is the current lot."""
        self.current = _items(lot)
        self.onset = sum(g.value is not None for g in lot.grasps[: lot.onset])
        self.start_s = lot.start_s
        self.newest_s = max((g.t_s for g in lot.grasps), default=-math.inf)
        self.change = lot.change

    def featurer(
        self, model: GraspModel, calibration: CellCalibration | None
    ) -> Callable[[Grasp], LabelledItem | None]:
        """A grasp's item under ``model`` and ``calibration``; None (why noted) without volume."""

        def item(g: Grasp) -> LabelledItem | None:
            try:
                f = features_of(model, g.image_mm, calibration)
            except ImageVolumeError as e:
                self.no_volume.append(f'journal grasp at {g.t_s:.3f} s: {e}')
                return None
            return LabelledItem(f, g.depth_mm, g.weight_g, g.t_s)

        return item


def journal_lots(
    journal: Journal,
    end: int | None,
    cell: str,
    model: GraspModel,
    calibration: CellCalibration | None,
) -> RefitLots:
    """The journal's lots up to byte ``end`` (`Journal.lots`), features under ``model``."""
    out = RefitLots()
    item = out.featurer(model, calibration)
    for lot in journal.lots(lambda body: item(grasp_of(body)), end):
        if lot.grasps:
            rows = [(i.feat, i.depth_mm, i.weight_g, i.t_s) for i in _items(lot)]
            out.by_id[lot.lot_id(cell)] = rows
        out.take_current(lot)
    return out


def _items(lot: JournaledLot[LabelledItem | None]) -> list[LabelledItem]:
    return [g.value for g in lot.grasps if g.value is not None]


def current_lot(
    journal: Journal, model: GraspModel, calibration: CellCalibration | None
) -> RefitLots:
    """The journal's current lot as of opening, features under ``model`` (no ``by_id``)."""
    out = RefitLots()
    item = out.featurer(model, calibration)
    out.take_current(journal.current.map(lambda g: item(journal.grasp_at(g.offset))))
    return out


@dataclass(frozen=True)
class Cell(Generic[R]):
    """What a cell's sessions are opened into: what lives from configure to cleanup."""

    name: str
    """The cell's name (the node's fully qualified name; its lots' ``cell``)."""
    journal: Journal | None
    """The journal (None: no ``state_dir``)."""
    reports_for: Callable[[LotStore | None], R]
    """What a session's worker reports to, saving to its library."""


@dataclass
class CellSession(Generic[R]):
    """What depends on the model (module docstring); installed whole, replaced whole."""

    model: GraspModel
    path: str
    """Its checkpoint (``model_path``)."""
    cal: CalibrationState
    """The cell calibration under it (the node puts parameter and camera changes in)."""
    store: LotStore | None
    """The lot library (None: ``lot_library`` off)."""
    worker: TrendWorker
    """The Trend worker over its `LotTracker` (started once installed)."""
    reports: R
    """What the worker reports to."""
    fingerprint: str
    """The library's and the fleet link's fingerprint (the model's)."""
    refit: RefitLots
    """What the refit read of the journal (the current lot, grasps left out)."""
    save_problem: str = ''
    """Why saving a re-seeded library at configure failed (empty: it did not)."""

    @property
    def depth_range(self) -> tuple[float, float]:
        """The model's trained depth range, mm."""
        cfg = self.model.config
        return float(cfg.depth_min_mm), float(cfg.depth_max_mm)

    @property
    def region_mm(self) -> float:
        """The model's trained region side, mm (0: unknown)."""
        return float(self.model.config.region_mm)


def open_session(
    cell: Cell[R],
    model: GraspModel,
    path: str,
    p: NodeParams,
    previous: CellSession[R] | None = None,
    end: int | None = None,
) -> CellSession[R]:
    """The session of ``model`` (module docstring), its worker not started.

    SessionError if the journal's current lot cannot be refitted (no camera scale yet);
    exceptions of a swap's steps propagate (nothing of ``previous`` changed).
    """
    f = previous.cal.ctx.camera_focal_px if previous is not None else 0.0
    cal = CalibrationState(CalibrationContext(model.config.inputs, model.calibrations, f))
    cal.use(p)
    missing, j = cal.refit_missing(), cell.journal
    if missing and j is not None and j.count_since_reset:
        raise SessionError(
            f'the journal holds {j.count_since_reset} grasps of the current lot to refit and '
            f'{missing}: set roi_mm_per_px (camera_info is heard only once active)'
        )
    lots = RefitLots()
    if j is not None and previous is not None:
        lots = journal_lots(j, end, cell.name, model, cal.calibration)
    elif j is not None:
        lots = current_lot(j, model, cal.calibration)
    store = None
    if p.lot_library and previous is None:
        c = cal.calibration
        by_id = (
            None
            if j is None or missing
            else (lambda: journal_lots(j, None, cell.name, model, c).by_id)
        )
        store = LotStore.open(p.state_dir, model, cell.name, lots.start_s, by_id)
    elif p.lot_library and previous is not None and previous.store is not None:
        store = reseeded_store(previous.store, model, lots, cell.name)
    library = store.library if store is not None else None
    cfg = LotConfig(
        detect=p.lot_detection, threshold=p.lot_change_threshold, library=p.lot_library
    )
    tracker = LotTracker(model, TrackerConfig(), cfg, library, cell=cell.name)
    reports = cell.reports_for(store)
    worker = TrendWorker(tracker, reports, j)
    worker.resume(lots.current, lots.change, lots.onset)
    problem = ''
    if store is not None and store.reseeded is not None:
        try:
            store.save()
        except Exception as e:
            if previous is not None:
                raise
            problem = f'lot library {store.path}: {e}'
    fp = library.fingerprint if library is not None else model_fingerprint(model)
    return CellSession(model, path, cal, store, worker, reports, fp, lots, problem)


def reseeded_store(old: LotStore, model: GraspModel, lots: RefitLots, cell: str) -> LotStore:
    """``old``'s library under ``model`` (`core.lots.reseed`), at ``old``'s path, unsaved.

    The current lot's own record (a clean stop closed it into the file) is left out, as
    `LotStore.open` does.
    """
    r = reseed(model, old.library.records, lots.by_id)
    keep = [x for x in r.library.records if not (x.cell == cell and x.t_start_s == lots.start_s)]
    library = LotLibrary(r.library.fingerprint, keep)
    dropped = len(r.library) - len(keep)
    return LotStore(library, old.path, 'reseeded', dropped=dropped, reseeded=r)


def reseed_text(store: LotStore) -> str:
    """What re-seeding made of a library (for the log and the service's message)."""
    r = store.reseeded
    if r is None:
        return f'{len(store.library)} lots'
    return (
        f're-seeded under model {r.library.fingerprint[:12]}: {len(store.library)} lots '
        f'({r.seeded} training seeds, {r.refitted} refitted from the journal, '
        f'{len(r.dropped)} dropped: their grasps are not in the journal)'
    )


def refit_text(session: CellSession[R], journal: Journal, seconds: float) -> str:
    """The log line of a configure's refit."""
    r, store, n = journal.report, session.store, journal.count_since_reset
    lib = '; lot library off'
    if store is not None:
        left = f' ({store.dropped} copy of the resumed lot left out)' if store.dropped else ''
        lib = (
            f'; lot library {store.path or "(in memory)"}: {store.source}, '
            f'{len(store.library.records)} lots{left}'
        )
    return (
        f'journal {r.path}: {r.grasps} labelled grasps, {r.lots} detected lot changes, '
        f'{r.resets} resets; Trend state refitted on the {n} grasps of the current lot in '
        f'{seconds:.2f} s{lib}'
    )
