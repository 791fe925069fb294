"""A new model for a running node: checked, its lot library re-seeded, its Trend refitted.

No rclpy here; the node (``~/load_model``, or configure with another ``model_path``) wires
it. What a swap does, off the executor thread (decisions go on under the old model):

1. :func:`check` the model against the node's parameters and cell calibration: the depth
   range and region, and for a model that computes footprint volumes a complete calibration
   (`cell_calibration.check`, `resolve`); a problem refuses the swap, nothing changed;
2. the Trend worker holds (`TrendWorker.hold`): everything queued before is applied, then
   grasps are journaled (durable, as ever) but kept, not applied; ``end`` = the journal's
   size then;
3. :func:`prepare`: the journal up to ``end`` read once (:func:`journal_lots`: each lot's
   grasps, by lot_id, features under the new model), the library re-seeded
   (`core.lots.reseed`: the new model's training seeds, each old lot refitted from its
   journal grasps, the rest dropped) and saved under the new fingerprint (atomic: a crash
   leaves the old file or the new one), and a new `TrendWorker` whose current lot is refitted
   from the journal (`TrendWorker.resume`) exactly as a node configured with the new model
   would (so the two agree to the last bit);
4. the node switches on its executor thread (atomic for every callback): the old worker
   hands over what it kept and what is queued (`TrendWorker.hand_over`, `take`: features of
   grasps decided under the old model are recomputed under the new one), the model,
   calibration and worker are replaced, the new worker starts.

A refused or failed step 3 releases the hold (`TrendWorker.release`): the old worker applies
what it kept, the old model serves on. The journal's lots are `Journal.lots`'
(`journal.read_lots`: the cut rule and the calibration in force in one place); every grasp
has its features computed under the new model, one image at a time. Without a ``state_dir`` there
is no journal to refit from: the current lot starts afresh under the new model and the
in-memory library keeps only the new model's training seeds.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from trendid_ros.core.calibration import CalibrationError, CellCalibration
from trendid_ros.core.lots import (
    LotConfig,
    LotLibrary,
    LotTracker,
    Reseeded,
    model_fingerprint,
    reseed,
)
from trendid_ros.core.lots.reseed import GraspRow
from trendid_ros.core.model import GraspModel, TrackerConfig
from trendid_ros.core.session import Grasp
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


class SwapRefusedError(ValueError):
    """The model cannot serve this node (the message says why); nothing changed."""


def check(
    model: GraspModel, p: NodeParams, camera_focal_px: float
) -> tuple[CalibrationContext, CellCalibration | None]:
    """The calibration context and calibration ``model`` runs with; SwapRefusedError.

    ``camera_focal_px``: the newest accepted ``camera_info`` f (0: none).
    """
    cfg = model.config
    ctx = CalibrationContext(cfg.inputs, model.calibrations, camera_focal_px)
    rng = (float(cfg.depth_min_mm), float(cfg.depth_max_mm))
    bad = check_params(p, rng, float(cfg.region_mm), ctx)
    if bad:
        raise SwapRefusedError('; '.join(f'{k}: {v}' for k, v in bad.items()))
    if not ctx.uses_volume:
        return ctx, None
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
    return ctx, cal


@dataclass
class RefitLots:
    """The journal's lots under one model (:func:`journal_lots`, :func:`current_lot`)."""

    by_id: dict[str, list[GraspRow]] = field(default_factory=dict)
    """lot_id -> its grasps with features (every lot, the current one included)."""
    current: list[LabelledItem] = field(default_factory=list)
    """The current lot's grasps (what a restart refits)."""
    onset: int = 0
    """Of them, those journaled before the change the lot began with (its onset)."""
    current_start_s: float = math.nan
    """Stamp of the current lot's first grasp (NaN: none)."""
    newest_s: float = -math.inf
    """Newest stamp of the current lot's grasps (-inf: none)."""
    last_change: LotMark | None = None
    """The journal's last lot change (None: none)."""
    no_volume: list[str] = field(default_factory=list)
    """Why grasps were left out (no footprint volume under the calibration)."""

    def take_current(self, lot: JournaledLot[LabelledItem | None]) -> None:
        """``lot`` (with features) is the current lot."""
        self.current = _values(lot)
        self.onset = sum(g.value is not None for g in lot.grasps[: lot.onset])
        self.current_start_s = lot.start_s
        self.newest_s = max((g.t_s for g in lot.grasps), default=-math.inf)
        self.last_change = lot.change


def _featurer(
    out: RefitLots, model: GraspModel, calibration: CellCalibration | None
) -> Callable[[Grasp], LabelledItem | None]:
    def feat(g: Grasp) -> LabelledItem | None:
        try:
            f = features_of(model, g.image_mm, calibration)
        except ImageVolumeError as e:
            out.no_volume.append(f'journal grasp at {g.t_s:.3f} s: {e}')
            return None
        return LabelledItem(f, g.depth_mm, g.weight_g, g.t_s)

    return feat


