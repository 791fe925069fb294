"""The shift's figures, per grasp i with delivered weight w_i, target T_i and tolerance tol_i.

- in tolerance (a success): |w_i - T_i| <= tol_i; below the limit: w_i < T_i - tol_i; above
  the limit: w_i > T_i + tol_i;
- success rate: in-tolerance grasps / grasps;
- give-away g_i = max(w_i - T_i, 0) (weight delivered above the target); under-fill
  u_i = max(T_i - w_i, 0) (weight short of the target), both in grams; the sums over the
  grasps, and the sums / grasps per grasp (so sum g - sum u = sum (w - T));
- CV of delivered weight: s / m, m the mean of w, s its sample standard deviation
  (n - 1 in the denominator); undefined for fewer than 2 grasps;
- rolling success rate and CV at grasp i: over grasps max(0, i - W + 1) .. i (W the window;
  the first W - 1 use the grasps so far; the CV from 2 grasps on).

Lots: the grasps from one lot change (or the start of the record) to the next; lots without
a grasp are left out.

Packs (the average-quantity system, `core.average_quantity.compliance`, the node's rule): the
packs the node journaled, each in its lot; a source without pack records (an older journal,
a bag) counts each grasp a pack of one, Qn its target and T1 from Annex I. Per lot and for
the shift: packs, mean vs Qn, below Qn - T1 vs 2.5 %, rejects below Qn - T2, give-away
(mean - Qn) in g and % of Qn, grasps per pack, the verdict; a shift of several Qn has no
overall verdict (each lot has its own). ROS-free.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from trendid_ros.core.average_quantity import Compliance, compliance, tolerable_negative_error
from trendid_ros.core.packs import PackDone
from trendid_ros.core.session import FloatArray
from trendid_ros.shift_report.data import ShiftData

BoolArray = npt.NDArray[np.bool_]

DEFAULT_WINDOW = 20
"""Grasps in the rolling success rate and CV."""


@dataclass(frozen=True)
class Summary:
    """The figures of a run of grasps (module docstring)."""

    grasps: int
    """Labelled grasps."""
    in_tolerance: int
    """Grasps with |w - T| <= tol."""
    below_limit: int
    """Grasps with w < T - tol."""
    above_limit: int
    """Grasps with w > T + tol."""
    mean_g: float
    """Mean delivered weight, g."""
    std_g: float
    """Sample standard deviation of the delivered weight, g (NaN below 2 grasps)."""
    give_away_g: float
    """Sum of max(w - T, 0), g."""
    under_fill_g: float
    """Sum of max(T - w, 0), g."""

    @property
    def success_rate(self) -> float:
        """in_tolerance / grasps (NaN without grasps)."""
        return self.in_tolerance / self.grasps if self.grasps else math.nan

    @property
    def cv(self) -> float:
        """std_g / mean_g (NaN below 2 grasps or at mean 0)."""
        return self.std_g / self.mean_g if self.mean_g else math.nan

    @property
    def give_away_per_grasp_g(self) -> float:
        """give_away_g / grasps."""
        return self.give_away_g / self.grasps if self.grasps else math.nan

    @property
    def under_fill_per_grasp_g(self) -> float:
        """under_fill_g / grasps."""
        return self.under_fill_g / self.grasps if self.grasps else math.nan


@dataclass(frozen=True)
class LotSummary:
    """One lot of the shift."""

    number: int
    """1, 2, ... in the order of the shift (lots without a grasp not counted)."""
    first: int
    """Index of its first grasp."""
    end: int
    """Index after its last grasp."""
    started: str
    """How it began: ``detected``, ``announced``, or ``record start``."""
    material: str
    """The announced material (empty: not announced)."""
    batch: str
    """The announced batch code (empty: none)."""
    summary: Summary
    """Its figures."""
    compliance: Compliance | None = None
    """Its packs against the average-quantity rules (None: no pack in it)."""


@dataclass(frozen=True)
class PackSeries:
    """The shift's packs in order (module docstring), for the compliance table and figure."""

    weight_g: FloatArray
    """(P,) pack weights, g."""
    nominal_g: FloatArray
    """(P,) Qn of each, g."""
    t1_g: FloatArray
    """(P,) T1 of each, g."""
    grasps: npt.NDArray[np.int64]
    """(P,) grasps in each."""
    lot_first: npt.NDArray[np.int64]
    """(P,) the first grasp index of each pack's lot."""
    recorded: bool
    """True: the node's pack records; False: each grasp counted a pack of one."""
    overall: Compliance | None
    """The shift's packs against the rules (None: no packs, or several Qn)."""


