"""Rebuild a `LotTracker`'s current lot after a restart, exactly as the live tracker had it.

A restarted node refits only its current lot from the journal: the grasps of the lot and the
change it began with (``onset``, ``component``, the lot that ended). Live, a detected change
books the onset grasps into a fresh lot, masks the lot that just ended out of the mixture
(log-likelihood -inf, so the new lot cannot select it), refits the Trend with ``add_many``
from the component chosen then (among the library without the ended lot: so the journaled
name is used, not an argmax over today's library), and goes on with ``add``; an announced
change is a fresh lot with the ended lot masked, then ``add``. :func:`resume_lot` does the
same calls, so the restarted state equals the live one (same machine: to rounding, 1e-9).

Bridge: it reaches into the tracker's state (``trendid_ros/core/lots/tracker.py``) until the
core offers ``LotTracker.resume`` and ``LotTracker.lot_id`` (requested in the lots API change
log); then this module goes. ROS-free.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from trendid_ros.core.lots import LotStep, LotTracker
from trendid_ros.core.lots.mixture import POPULATION
from trendid_ros.core.lots.tracker import _Grasp
from trendid_ros.core.model.errors import TrendDivergedError

GraspTuple = tuple[np.ndarray, float, float, float]
"""(features, depth_mm, weight_g, t_s) of one labelled grasp."""


def lot_id(tracker: LotTracker) -> str:
    """The lot_id the current lot's record will get ('' before its first grasp)."""
    core = getattr(tracker, 'lot_id', None)
    if isinstance(core, str):
        return core
    s = tracker._s
    return f'{tracker.cell}:{s.t_start_s:.6f}' if s.grasps else ''


def _component_prior(t: LotTracker, name: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(mean, precision) of a library component by lot_id, as the mixture builds it.

    None for the population (or a lot no longer known). Looked up in the library too: the
    mixture keeps only its newest ``max_components`` lots, and the one chosen at the change
    may have dropped out since the ended lot joined.
    """
    comps = t._components
    if comps is not None and name in comps.names[1:]:
        c = comps.names.index(name)
        return comps.means[c], comps.precision(c)
    records = t.library.records if t.library is not None else ()
    for r in records:
        if r.lot_id == name:
            s0 = np.asarray(t.model.prior.cov, dtype=np.float64)
            return np.asarray(r.start_state), np.linalg.inv(t.cfg.component_scale * s0)
    return None


def resume_lot(
    tracker: LotTracker,
    grasps: Sequence[GraspTuple],
    onset: int,
    component: str,
    exclude: str,
) -> tuple[list[LotStep], list[Exception]]:
    """Rebuild the current lot (module docstring).

    ``onset`` > 0: the lot began with a detection that moved its first ``onset`` grasps in
    at once, refitted from ``component``; 0: an announced (or no) change. ``exclude``: the
    lot that ended there. Returns the steps that fired a detection (the dead node's last
    grasp fired one it did not journal; or the parameters changed) and the updates that
    diverged (skipped, as they were live).
    """
    t = tracker
    t._s = s = t._fresh(t._s.material)
    comps = t._components
    if comps is not None and exclude in comps.names:  # arrays are replaced, never written
        out = np.array([n == exclude for n in comps.names])
        s.lot_ll = np.where(out, -math.inf, s.lot_ll)
        s.run_ll = np.where(out, -math.inf, s.run_ll)
    fired: list[LotStep] = []
    errors: list[Exception] = []
    rest = list(grasps)
    if onset and comps is not None and grasps:
        moved = [
            _Grasp(np.array(f, dtype=np.float64).reshape(-1), d, w, ts)
            for f, d, w, ts in grasps[:onset]
        ]
        for m in moved:
            t._count(m, comps.log_likelihoods(t.model, m.feat, m.depth_mm, m.weight_g))
        start = _component_prior(t, component)
        s.component = component if start is not None else POPULATION
        t._tracker.reset(start)
        s.prior = t._tracker.posterior
        post = t._tracker.add_many(
            np.stack([m.feat for m in moved]),
            [m.depth_mm for m in moved],
            [m.weight_g for m in moved],
            [m.t_s for m in moved],
        )
        t._after_update(post)
        rest = rest[onset:]
    for feat, depth, weight, t_s in rest:
        try:
            step = t.add(feat, depth, weight, t_s)
        except TrendDivergedError as e:  # rolled back live too
            errors.append(e)
            continue
        if step.change is not None:
            fired.append(step)
    return fired, errors
