"""`trendid validate`: does a candidate checkpoint replace the current one? Scores and the rule.

Lots (sessions) are split by the training session names both checkpoints record:

- fresh: in neither model's training sessions; the ``last`` most recent (by first grasp
  stamp) are scored;
- trained: among the current model's training sessions (the "nothing forgotten" check).

Each model scores each lot prequentially (`prequential.run_prequential`, no shots): grasp i
is predicted at its executed depth from the Trend posterior of grasps 0..i-1 (the model's
population prior for i = 0, `TrackerConfig` defaults, as a node starts a lot without a lot
library; a model without Trend predicts from its features alone), then learned. Scores
(`core.metrics`): MAE, NLL and coverage90 per lot and pooled over the lots' grasps (``all``).

Closed-loop success estimate (``success_est``): a recorded lot cannot be re-grasped at
another depth, so the closed loop is estimated from it. At each grasp the model's policy
(`core.policy.choose_depth`, ``max_in_tolerance``, the node's rule) picks d* among K
candidates evenly spaced in the model's trained depth range, from the same prequential
prediction; the weight there is estimated as the weighed one moved along the model's own
predicted depth response, w + mu(d*) - mu(a) (a the executed depth), and the grasp counts
as a success when that is within ``tolerance_g`` of ``target_g``. It is exact where d* = a
(the recorded outcome) and otherwise trusts the model's depth slope near the grasp; it is an
estimate, not a measured closed loop (`closed_loop.run_closed_loop` on the simulator is that).
``observed_success`` is the recorded rate, the same for both models.

The rule (:func:`decide`). With d_l = MAE_current,l - MAE_candidate,l over the L scored
fresh lots, gain = mean_l d_l (the two models' overall MAE, each lot weighing the same) and
spread = std_l(d_l, ddof 1) / sqrt(L) (the standard error of that mean; L >= 2 needed):

    promote  iff  gain > spread                                   (better by the spread)
             and  MAE_candidate(trained) <= 1.02 MAE_current(trained)   (nothing forgotten)

MAE(trained): the mean of the per-lot MAEs over the trained lots present. With no trained
lot present the second clause is not checked (``forgotten_checked`` false, said so). Else
keep; ``clause`` names what decided: ``both`` (promote), ``better`` (the gain did not beat
the spread, or fewer than 2 fresh lots), ``forgotten``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from trendid_ros.core.metrics import FloatArray, Scores
from trendid_ros.core.model import GraspModel, TrackerConfig
from trendid_ros.core.policy import choose_depth
from trendid_ros.core.session import Grasp, Session
from trendid_ros.evaluation.adapters import FeatureCache, NoTrendAdapter, TrendAdapter
from trendid_ros.evaluation.prequential import Adapter, Query, run_prequential

MODELS = ('candidate', 'current')
"""The two checkpoints, in the order of every table and JSON object."""


class NothingToValidateError(ValueError):
    """No fresh lot in the records: nothing either model has not trained on."""


@dataclass(frozen=True)
class ValidateConfig:
    """What `trendid validate` scores and how it decides."""

    last: int = 10
    """Most recent fresh lots scored (0: all of them)."""
    target_g: float = 6.0
    """Target weight of the success estimate, g (the node's ``target_weight_g``)."""
    tolerance_g: float = 0.75
    """Half-width of the success band, g (the node's ``tolerance_g``)."""
    candidates: int = 64
    """Candidate depths K of the policy (the node's ``num_candidates``)."""
    forgotten_ratio: float = 1.02
    """Largest candidate / current MAE on the current model's training lots."""
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    """The online Trend update of the prequential pass."""

    def __post_init__(self) -> None:
        """Refuse values out of range, naming the field."""
        if self.last < 0:
            raise ValueError(f'last must be >= 0, got {self.last}')
        if not (self.tolerance_g > 0 and math.isfinite(self.target_g)):
            raise ValueError(
                f'need a finite target and tolerance > 0: {self.target_g}, {self.tolerance_g}'
            )
        if self.candidates < 2:
            raise ValueError(f'candidates must be >= 2, got {self.candidates}')
        if not self.forgotten_ratio > 0:
            raise ValueError(f'forgotten_ratio must be > 0, got {self.forgotten_ratio}')


@dataclass(frozen=True)
class ModelScores:
    """One model's prequential scores on a set of grasps."""

    scores: Scores
    """MAE, NLL, coverage90."""
    success_est: float
    """Closed-loop success estimate (module docstring)."""

    def as_dict(self) -> dict[str, float]:
        """``{mae_g, nll, coverage90, success_est}``."""
        return {**self.scores.as_dict(), 'success_est': self.success_est}


@dataclass(frozen=True)
class _Scored:
    """One model's predictions on one lot (for pooling)."""

    y: FloatArray
    mu: FloatArray
    sigma: FloatArray
    success: FloatArray

    def summary(self) -> ModelScores:
        return ModelScores(Scores.of(self.y, self.mu, self.sigma), float(np.mean(self.success)))

    @staticmethod
    def pooled(parts: Sequence[_Scored]) -> ModelScores:
        return _Scored(
            *(
                np.concatenate([getattr(p, k) for p in parts])
                for k in ('y', 'mu', 'sigma', 'success')
            )
        ).summary()


@dataclass(frozen=True)
class LotResult:
    """Both models on one lot."""

    name: str
    """Session name."""
    grasps: int
    """Labelled grasps scored."""
    first_s: float
    """Stamp of its first grasp, s."""
    observed_success: float
    """Recorded |w - target| <= tol rate."""
    by_model: dict[str, ModelScores]
    """``candidate`` and ``current``."""
    scored: dict[str, _Scored]
    """The predictions behind them (pooling)."""

    def as_dict(self) -> dict[str, Any]:
        """The JSON object of a lot."""
        return {
            'name': self.name,
            'grasps': self.grasps,
            'first_s': self.first_s,
            'observed_success': self.observed_success,
            **{m: self.by_model[m].as_dict() for m in MODELS},
        }


@dataclass(frozen=True)
class Decision:
    """The rule's figures and verdict (module docstring)."""

    promote: bool
    """Promote the candidate."""
    clause: str
    """``both``, ``better`` or ``forgotten``."""
    reason: str
    """One sentence with the figures."""
    mae_gain_g: float
    """mean_l (MAE_current,l - MAE_candidate,l) over the fresh lots, g."""
    spread_g: float
    """Standard error of that mean, g (NaN for fewer than 2 lots)."""
    better: bool
    """gain > spread."""
    forgotten_checked: bool
    """Some lot of the current model's training was scored."""
    forgotten_mae_ratio: float
    """Candidate / current mean per-lot MAE on those lots (NaN: none)."""
    nothing_forgotten: bool
    """Ratio <= the limit (True when not checked)."""
    forgotten_limit: float
    """The limit."""

    def as_dict(self) -> dict[str, Any]:
        """The JSON object of the rule."""
        return {
            'decision': 'promote' if self.promote else 'keep',
            'clause': self.clause,
            'reason': self.reason,
            'mae_gain_g': self.mae_gain_g,
            'spread_g': self.spread_g,
            'better': self.better,
            'forgotten_checked': self.forgotten_checked,
            'forgotten_mae_ratio': self.forgotten_mae_ratio,
            'forgotten_limit': self.forgotten_limit,
            'nothing_forgotten': self.nothing_forgotten,
        }


@dataclass(frozen=True)
class Validation:
    """Everything `trendid validate` found."""

    fresh: list[LotResult]
    """Fresh lots scored, oldest first."""
    trained: list[LotResult]
    """Lots of the current model's training present in the records, oldest first."""
    decision: Decision
    """The rule's verdict."""
    fresh_available: int
    """Fresh lots in the records (before ``last``)."""
    config: ValidateConfig
    """What was scored and how."""


class _Picking:
    """An adapter that also picks the policy's depth on every prediction (success estimate)."""

    def __init__(self, inner: Adapter, candidates: FloatArray, cfg: ValidateConfig) -> None:
        self._inner = inner
        self._candidates = candidates
        self._cfg = cfg
        self.moves: list[float] = []
        """mu(d*) - mu(a) of every prediction, g."""

    def predict(self, query: Query) -> tuple[FloatArray, FloatArray]:
        depths = np.concatenate([query.depths_mm, self._candidates])
        mu, sigma = self._inner.predict(replace(query, depths_mm=depths))
        n = len(query.depths_mm)
        k = choose_depth(
            self._candidates, mu[n:], sigma[n:], self._cfg.target_g, self._cfg.tolerance_g
        )
        self.moves.append(float(mu[n + k] - mu[0]))
        return mu[:n], sigma[:n]

    def learn(self, grasps: Sequence[Grasp]) -> None:
        self._inner.learn(grasps)


def _score(model: GraspModel, session: Session, cfg: ValidateConfig) -> _Scored:
    """One model's prequential pass over one lot (module docstring)."""
    features = FeatureCache(model, session.calibration)
    features.prefetch(session.images_mm)
    inner: Adapter = (
        TrendAdapter(features, cfg.tracker) if model.trend_dim else NoTrendAdapter(features)
    )
    c = model.config
    picking = _Picking(inner, np.linspace(c.depth_min_mm, c.depth_max_mm, cfg.candidates), cfg)
    pred = run_prequential(lambda _u: picking, session, 0)
    moved = pred.y + np.asarray(picking.moves)
    success = (np.abs(moved - cfg.target_g) <= cfg.tolerance_g).astype(np.float64)
    return _Scored(pred.y, pred.mu, pred.sigma, success)


def score_lot(models: dict[str, GraspModel], session: Session, cfg: ValidateConfig) -> LotResult:
    """Both models on one lot."""
    scored = {m: _score(models[m], session, cfg) for m in MODELS}
    hits = np.abs(session.weights_g - cfg.target_g) <= cfg.tolerance_g
    return LotResult(
        session.name,
        len(session),
        float(session.times_s[0]),
        float(np.mean(hits)),
        {m: s.summary() for m, s in scored.items()},
        scored,
    )


def pooled(lots: Sequence[LotResult]) -> dict[str, ModelScores]:
    """Each model's scores over every grasp of ``lots`` together."""
    return {m: _Scored.pooled([lot.scored[m] for lot in lots]) for m in MODELS}


def _mean_mae(lots: Sequence[LotResult], model: str) -> float:
    return float(np.mean([lot.by_model[model].scores.mae_g for lot in lots]))


def decide(fresh: Sequence[LotResult], trained: Sequence[LotResult], limit: float) -> Decision:
    """The rule (module docstring) on scored fresh and trained lots."""
    d = np.array(
        [
            lot.by_model['current'].scores.mae_g - lot.by_model['candidate'].scores.mae_g
            for lot in fresh
        ]
    )
    gain = float(d.mean())
    spread = float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) >= 2 else math.nan
    better = len(d) >= 2 and gain > spread
    if trained:
        ratio = _mean_mae(trained, 'candidate') / _mean_mae(trained, 'current')
        kept = ratio <= limit
        forgot = (
            f'on the {len(trained)} lots the current model trained on the candidate MAE is '
            f'{ratio:.3f} x the current (limit {limit:g})'
        )
    else:
        ratio, kept = math.nan, True
        forgot = (
            'no lot the current model trained on is in the records: nothing-forgotten not checked'
        )
    if len(d) < 2:
        gained = f'{len(d)} fresh lot: no spread between lots to beat (2 or more needed)'
    else:
        gained = (
            f'MAE gain {gain:.4f} g {">" if better else "<="} spread {spread:.4f} g '
            f'over {len(d)} fresh lots'
        )
    if better and kept:
        clause = 'both'
    elif not better:
        clause = 'better'
    else:
        clause = 'forgotten'
    return Decision(
        better and kept,
        clause,
        f'{gained}; {forgot}',
        gain,
        spread,
        better,
        bool(trained),
        ratio,
        kept,
        limit,
    )


