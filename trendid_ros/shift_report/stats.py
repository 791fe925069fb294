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
a grasp are left out. ROS-free.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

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
    return ShiftStats(
        overall=summarise(w, t, tol),
        lots=_lots(data),
        success=success,
        give_away_g=np.maximum(w - t, 0.0),
        under_fill_g=np.maximum(t - w, 0.0),
        rolling_success=rate,
        rolling_cv=cv,
        window=window,
    )


def _lots(data: ShiftData) -> tuple[LotSummary, ...]:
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
            )
        )
    return tuple(lots)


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
            }
            for lot in stats.lots
        ],
        'notes': list(data.notes),
    }