@dataclass(frozen=True)
class ShiftStats:
    """The figures of a shift, overall, per lot and per grasp."""

    overall: Summary
    """All grasps."""
    lots: tuple[LotSummary, ...]
    """Each lot with a grasp, in order."""
    success: BoolArray
    """(N,) in tolerance."""
    give_away_g: FloatArray
    """(N,) max(w - T, 0), g."""
    under_fill_g: FloatArray
    """(N,) max(T - w, 0), g."""
    rolling_success: FloatArray
    """(N,) success rate over the window ending at each grasp."""
    rolling_cv: FloatArray
    """(N,) CV over the window ending at each grasp (NaN for the first grasp)."""
    window: int
    """W, grasps."""
    packs: PackSeries | None = None
    """The packs (None: not computed)."""


def summarise(weight_g: FloatArray, target_g: FloatArray, tolerance_g: FloatArray) -> Summary:
    """The figures of these grasps (module docstring)."""
    w, t, tol = (np.asarray(a, dtype=np.float64) for a in (weight_g, target_g, tolerance_g))
    n = len(w)
    return Summary(
        grasps=n,
        in_tolerance=int(np.sum(np.abs(w - t) <= tol)),
        below_limit=int(np.sum(w < t - tol)),
        above_limit=int(np.sum(w > t + tol)),
        mean_g=float(np.mean(w)) if n else math.nan,
        std_g=float(np.std(w, ddof=1)) if n >= 2 else math.nan,
        give_away_g=float(np.sum(np.maximum(w - t, 0.0))),
        under_fill_g=float(np.sum(np.maximum(t - w, 0.0))),
    )


def shift_stats(data: ShiftData, window: int = DEFAULT_WINDOW) -> ShiftStats:
    """Every figure of the shift; ``window`` W >= 1 grasps for the rolling ones."""
    if window < 1:
        raise ValueError(f'the rolling window must be at least 1 grasp, got {window}')
    w, t, tol = data.weight_g, data.target_g, data.tolerance_g
    n = len(w)
    success = np.abs(w - t) <= tol
    rate = np.empty(n)
    cv = np.full(n, np.nan)
    for i in range(n):
        lo = max(0, i - window + 1)
        rate[i] = np.mean(success[lo : i + 1])
        if i > lo:
            m = np.mean(w[lo : i + 1])
            cv[i] = np.std(w[lo : i + 1], ddof=1) / m if m else np.nan
    packs = pack_series(data)
    return ShiftStats(
        overall=summarise(w, t, tol),
        lots=_lots(data, packs),
        success=success,
        give_away_g=np.maximum(w - t, 0.0),
        under_fill_g=np.maximum(t - w, 0.0),
        rolling_success=rate,
        rolling_cv=cv,
        window=window,
        packs=packs,
    )


def pack_series(data: ShiftData) -> PackSeries:
    """The shift's packs: the journaled ones, else each grasp a pack of one (module doc)."""
    recorded = bool(data.packs)
    if recorded:
        packs = list(data.packs)
        first = np.asarray(data.pack_lot_first, dtype=np.int64)
    else:
        n = len(data)
        firsts = [0] + [min(s.index, n) for s in data.lot_starts]
        lot_of = np.zeros(n, dtype=np.int64)
        for f in firsts[1:]:
            lot_of[f:] = f
        packs = [
            PackDone(
                i + 1,
                float(data.weight_g[i]),
                1,
                'filled',
                float(data.t_s[i]),
                float(data.target_g[i]),
                tolerable_negative_error(float(data.target_g[i])).t1_g,
            )
            for i in range(n)
        ]
        first = lot_of
    w = np.array([p.weight_g for p in packs], dtype=np.float64)
    qn = np.array([p.nominal_g for p in packs], dtype=np.float64)
    t1 = np.array([p.t1_g for p in packs], dtype=np.float64)
    g = np.array([p.grasps for p in packs], dtype=np.int64)
    return PackSeries(w, qn, t1, g, first, recorded, _judge(w, qn, t1, g))