def validate(
    models: dict[str, GraspModel], sessions: Sequence[Session], cfg: ValidateConfig
) -> Validation:
    """Score both models on the fresh and trained lots of ``sessions`` and decide.

    NothingToValidateError when no session is fresh.
    """
    seen = {m: {s.name for s in models[m].sessions} for m in MODELS}
    ordered = sorted(sessions, key=lambda s: (float(s.times_s[0]), s.name))
    fresh = [s for s in ordered if s.name not in seen['candidate'] | seen['current']]
    if not fresh:
        raise NothingToValidateError(
            f'no fresh lot: each of the {len(sessions)} sessions given is among the training '
            'sessions of the candidate or the current model (validate scores lots neither '
            'trained on: give newer journals or bags)'
        )
    chosen = fresh[-cfg.last :] if cfg.last else fresh
    trained = [s for s in ordered if s.name in seen['current']]
    fresh_scores = [score_lot(models, s, cfg) for s in chosen]
    trained_scores = [score_lot(models, s, cfg) for s in trained]
    return Validation(
        fresh_scores,
        trained_scores,
        decide(fresh_scores, trained_scores, cfg.forgotten_ratio),
        len(fresh),
        cfg,
    )


def report(v: Validation, paths: dict[str, str]) -> dict[str, Any]:
    """The JSON report (docs/INTERFACE.md, ``trendid validate`` keys)."""

    def block(lots: list[LotResult]) -> dict[str, Any]:
        out: dict[str, Any] = {'lots': [lot.as_dict() for lot in lots]}
        if lots:
            all_ = pooled(lots)
            out['all'] = {
                'grasps': sum(lot.grasps for lot in lots),
                **{m: all_[m].as_dict() for m in MODELS},
            }
        return out

    c = v.config
    return {
        'candidate': paths['candidate'],
        'current': paths['current'],
        'target_g': c.target_g,
        'tolerance_g': c.tolerance_g,
        'last': c.last,
        'fresh_available': v.fresh_available,
        'fresh': block(v.fresh),
        'trained': block(v.trained),
        'rule': v.decision.as_dict(),
    }