def journal_lots(
    journal: Journal,
    end: int | None,
    cell: str,
    model: GraspModel,
    calibration: CellCalibration | None,
) -> RefitLots:
    """The journal's lots up to byte ``end`` (`Journal.lots`), features under ``model``."""
    out = RefitLots()
    feat = _featurer(out, model, calibration)
    for lot in journal.lots(lambda body: feat(grasp_of(body)), end):
        if lot.grasps:
            rows = [(i.feat, i.depth_mm, i.weight_g, i.t_s) for i in _values(lot)]
            out.by_id[lot.lot_id(cell)] = rows
        out.take_current(lot)
    return out


def current_lot(
    journal: Journal, model: GraspModel, calibration: CellCalibration | None
) -> RefitLots:
    """The journal's current lot as of opening, features under ``model`` (no ``by_id``)."""
    out = RefitLots()
    feat = _featurer(out, model, calibration)
    out.take_current(journal.current.map(lambda g: feat(journal.grasp_at(g.offset))))
    return out


def _values(lot: JournaledLot[LabelledItem | None]) -> list[LabelledItem]:
    return [g.value for g in lot.grasps if g.value is not None]


def reseeded_store(
    old: LotStore, model: GraspModel, lots: RefitLots, cell: str
) -> tuple[LotStore, Reseeded]:
    """``old``'s library under ``model`` (`core.lots.reseed`), at ``old``'s path, unsaved.

    The current lot's own record (a clean stop closed it into the file) is left out, as
    `LotStore.open` does.
    """
    r = reseed(model, old.library.records, lots.by_id)
    keep = [
        x
        for x in r.library.records
        if not (x.cell == cell and x.t_start_s == lots.current_start_s)
    ]
    library = LotLibrary(r.library.fingerprint, keep)
    store = LotStore(library, old.path, 'reseeded', dropped=len(r.library) - len(keep))
    return store, r


@dataclass
class Prepared:
    """A model ready to switch to (:func:`prepare`)."""

    model: GraspModel
    path: str
    fingerprint: str
    ctx: CalibrationContext
    """The calibration context under the new model."""
    worker: TrendWorker
    """Its Trend worker (not started), the current lot refitted."""
    reports: WorkerReports
    """What that worker reports to."""
    store: LotStore | None
    """The re-seeded library, saved (None: ``lot_library`` off)."""
    reseeded: Reseeded | None
    refit_grasps: int
    """Grasps of the current lot refitted."""
    no_volume: list[str]
    started: float
    """time.monotonic() when the swap was asked."""


def prepare(
    model: GraspModel,
    path: str,
    p: NodeParams,
    cell: str,
    journal: Journal | None,
    end: int | None,
    old_store: LotStore | None,
    checked: tuple[CalibrationContext, CellCalibration | None],
    reports: Callable[[LotStore | None], WorkerReports],
    started: float,
) -> Prepared:
    """Step 3 of the module docstring, on the caller's thread; the new library saved.

    ``reports(store)``: what the new worker reports to. Exceptions propagate (nothing of the
    node changed; the library file is the old one unless the save succeeded).
    """
    ctx, calibration = checked
    lots = journal_lots(journal, end, cell, model, calibration) if journal else RefitLots()
    store = reseeded = None
    if old_store is not None:
        store, reseeded = reseeded_store(old_store, model, lots, cell)
        store.reseeded = reseeded
    cfg = LotConfig(
        detect=p.lot_detection, threshold=p.lot_change_threshold, library=p.lot_library
    )
    library = store.library if store is not None else None
    tracker = LotTracker(model, TrackerConfig(), cfg, library, cell=cell)
    to = reports(store)
    worker = TrendWorker(tracker, to, journal)
    worker.resume(lots.current, lots.last_change, lots.onset)
    if store is not None:
        store.save()  # last: a failure before it leaves the old model's file
    fp = library.fingerprint if library is not None else model_fingerprint(model)
    n = len(lots.current)
    return Prepared(model, path, fp, ctx, worker, to, store, reseeded, n, lots.no_volume, started)


def load_checked(
    loader: Callable[[str], GraspModel], path: str, p: NodeParams, camera_focal_px: float
) -> tuple[GraspModel, tuple[CalibrationContext, CellCalibration | None]]:
    """Steps 1: the model of ``path`` and what it runs with; SwapRefusedError if it cannot."""
    if not path or not Path(path).is_file():
        raise SwapRefusedError(f'model_path {path!r}: no such file')
    try:
        model = loader(path)
    except Exception as e:  # a checkpoint error, or what the loader says
        raise SwapRefusedError(str(e)) from e
    return model, check(model, p, camera_focal_px)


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


def elapsed(started: float) -> float:
    """Seconds since ``started`` (time.monotonic)."""
    return time.monotonic() - started