def _judge(
    w: FloatArray, qn: FloatArray, t1: FloatArray, g: npt.NDArray[np.int64]
) -> Compliance | None:
    """These packs against the rules; None without packs or with several Qn or T1."""
    if not len(w) or len(set(qn.tolist())) > 1 or len(set(t1.tolist())) > 1:
        return None
    return compliance(w.tolist(), float(qn[0]), float(t1[0]), g.tolist())


def _lots(data: ShiftData, packs: PackSeries) -> tuple[LotSummary, ...]:
    n = len(data)
    firsts = [0] + [min(s.index, n) for s in data.lot_starts]
    ends = [*firsts[1:], n]
    how = [None, *data.lot_starts]
    lots: list[LotSummary] = []
    for first, end, start in zip(firsts, ends, how, strict=True):
        if end <= first:
            continue
        sl = slice(first, end)
        lots.append(
            LotSummary(
                number=len(lots) + 1,
                first=first,
                end=end,
                started=start.reason if start is not None else 'record start',
                material=start.material if start is not None else '',
                batch=start.batch if start is not None else '',
                summary=summarise(data.weight_g[sl], data.target_g[sl], data.tolerance_g[sl]),
                compliance=_judge(*_in_lot(packs, first)),
            )
        )
    return tuple(lots)


def _in_lot(
    p: PackSeries, first: int
) -> tuple[FloatArray, FloatArray, FloatArray, npt.NDArray[np.int64]]:
    m = p.lot_first == first
    return p.weight_g[m], p.nominal_g[m], p.t1_g[m], p.grasps[m]


def compliance_dict(c: Compliance | None) -> dict[str, object] | None:
    """A compliance's figures as JSON values (NaN as null; None: no verdict)."""
    if c is None:
        return None
    return {k: _num(v) if isinstance(v, float) else v for k, v in c.as_dict().items()}


def _num(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def summary_dict(s: Summary) -> dict[str, float | int | None]:
    """A summary's figures as JSON values (NaN as null)."""
    return {
        'grasps': s.grasps,
        'in_tolerance': s.in_tolerance,
        'below_limit': s.below_limit,
        'above_limit': s.above_limit,
        'success_rate': _num(s.success_rate),
        'mean_g': _num(s.mean_g),
        'std_g': _num(s.std_g),
        'cv': _num(s.cv),
        'give_away_g': _num(s.give_away_g),
        'give_away_per_grasp_g': _num(s.give_away_per_grasp_g),
        'under_fill_g': _num(s.under_fill_g),
        'under_fill_per_grasp_g': _num(s.under_fill_per_grasp_g),
    }


def report_dict(data: ShiftData, stats: ShiftStats) -> dict[str, object]:
    """The report's numbers (docs/INTERFACE.md, Reports: ``trendid report --json``)."""
    t = data.t_s
    return {
        'source': str(data.path),
        'kind': data.kind,
        't_start_s': float(t.min()),
        't_end_s': float(t.max()),
        'target_g_min': float(data.target_g.min()),
        'target_g_max': float(data.target_g.max()),
        'tolerance_g_min': float(data.tolerance_g.min()),
        'tolerance_g_max': float(data.tolerance_g.max()),
        'target_from': data.target_from,
        'window': stats.window,
        'lot_changes': {
            'detected': sum(s.reason == 'detected' for s in data.lot_starts),
            'announced': sum(s.reason != 'detected' for s in data.lot_starts),
        },
        'trend_states': 0 if data.trend is None else len(data.trend.t_s),
        'packs': len(stats.packs.weight_g) if stats.packs is not None else 0,
        'packs_recorded': stats.packs.recorded if stats.packs is not None else False,
        'compliance': compliance_dict(stats.packs.overall if stats.packs is not None else None),
        **summary_dict(stats.overall),
        'lots': [
            {
                'number': lot.number,
                'started': lot.started,
                'material': lot.material,
                'batch': lot.batch,
                'first_s': float(t[lot.first]),
                'last_s': float(t[lot.end - 1]),
                **summary_dict(lot.summary),
                'compliance': compliance_dict(lot.compliance),
            }
            for lot in stats.lots
        ],
        'notes': list(data.notes),
    }