def table(v: Validation) -> str:
    """The printed table: one row per lot and an ``all`` row per block, then the verdict."""
    head = (
        f'{"lots":<8} {"lot":<34} {"n":>4} {"MAE g cand/cur":>17} {"NLL cand/cur":>15} '
        f'{"cov90 cand/cur":>15} {"success~ cand/cur":>18}'
    )
    rows = [head]

    def row(kind: str, name: str, n: int, s: dict[str, ModelScores]) -> str:
        a, b = s['candidate'].as_dict(), s['current'].as_dict()
        return (
            f'{kind:<8} {name[-34:]:<34} {n:>4} '
            f'{a["mae_g"]:>8.3f}/{b["mae_g"]:<8.3f} {a["nll"]:>7.3f}/{b["nll"]:<7.3f} '
            f'{a["coverage90"]:>7.2f}/{b["coverage90"]:<7.2f} '
            f'{a["success_est"]:>9.2f}/{b["success_est"]:<8.2f}'
        )

    for kind, lots in (('fresh', v.fresh), ('trained', v.trained)):
        for lot in lots:
            rows.append(row(kind, lot.name, lot.grasps, lot.by_model))
        if lots:
            rows.append(row(kind, 'all', sum(lot.grasps for lot in lots), pooled(lots)))
    d = v.decision
    verdict = 'PROMOTE' if d.promote else 'KEEP'
    rows.append(f'{verdict} (clause: {d.clause}): {d.reason}')
    return '\n'.join(rows)
