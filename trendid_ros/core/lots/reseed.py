"""A lot library carried over to another model: each lot refitted from its own grasps.

A library's Trend states live in one model's Trend space (its fingerprint), so a new model
needs new records. `reseed` builds them: the new model's training seeds
(`library_from_model`), then, in the old library's order, every old record whose grasps are
given (a cell's journal holds those of the lots it closed itself) refitted under the new model
by `refit_record`; the rest (other cells' lots, the old model's training seeds, lots whose
grasps are gone) are dropped and named. Deterministic: the same records and grasps give the
same library, so two nodes re-seeding the same journal agree exactly.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from trendid_ros.core.lots.library import (
    LotLibrary,
    LotRecord,
    library_from_model,
    model_fingerprint,
)
from trendid_ros.core.model.blas import single_threaded
from trendid_ros.core.model.errors import TrendDivergedError
from trendid_ros.core.model.grasp_model import GraspModel, readonly
from trendid_ros.core.model.trend_tracker import TrackerConfig, TrendTracker
from trendid_ros.core.session import FloatArray

GraspRow = tuple[npt.NDArray[np.floating[Any]], float, float, float]
"""(features (Df,), depth_mm, weight_g, t_s) of one weighed grasp under the new model."""


@dataclass(frozen=True)
class Reseeded:
    """What `reseed` made."""

    library: LotLibrary
    """The library under the new model's fingerprint."""
    refitted: int
    """Old records refitted from their grasps."""
    seeded: int
    """Training seeds of the new model."""
    dropped: tuple[str, ...]
    """lot_ids of the old records left out (no grasps given, or none could be fitted)."""


def refit_record(
    model: GraspModel,
    record: LotRecord,
    grasps: Sequence[GraspRow],
    fingerprint: str = '',
    tracker: TrackerConfig | None = None,
) -> LotRecord | None:
    """``record`` refitted under ``model`` on ``grasps`` (oldest first); None: none fitted.

    A `TrendTracker` from the population prior takes the grasps one at a time, as a live lot
    does (an update that diverges is skipped, as live). start_state = the smoothed state at
    the first grasp once the window holds the first min(n, window) grasps (what the live
    tracker keeps); final_state, final_cov, t_end_s = the last state's; the facts (lot_id,
    material, batch, cell, source) stay. ``fingerprint``: the model's (computed if '').
    """
    t = TrendTracker(model, tracker)
    start: FloatArray | None = None
    applied: list[float] = []
    with single_threaded():
        for feat, depth_mm, weight_g, t_s in grasps:
            try:
                post = t.add(feat, depth_mm, weight_g, t_s)
            except TrendDivergedError:
                continue
            applied.append(t_s)
            if post.n_grasps == len(applied) and len(applied) <= t.cfg.window:
                start = post.states[0]
    post = t.posterior
    if not applied or post.n_grasps == 0:
        return None
    k = 2 * model.trend_dim
    final = np.asarray(post.states[-1]).reshape(k)
    return replace(
        record,
        t_start_s=applied[0],
        t_end_s=float(post.times_s[-1]),
        grasps=len(applied),
        start_state=readonly(np.asarray(start if start is not None else final).reshape(k)),
        final_state=readonly(final),
        final_cov=readonly(np.asarray(post.covs[-1]).reshape(k, k)),
        model_fingerprint=fingerprint or model_fingerprint(model),
    )


def reseed(
    model: GraspModel,
    old: Iterable[LotRecord],
    grasps: Mapping[str, Sequence[GraspRow]],
    tracker: TrackerConfig | None = None,
) -> Reseeded:
    """The library of ``model`` from the ``old`` records and the grasps by lot_id (module doc).

    An old training seed whose lot_id the new model also seeds counts as seeded, not dropped.
    """
    library = library_from_model(model)
    fp = library.fingerprint
    seeded = len(library)
    refitted, dropped = 0, []
    for r in old:
        rows = grasps.get(r.lot_id, ()) if r.source != 'training' else ()
        new = refit_record(model, r, rows, fp, tracker) if rows and model.trend_dim else None
        if new is not None and library.add(new):
            refitted += 1
        elif not (r.source == 'training' and r.lot_id in {s.lot_id for s in library.records}):
            dropped.append(r.lot_id)
    return Reseeded(library, refitted, seeded, tuple(dropped))
