"""`LotTracker`: the Trend tracker that notices lot changes and starts a lot from past lots.

Detection (Page's CUSUM on a predictive log-likelihood ratio). Before grasp i updates the
Trend, its weight is scored under two hypotheses: the current lot goes on (p_cur, the
tracker's predictive N(mu_i, sigma_i^2)) or a new lot began at the start of the current run
(p_new, the mixture of `mixture` updated on the run's grasps: the population and the
library's lots, or without a library the training sessions'). With
s_i = min(log p_new(w_i) - log p_cur(w_i), step_cap),

    S_i = max(0, S_(i-1) + s_i),   fire when S_i > threshold (h)

and the run (the grasps since S was last 0, at most ``max_onset``) moves into the new lot.
Why a CUSUM of this ratio rather than a threshold on standardised residuals or BOCPD's full
run-length posterior: it is BOCPD's two-hypothesis core (continue vs start afresh at the
mixture prior) with the run length maximised instead of summed, so it costs one score per
grasp; for a known alternative the CUSUM detects fastest for a given false-alarm rate
(Lorden, Moustakides); and because the alternative is a new lot drawn from the population and
library (broader than the current lot's predictive), a residual of an ordinary size scores
s < 0, and a residual that no lot explains either (one outlying weight) scores little.
``step_cap`` keeps one grasp from firing it alone. Grasps before ``min_grasps`` of a lot are
not scored. A grasp more than ``max_gap_s`` after the lot's last one starts a new lot at
once (onset 1).

Library (`mixture`): while a lot has at most ``select_grasps`` grasps, after each one the MAP
component of the population + library mixture becomes the tracker's prior (a refit from it on
the lot's grasps when it changes); then the tracker goes on as a plain `TrendTracker`. A lot
announced with a batch code (`new_lot`) that library lots carry weighs them ``batch_weight``
in all (`Components.announced`) and starts from the MAP one before its first grasp: a lot
another cell closed (the fleet) is known from the first grasp on. A lot
that ends (detected, announced, `close`) becomes a `LotRecord` and joins the library.

Deterministic: the same calls give the same states. One thread updates; any thread may read
`posterior` (an immutable snapshot, replaced whole).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from trendid_ros.core.lots.config import LotConfig
from trendid_ros.core.lots.library import (
    LotLibrary,
    LotRecord,
    library_from_model,
    model_fingerprint,
)
from trendid_ros.core.lots.mixture import POPULATION, Components, log_normal, log_sum_exp
from trendid_ros.core.model.blas import single_threaded
from trendid_ros.core.model.estimation import TrendPosterior
from trendid_ros.core.model.grasp_model import GraspModel, readonly
from trendid_ros.core.model.trend_tracker import TrackerConfig, TrendTracker
from trendid_ros.core.session import FloatArray

REASONS = ('detected', 'announced')


@dataclass(frozen=True)
class LotEvent:
    """A lot change: the lot that ended and how the new one began."""

    reason: str
    """'detected' | 'announced'."""
    score: float
    """CUSUM statistic S when it fired, nats; 0.0 when announced."""
    t_s: float
    """Stamp when the change took effect (the grasp that fired it / the reset time)."""
    grasps_in_lot: int
    """Weighed grasps in the lot that ended."""
    ended: LotRecord | None
    """The record of the lot that ended (None if it had no grasps)."""
    onset: int
    """Grasps at the end of the run attributed to the new lot (0 when announced)."""


@dataclass(frozen=True)
class LotStep:
    """The result of one weighed grasp."""

    posterior: TrendPosterior
    """The Trend posterior after the grasp."""
    change: LotEvent | None
    """Set when this grasp fired a detection."""
    component: str
    """lot_id of the library component the current lot started from, or 'population'."""


@dataclass
class _Grasp:
    feat: FloatArray
    depth_mm: float
    weight_g: float
    t_s: float


@dataclass
class _LotState:
    """The mutable state of `LotTracker` besides its `TrendTracker` (copied for rollback)."""

    grasps: int = 0
    t_start_s: float = math.nan
    t_end_s: float = math.nan
    start_state: FloatArray | None = None
    component: str = POPULATION
    lot_ll: FloatArray = field(default_factory=lambda: np.zeros(1))
    cusum: float = 0.0
    run: int = 0
    run_ll: FloatArray = field(default_factory=lambda: np.zeros(1))
    recent: deque[_Grasp] = field(default_factory=deque)
    material: str = ''
    batch: str = ''
    prior: TrendPosterior | None = None

    def copy(self) -> _LotState:
        """A copy to roll back to.

        Its arrays are replaced, never written, so only the deque is copied (its grasps are
        never changed either).
        """
        return replace(self, recent=deque(self.recent, maxlen=self.recent.maxlen))


class LotTracker:
    """TrendTracker + lot-change detection + library mixture prior (module docstring)."""

    def __init__(
        self,
        model: GraspModel,
        tracker: TrackerConfig | None = None,
        cfg: LotConfig | None = None,
        library: LotLibrary | None = None,
        cell: str = '',
        material: str = '',
        batch: str = '',
    ) -> None:
        self.model = model
        self.cfg = cfg or LotConfig()
        self.cell = cell or 'cell'
        self._library = library
        self._tracker = TrendTracker(model, tracker)
        self._fingerprint = library.fingerprint if library is not None else ''
        self._trend = model.trend_dim > 0
        self._selects = self.cfg.library and library is not None
        self._components = Components.of(model, self._records(), self.cfg) if self._trend else None
        self._known = len(library) if library is not None else 0
        keep = max(self.cfg.max_onset, self.cfg.select_grasps, 1)
        self._keep = keep
        self._s: _LotState
        self._fresh(material, batch)

    # -- read side ---------------------------------------------------------------------
    @property
    def posterior(self) -> TrendPosterior:
        """The latest immutable snapshot."""
        return self._tracker.posterior

    @property
    def prior(self) -> TrendPosterior:
        """The posterior the current lot started from (before its first grasp)."""
        assert self._s.prior is not None
        return self._s.prior

    @property
    def grasps_in_lot(self) -> int:
        """Weighed grasps of the current lot."""
        return self._s.grasps

    @property
    def component(self) -> str:
        """The mixture component the current lot started from ('population' or a lot_id)."""
        return self._s.component

    @property
    def library(self) -> LotLibrary | None:
        """The library the lots join (None: no library)."""
        return self._library

    @property
    def cusum(self) -> float:
        """The detector statistic S now, nats."""
        return self._s.cusum

    # -- updates -----------------------------------------------------------------------
    def add(self, feat: npt.ArrayLike, depth_mm: float, weight_g: float, t_s: float) -> LotStep:
        """Take one weighed grasp: score it, maybe start a new lot, update the Trend.

        Rolls back on divergence exactly like `TrendTracker.add` (TrendDivergedError).
        """
        g = _Grasp(
            np.array(feat, dtype=np.float64).reshape(-1),
            float(depth_mm),
            float(weight_g),
            float(t_s),
        )
        saved_tracker = self._tracker.snapshot()
        saved = self._s.copy()
        try:
            with single_threaded():  # G over ~100 x 4 inputs: BLAS threads only spin
                step, ended = self._add(g)
        except Exception:
            self._tracker.restore(saved_tracker)
            self._s = saved
            raise
        if ended is not None:
            self._join(ended)
        return step

    @property
    def batch(self) -> str:
        """The batch code the current lot was announced with ('' when unknown)."""
        return self._s.batch

    def new_lot(
        self,
        reason: str = 'announced',
        t_s: float = math.nan,
        material: str | None = None,
        batch: str = '',
    ) -> LotEvent:
        """Close the current lot into the library (if it had grasps), start the next one.

        ``material`` None keeps the current one. ``batch``: the new lot's batch code; a
        library lot of that batch (the newest, if several) is its prior before its first
        grasp (`Components.announced`), else the population prior.
        """
        if reason not in REASONS:
            raise ValueError(f'lot change reason must be one of {REASONS}, got {reason!r}')
        grasps = self._s.grasps
        record = self._record(0)
        self._fresh(self._s.material if material is None else material, batch)
        if record is not None:
            self._join(record)
        return LotEvent(reason, 0.0, float(t_s), grasps, record, 0)

    def close(self) -> LotRecord | None:
        """End the current lot without starting one (shutdown); it joins the library."""
        return self.new_lot('announced').ended

    # -- internals ---------------------------------------------------------------------
    def _fresh(self, material: str, batch: str = '') -> None:
        """A new lot's state as ``_s``; the tracker at its start prior (`_start`)."""
        self._tracker.reset()
        n = len(self._components) if self._components else 1
        self._s = _LotState(
            lot_ll=np.zeros(n),
            run_ll=np.zeros(n),
            recent=deque(maxlen=self._keep),
            material=material,
            batch=batch,
            prior=self._tracker.posterior,
        )
        self._start()

    def _start(self) -> None:
        """Before a lot's first grasp: the MAP component of its prior weights as its prior.

        The population unless the lot was announced with a batch the library holds.
        """
        comps = self._components
        if comps is None or not self._selects or self._s.grasps or not self._s.batch:
            return
        if self._s.batch not in comps.batches:
            return
        name = comps.names[self._map()]
        if name != self._s.component:
            self._refit(name)

    def _log_weights(self) -> FloatArray:
        """The current lot's log prior weights over the components (its batch code)."""
        assert self._components is not None
        return self._components.announced(self._s.batch, self.cfg.batch_weight)

    def _map(self) -> int:
        """Index of the MAP component of the lot's booked grasps (the newest among ties)."""
        score = self._log_weights() + self._s.lot_ll
        return len(score) - 1 - int(np.argmax(score[::-1]))

    def _records(self) -> tuple[LotRecord, ...]:
        """The mixture's lots: the library's, or without one the training sessions'.

        Without a library (or with ``cfg.library`` off) a new lot starts from the population,
        but the detector's alternative still weighs these lots.
        """
        if self._library is not None:
            return self._library.records
        return library_from_model(self.model).records

    def _join(self, record: LotRecord) -> None:
        """Add a lot that ended here to the library and the mixture.

        It is no candidate for the current lot: its entries are -inf.
        """
        if self._library is not None and self._library.add(record):
            self._rebuild(score=False)

    def _rebuild(self, score: bool) -> None:
        """Components again from the records, the lot's and run's sums kept by name.

        A component dropped by max_components is gone; a new one gets -inf (``score``
        False) or the log-likelihoods of the lot's booked grasps (and of the run's).
        """
        if self._components is None:
            return
        old = {n: k for k, n in enumerate(self._components.names)}
        comps = self._components = Components.of(self.model, self._records(), self.cfg)
        keep = [old.get(n, -1) for n in comps.names]
        s = self._s
        lot_new = np.full(len(comps), -np.inf)
        run_new = np.full(len(comps), -np.inf)
        if score:
            booked = list(s.recent)[max(0, len(s.recent) - s.grasps) :]
            lls = [
                comps.log_likelihoods(self.model, g.feat, g.depth_mm, g.weight_g) for g in booked
            ]
            lot_new = np.sum(lls, axis=0) if lls else np.zeros(len(comps))
            run = lls[max(0, len(lls) - s.run) :] if s.run else []
            run_new = np.sum(run, axis=0) if run else np.zeros(len(comps))
        s.lot_ll = np.array([s.lot_ll[k] if k >= 0 else lot_new[i] for i, k in enumerate(keep)])
        s.run_ll = np.array([s.run_ll[k] if k >= 0 else run_new[i] for i, k in enumerate(keep)])

    def add_record(self, record: LotRecord) -> bool:
        """A lot closed elsewhere (the fleet) joins the library and the mixture.

        False (nothing changes) without a library, if its lot_id is known or its fingerprint
        differs. The current lot may still select it: its sums are the log-likelihoods of the
        lot's booked grasps under it (0 before any grasp).
        """
        if self._library is None or not self._library.add(record):
            return False
        with single_threaded():
            self._rebuild(score=True)
            if self._s.batch and record.batch == self._s.batch:
                self._start()  # heard after the announcement, before the first grasp
        return True

    @property
    def lot_id(self) -> str:
        """The lot_id the current lot's record will get ('' before its first grasp)."""
        return f'{self.cell}:{self._s.t_start_s:.6f}' if self._s.grasps else ''

    def resume(
        self,
        grasps: Sequence[tuple[npt.ArrayLike, float, float, float]],
        onset: int,
        component: str,
        exclude: str = '',
    ) -> LotStep | None:
        """Rebuild the current lot after a restart as the live tracker had it.

        ``grasps``: (feat, depth_mm, weight_g, t_s) of the current lot, oldest first (the
        journal). ``onset`` > 0: the lot began with a detection that moved its first
        ``onset`` grasps in at once, refitted from the component named ``component`` (the
        journaled choice, not chosen again); 0: an announced start. ``exclude``: the lot
        that ended at the change (no candidate for this lot, as live). The rest go through
        `add` (which may detect again); returns the last LotStep, None without grasps. The
        library given to the constructor is the one saved after the change. Not atomic: a
        grasp whose `add` diverges raises TrendDivergedError with the grasps before it
        applied (skip it and resume the rest with `add`, as live).
        """
        self._fresh(self._s.material, self._s.batch)
        comps = self._components
        if comps is not None and exclude in comps.names:
            k = comps.names.index(exclude)
            self._s.lot_ll = self._s.lot_ll.copy()
            self._s.run_ll = self._s.run_ll.copy()
            self._s.lot_ll[k] = self._s.run_ll[k] = -np.inf
        items = [
            _Grasp(np.array(f, dtype=np.float64).reshape(-1), float(a), float(w), float(t))
            for f, a, w, t in grasps
        ]
        step: LotStep | None = None
        if onset > 0 and comps is not None and items:
            moved, items = items[:onset], items[onset:]
            with single_threaded():
                for g in moved:
                    self._count(
                        g, comps.log_likelihoods(self.model, g.feat, g.depth_mm, g.weight_g)
                    )
                post = self._refit(component)
            self._after_update(post)
            step = LotStep(post, None, self.component)
        for g in items:
            step = self.add(g.feat, g.depth_mm, g.weight_g, g.t_s)
        return step

    def _add(self, g: _Grasp) -> tuple[LotStep, LotRecord | None]:
        s, cfg, comps = self._s, self.cfg, self._components
        if comps is None:  # no Trend: nothing to detect or select
            self._push(g)
            post = self._tracker.add(g.feat, g.depth_mm, g.weight_g, g.t_s)
            return LotStep(post, None, POPULATION), None
        ll = comps.log_likelihoods(self.model, g.feat, g.depth_mm, g.weight_g)
        if cfg.detect and s.grasps and g.t_s - s.t_end_s > cfg.max_gap_s:
            return self._detected(g, ll, 1, s.cusum)
        if cfg.detect and s.grasps >= cfg.min_grasps:
            mu, sigma = self._tracker.posterior.predict(self.model, g.feat, [g.depth_mm], g.t_s)
            log_cur = float(log_normal(g.weight_g, mu, sigma)[0])
            prior_run = comps.log_weights + s.run_ll
            log_new = log_sum_exp(prior_run + ll) - log_sum_exp(prior_run)
            step = min(log_new - log_cur, cfg.step_cap)
            if s.cusum + step > 0:
                s.cusum += step
                s.run += 1
                s.run_ll = s.run_ll + ll
            else:
                s.cusum, s.run, s.run_ll = 0.0, 0, np.zeros(len(comps))
            if s.cusum > cfg.threshold:
                return self._detected(g, ll, min(s.run, cfg.max_onset, s.grasps), s.cusum)
        self._count(g, ll)
        if self._selects and len(comps) > 1 and s.grasps <= cfg.select_grasps:
            post = self._select(force=False)
        else:
            post = self._tracker.add(g.feat, g.depth_mm, g.weight_g, g.t_s)
        self._after_update(post)
        return LotStep(post, None, self.component), None

    def _detected(
        self, g: _Grasp, ll: FloatArray, onset: int, score: float
    ) -> tuple[LotStep, LotRecord | None]:
        """End the lot before its last ``onset - 1`` grasps; they and g start the new one."""
        s, comps = self._s, self._components
        assert comps is not None
        moved = [*list(s.recent)[len(s.recent) - (onset - 1) :], g] if onset > 1 else [g]
        grasps_before = s.grasps
        ended = self._record(onset - 1)
        self._fresh(s.material)
        for m in moved[:-1]:
            self._count(m, comps.log_likelihoods(self.model, m.feat, m.depth_mm, m.weight_g))
        self._count(g, ll)
        post = self._select(force=True)
        event = LotEvent('detected', score, g.t_s, grasps_before - (onset - 1), ended, onset)
        self._after_update(post)
        return LotStep(post, event, self.component), ended

    def _push(self, g: _Grasp) -> None:
        s = self._s
        s.recent.append(g)
        s.grasps += 1
        if s.grasps == 1:
            s.t_start_s = g.t_s
        s.t_end_s = g.t_s

    def _count(self, g: _Grasp, ll: FloatArray) -> None:
        """Book a grasp into the current lot (not yet into the tracker)."""
        self._push(g)
        self._s.lot_ll = self._s.lot_ll + ll

    def _select(self, force: bool) -> TrendPosterior:
        """Refit the tracker on the lot's grasps from the MAP component (if it changed)."""
        s, comps = self._s, self._components
        assert comps is not None
        c = self._map() if self._selects and len(comps) > 1 else 0
        name = comps.names[c]
        if not force and name == s.component:
            g = s.recent[-1]
            return self._tracker.add(g.feat, g.depth_mm, g.weight_g, g.t_s)
        return self._refit(name)

    def _refit(self, name: str) -> TrendPosterior:
        """The tracker refitted on the lot's booked grasps from the component ``name``."""
        s = self._s
        prior = self._start_prior(name)
        s.component = name if prior is not None else POPULATION
        self._tracker.reset(prior)
        s.prior = self._tracker.posterior
        if not s.grasps:
            return s.prior
        lot = list(s.recent)[-s.grasps :]
        return self._tracker.add_many(
            np.stack([g.feat for g in lot]),
            [g.depth_mm for g in lot],
            [g.weight_g for g in lot],
            [g.t_s for g in lot],
        )

    def _start_prior(self, name: str) -> tuple[FloatArray, FloatArray] | None:
        """(mean, precision) of Z_0 of the library component ``name``; None: the population.

        Found in the mixture, else in the library: a resumed lot's component may have left
        the mixture (its newest ``max_components`` lots) when the ended lot joined it; the
        library builds it the same way (start state, ``component_scale`` S_0).
        """
        comps = self._components
        assert comps is not None
        if name in comps.names[1:]:
            c = comps.names.index(name)
            return comps.means[c], comps.precision(c)
        for r in self.library.records if self.library is not None else ():
            if r.lot_id == name:
                s0 = np.asarray(self.model.prior.cov, dtype=np.float64)
                prec = np.linalg.inv(self.cfg.component_scale * s0)
                return np.asarray(r.start_state), readonly(prec)
        return None

    def _after_update(self, post: TrendPosterior) -> None:
        s = self._s
        if post.n_grasps and s.grasps <= self._tracker.cfg.window and post.n_grasps == s.grasps:
            s.start_state = readonly(post.states[0])

    def _model_fingerprint(self) -> str:
        if not self._fingerprint:
            self._fingerprint = model_fingerprint(self.model)
        return self._fingerprint

    def _record(self, drop: int) -> LotRecord | None:
        """The record of the current lot without its last ``drop`` grasps (None: no grasps)."""
        s = self._s
        n = s.grasps - drop
        if n <= 0:
            return None
        post = self._tracker.posterior
        k = 2 * self.model.trend_dim
        if post.n_grasps > drop:
            final, cov = post.states[-1 - drop], post.covs[-1 - drop]
            t_end = float(post.times_s[-1 - drop])
        else:
            final, cov, t_end = post.Z, post.cov, s.t_end_s
        start = s.start_state if s.start_state is not None else final
        return LotRecord(
            lot_id=f'{self.cell}:{s.t_start_s:.6f}',
            material=s.material,
            batch=s.batch,
            cell=self.cell,
            t_start_s=s.t_start_s,
            t_end_s=t_end,
            grasps=n,
            start_state=readonly(np.asarray(start).reshape(k)),
            final_state=readonly(np.asarray(final).reshape(k)),
            final_cov=readonly(np.asarray(cov).reshape(k, k)),
            model_fingerprint=self._model_fingerprint(),
            source='local',
        )
