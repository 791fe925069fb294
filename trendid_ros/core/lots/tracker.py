"""`LotTracker`: the Trend tracker that notices lot changes and starts a lot from past lots.

Detection (Page's CUSUM on a predictive log-likelihood ratio). Before grasp i updates the
Trend, its weight is scored under two hypotheses: the current lot goes on (p_cur, the
tracker's predictive N(mu_i, sigma_i^2)) or a new lot began at the start of the current run
(p_new, the mixture of `mixture` updated on the run's grasps). With
s_i = min(log p_new(w_i) - log p_cur(w_i), step_cap),

    S_i = max(0, S_(i-1) + s_i),   fire when S_i > threshold (h)

and the run (the grasps since S was last 0, at most ``max_onset``) moves into the new lot.
Why a CUSUM of this ratio rather than a threshold on standardised residuals or BOCPD's full
run-length posterior: it is BOCPD's two-hypothesis core (continue vs start afresh at the
mixture prior) with the run length maximised instead of summed, so it costs one score per
grasp; it is the sequential test with the fastest detection for a given false-alarm rate
(Lorden); and because the alternative is a new lot drawn from the population and library, a
residual that no lot explains either (one outlying weight) adds little, while a small residual
of an over-confident posterior on ordinary drift adds nothing (s < 0). ``step_cap`` keeps one
grasp from firing it alone. Grasps before ``min_grasps`` of a lot are not scored.

Library (`mixture`): while a lot has at most ``select_grasps`` grasps, after each one the MAP
component of the population + library mixture becomes the tracker's prior (a refit from it on
the lot's grasps when it changes); then the tracker goes on as a plain `TrendTracker`. A lot
that ends (detected, announced, `close`) becomes a `LotRecord` and joins the library.

Deterministic: the same calls give the same states. One thread updates; any thread may read
`posterior` (an immutable snapshot, replaced whole).
"""

from __future__ import annotations

import copy
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from trendid_ros.core.lots.config import LotConfig
from trendid_ros.core.lots.library import LotLibrary, LotRecord, model_fingerprint
from trendid_ros.core.lots.mixture import POPULATION, Components, log_normal, log_sum_exp
from trendid_ros.core.model.estimation import TrendPosterior
from trendid_ros.core.model.grasp_model import GraspModel, readonly
from trendid_ros.core.model.tracker import TrackerConfig, TrendTracker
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
    component: int = 0
    lot_ll: FloatArray = field(default_factory=lambda: np.zeros(1))
    cusum: float = 0.0
    run: int = 0
    run_ll: FloatArray = field(default_factory=lambda: np.zeros(1))
    recent: deque[_Grasp] = field(default_factory=deque)
    material: str = ''
    prior: TrendPosterior | None = None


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
    ) -> None:
        self.model = model
        self.cfg = cfg or LotConfig()
        self.cell = cell or 'cell'
        self._library = library
        self._tracker = TrendTracker(model, tracker)
        self._fingerprint = library.fingerprint if library is not None else ''
        self._trend = model.trend_dim > 0
        self._components = Components.of(model, library, self.cfg) if self._trend else None
        self._known = len(library) if library is not None else 0
        keep = max(self.cfg.max_onset, self.cfg.select_grasps, 1)
        self._keep = keep
        self._s = self._fresh(material)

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
        return self._components.names[self._s.component] if self._components else POPULATION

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
        saved = copy.deepcopy(self._s)
        try:
            step, ended = self._add(g)
        except Exception:
            self._tracker.restore(saved_tracker)
            self._s = saved
            raise
        if ended is not None:
            self._join(ended)
        return step

    def new_lot(
        self, reason: str = 'announced', t_s: float = math.nan, material: str | None = None
    ) -> LotEvent:
        """Close the current lot into the library (if it had grasps), start from the prior."""
        if reason not in REASONS:
            raise ValueError(f'lot change reason must be one of {REASONS}, got {reason!r}')
        grasps = self._s.grasps
        record = self._record(0)
        self._s = self._fresh(self._s.material if material is None else material)
        if record is not None:
            self._join(record)
        return LotEvent(reason, 0.0, float(t_s), grasps, record, 0)

    def close(self) -> LotRecord | None:
        """End the current lot without starting one (shutdown); it joins the library."""
        return self.new_lot('announced').ended

    # -- internals ---------------------------------------------------------------------
    def _fresh(self, material: str) -> _LotState:
        """A new lot's state; the tracker back to the population prior."""
        self._tracker.reset()
        n = len(self._components) if self._components else 1
        return _LotState(
            lot_ll=np.zeros(n),
            run_ll=np.zeros(n),
            recent=deque(maxlen=self._keep),
            material=material,
            prior=self._tracker.posterior,
        )

    def _join(self, record: LotRecord) -> None:
        """Add a finished lot to the library and to the mixture."""
        if self._library is None or not self._library.add(record):
            return
        if self._trend and self.cfg.library:
            self._components = Components.of(self.model, self._library, self.cfg)
            # the lot that just ended is no candidate for the current one
            self._s.lot_ll = np.concatenate([self._s.lot_ll, np.full(1, -np.inf)])
            self._s.run_ll = np.concatenate([self._s.run_ll, np.full(1, -np.inf)])

    def _add(self, g: _Grasp) -> tuple[LotStep, LotRecord | None]:
        s, cfg, comps = self._s, self.cfg, self._components
        if comps is None:  # no Trend: nothing to detect or select
            self._push(g)
            post = self._tracker.add(g.feat, g.depth_mm, g.weight_g, g.t_s)
            return LotStep(post, None, POPULATION), None
        ll = comps.log_likelihoods(self.model, g.feat, g.depth_mm, g.weight_g)
        event: LotEvent | None = None
        ended: LotRecord | None = None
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
                onset = min(s.run, cfg.max_onset, s.grasps)
                moved = [*list(s.recent)[len(s.recent) - (onset - 1) :], g] if onset > 1 else [g]
                grasps_before, score = s.grasps, s.cusum
                ended = self._record(onset - 1)
                self._s = s = self._fresh(s.material)
                for m in moved[:-1]:
                    self._count(
                        m, comps.log_likelihoods(self.model, m.feat, m.depth_mm, m.weight_g)
                    )
                self._count(g, ll)
                post = self._select(force=True)
                event = LotEvent(
                    'detected', score, g.t_s, grasps_before - (onset - 1), ended, onset
                )
                self._after_update(post)
                return LotStep(post, event, self.component), ended
        self._count(g, ll)
        if cfg.library and len(comps) > 1 and s.grasps <= cfg.select_grasps:
            post = self._select(force=False)
        else:
            post = self._tracker.add(g.feat, g.depth_mm, g.weight_g, g.t_s)
        self._after_update(post)
        return LotStep(post, None, self.component), None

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
        c = 0
        if self.cfg.library and len(comps) > 1:
            c = int(np.argmax(comps.log_weights + s.lot_ll))
        lot = list(s.recent)[-s.grasps :]
        if not force and c == s.component:
            g = lot[-1]
            return self._tracker.add(g.feat, g.depth_mm, g.weight_g, g.t_s)
        s.component = c
        self._tracker.reset(None if c == 0 else (comps.means[c], comps.precision(c)))
        s.prior = self._tracker.posterior
        return self._tracker.add_many(
            np.stack([g.feat for g in lot]),
            [g.depth_mm for g in lot],
            [g.weight_g for g in lot],
            [g.t_s for g in lot],
        )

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
