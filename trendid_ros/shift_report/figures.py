"""The shift report's figures: matplotlib, drawn to SVG bytes (no display, no pyplot state).

Every figure has the grasps' time on its x axis (UTC clock time when the stamps are UNIX
times, else seconds from the first grasp) and the lot changes as vertical lines (dashed:
detected, solid: announced), at the first grasp of each new lot.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import matplotlib as mpl
import matplotlib.dates as mdates
import numpy as np
import numpy.typing as npt
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from trendid_ros.shift_report.data import ShiftData
from trendid_ros.shift_report.stats import ShiftStats

DENSE_GRASPS = 1500
"""With more grasps, the per-grasp marks are embedded as a 150 dpi raster inside the SVG (a
shift of 5000 grasps: 1.8 instead of 4.2 MB of page); axes, lines and text stay vector."""

UNIX_STAMPS_FROM_S = 1e8
"""Stamps at or above this (1973 on) are taken as UNIX times and shown as UTC clock times."""

WIDTH_IN = 10.0
"""Figure width, inches."""

COLOURS = {
    'in': '#2e7d32',
    'below': '#1565c0',
    'above': '#d84315',
    'target': '#212121',
    'band': '#a5d6a7',
    'line': '#37474f',
    'detected': '#6a1b9a',
    'announced': '#00838f',
}


@dataclass(frozen=True)
class Plot:
    """One drawn figure."""

    key: str
    """Short id (``weight``, ``packs``, ``success``, ``cv``, ``giveaway``, ``trend``)."""
    title: str
    """Heading on the page."""
    caption: str
    """What it shows, exactly."""
    svg: bytes
    """The figure as a standalone SVG document."""


@dataclass(frozen=True)
class _Axis:
    x: Any
    """The grasps' x values (datetime64 or seconds from t0)."""
    label: str
    dates: bool
    t0: float
    lo: Any
    hi: Any

    def at(self, t_s: npt.NDArray[np.float64]) -> Any:
        return _x_of(t_s, self.dates, self.t0)


def _x_of(t_s: npt.NDArray[np.float64], dates: bool, t0: float) -> Any:
    if dates:
        return (np.asarray(t_s) * 1e6).astype('datetime64[us]')
    return np.asarray(t_s) - t0


def _axis(t_s: npt.NDArray[np.float64]) -> _Axis:
    dates = bool(np.nanmin(t_s) >= UNIX_STAMPS_FROM_S)
    t0 = float(np.nanmin(t_s))
    label = 'time (UTC)' if dates else 'time from the first grasp, s'
    t1 = float(np.nanmax(t_s))
    pad = 0.02 * (t1 - t0) or 1.0
    lo, hi = _x_of(np.array([t0 - pad, t1 + pad]), dates, t0)
    return _Axis(_x_of(t_s, dates, t0), label, dates, t0, lo, hi)


def draw_all(data: ShiftData, stats: ShiftStats) -> list[Plot]:
    """Every figure the data allow (the Trend's only with a Trend)."""
    ax = _axis(data.t_s)
    plots = [
        _weight(data, stats, ax),
        *(
            [_packs(data, stats, ax)]
            if stats.packs is not None and len(stats.packs.weight_g)
            else []
        ),
        _success(data, stats, ax),
        _cv(data, stats, ax),
        _giveaway(data, stats, ax),
    ]
    if data.trend is not None:
        plots.append(_trend(data, ax))
    return plots


def _render(draw: Callable[[Figure], None], height_in: float) -> bytes:
    with mpl.rc_context(
        {'svg.hashsalt': 'trendid-shift-report', 'svg.fonttype': 'path', 'font.size': 9}
    ):
        fig = Figure(figsize=(WIDTH_IN, height_in), layout='constrained')
        draw(fig)
        buf = io.BytesIO()
        fig.savefig(buf, format='svg', metadata={'Date': None}, dpi=150)
    return buf.getvalue()


def _decorate(a: Axes, data: ShiftData, ax: _Axis) -> None:
    """Lot change lines, the time axis, a light grid."""
    n = len(data)
    seen: set[str] = set()
    for start in data.lot_starts:
        if start.index >= n:
            continue
        label = f'lot change ({start.reason})' if start.reason not in seen else None
        seen.add(start.reason)
        a.axvline(
            ax.x[start.index],
            color=COLOURS.get(start.reason, 'grey'),
            linestyle='--' if start.reason == 'detected' else '-',
            linewidth=1.1,
            label=label,
        )
    a.set_xlim(ax.lo, ax.hi)  # every figure spans the whole record
    if ax.dates:
        locator = mdates.AutoDateLocator()  # type: ignore[no-untyped-call]
        a.xaxis.set_major_locator(locator)
        formatter = mdates.ConciseDateFormatter(locator, tz='UTC')  # type: ignore[no-untyped-call]
        a.xaxis.set_major_formatter(formatter)
    a.grid(True, color='#e0e0e0', linewidth=0.6)
    a.set_axisbelow(True)


def _finish(a: Axes, data: ShiftData, ax: _Axis, xlabel: bool = True) -> None:
    """The time axis's label (``xlabel``), `_decorate`, the legend right of the axes."""
    if xlabel:
        a.set_xlabel(ax.label)
    _decorate(a, data, ax)
    a.legend(loc='upper left', bbox_to_anchor=(1.005, 1.0), fontsize=8, frameon=False)


def _dots(a: Axes, x: Any, w: npt.NDArray[np.float64], groups: Any) -> None:
    """One scatter of w per (mask, colour key, label) group that has a point (raster if dense)."""
    dense = len(w) > DENSE_GRASPS
    for mask, key, label in groups:
        if np.any(mask):
            a.scatter(
                x[mask],
                w[mask],
                s=4 if dense else 9,
                color=COLOURS[key],
                label=label,
                zorder=3,
                rasterized=dense,
            )


def _weight(data: ShiftData, stats: ShiftStats, ax: _Axis) -> Plot:
    w, t, tol = data.weight_g, data.target_g, data.tolerance_g
    below, above = w < t - tol, w > t + tol

    def draw(fig: Figure) -> None:
        a = fig.add_subplot()
        a.fill_between(
            ax.x,
            t - tol,
            t + tol,
            step='mid',
            color=COLOURS['band'],
            alpha=0.45,
            lw=0,
            label='tolerance band',
        )
        a.plot(
            ax.x,
            t,
            drawstyle='steps-mid',
            color=COLOURS['target'],
            lw=1.2,
            label='target',
            zorder=4,
        )
        groups = (
            (stats.success, 'in', 'in tolerance'),
            (below, 'below', 'below T - tol'),
            (above, 'above', 'above T + tol'),
        )
        _dots(a, ax.x, w, groups)
        a.set_ylabel('delivered weight, g')
        _finish(a, data, ax)

    return Plot(
        'weight',
        'Delivered weight against the target',
        'Each dot is one labelled grasp: its weight on the scale, at the time of its image. '
        'The black line is the target T, the green band T - tol .. T + tol.',
        _render(draw, 3.4),
    )


def _packs(data: ShiftData, stats: ShiftStats, ax: _Axis) -> Plot:
    p = stats.packs
    assert p is not None
    t = np.array([x.t_s for x in data.packs] if p.recorded else data.t_s, dtype=np.float64)
    x = ax.at(t)
    w, qn, t1 = p.weight_g, p.nominal_g, p.t1_g
    reject, below = w < qn - 2 * t1, (w < qn - t1) & (w >= qn - 2 * t1)

    def draw(fig: Figure) -> None:
        a = fig.add_subplot()
        for y, style, label in (
            (qn, '-', 'Qn'),
            (qn - t1, '--', 'Qn - T1'),
            (qn - 2 * t1, ':', 'Qn - T2'),
        ):
            a.plot(
                x,
                y,
                drawstyle='steps-mid',
                color=COLOURS['target'],
                ls=style,
                lw=1.1,
                label=label,
                zorder=4,
            )
        groups = (
            (~(reject | below), 'in', 'at or above Qn - T1'),
            (below, 'below', 'below Qn - T1'),
            (reject, 'above', 'below Qn - T2 (reject)'),
        )
        _dots(a, x, w, groups)
        a.set_ylabel('pack weight, g')
        _finish(a, data, ax)

    what = (
        'one pack the node journaled (one grasp or more), at the time of its last grasp'
        if p.recorded
        else 'one grasp counted as a pack of one (the source records no packs)'
    )
    return Plot(
        'packs',
        'Pack weights against Qn, Qn - T1 and Qn - T2',
        f'Each dot is {what}. Lines: the nominal quantity Qn, Qn - T1 (at most 2.5 % of '
        'packs may be below it) and Qn - T2 (no pack may be below it: a reject); T1 from '
        'Annex I of Directive 76/211/EEC.',
        _render(draw, 3.4),
    )


def _success(data: ShiftData, stats: ShiftStats, ax: _Axis) -> Plot:
    overall = stats.overall.success_rate
    draw = _rolling_draw(
        data,
        stats,
        ax,
        stats.rolling_success,
        overall,
        ('in', 'line'),
        'in tolerance, %',
        (-3, 103),
    )
    return Plot(
        'success',
        'Success rate',
        f'Share of grasps with |w - T| <= tol: over the last {stats.window} grasps at each '
        f'grasp (solid) and over the whole record, {100 * overall:.1f} % (dotted).',
        _render(draw, 2.8),
    )


def _cv(data: ShiftData, stats: ShiftStats, ax: _Axis) -> Plot:
    draw = _rolling_draw(
        data,
        stats,
        ax,
        stats.rolling_cv,
        stats.overall.cv,
        ('line', 'above'),
        'CV of weight, %',
        (0, None),
    )
    return Plot(
        'cv',
        'Coefficient of variation of the delivered weight',
        f'CV = s / m (sample standard deviation over mean) of the delivered weights: over the '
        f'last {stats.window} grasps at each grasp (solid) and over the whole record '
        f'(dotted).',
        _render(draw, 2.8),
    )


def _rolling_draw(
    data: ShiftData,
    stats: ShiftStats,
    ax: _Axis,
    rolling: npt.NDArray[np.float64],
    overall: float,
    colours: tuple[str, str],
    ylabel: str,
    ylim: tuple[float, float | None],
) -> Callable[[Figure], None]:
    """The drawing of a rolling figure over the grasps and its whole-record value, in %.

    Rolling solid in ``colours[0]``, whole record dotted in ``colours[1]`` (not drawn where
    it is not finite), y limits ``ylim`` (bottom, top; None: autoscaled).
    """

    def draw(fig: Figure) -> None:
        a = fig.add_subplot()
        a.plot(
            ax.x,
            100 * rolling,
            color=COLOURS[colours[0]],
            lw=1.4,
            label=f'rolling, last {stats.window} grasps',
        )
        if np.isfinite(overall):
            a.axhline(
                100 * overall, color=COLOURS[colours[1]], ls=':', lw=1.2, label='whole record'
            )
        a.set_ylim(bottom=ylim[0], top=ylim[1])  # top None: as autoscaled
        a.set_ylabel(ylabel)
        _finish(a, data, ax)

    return draw


def _giveaway(data: ShiftData, stats: ShiftStats, ax: _Axis) -> Plot:
    def draw(fig: Figure) -> None:
        top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(1.0, 1.0))
        dense = len(data) > DENSE_GRASPS
        top.vlines(
            ax.x,
            0,
            stats.give_away_g,
            color=COLOURS['above'],
            lw=1.2,
            label='give-away',
            rasterized=dense,
        )
        top.vlines(
            ax.x,
            0,
            -stats.under_fill_g,
            color=COLOURS['below'],
            lw=1.2,
            label='under-fill',
            rasterized=dense,
        )
        top.axhline(0, color=COLOURS['target'], lw=0.8)
        top.set_ylabel('per grasp, g')
        bottom.plot(
            ax.x, np.cumsum(stats.give_away_g), color=COLOURS['above'], lw=1.4, label='give-away'
        )
        bottom.plot(
            ax.x, np.cumsum(stats.under_fill_g), color=COLOURS['below'], lw=1.4, label='under-fill'
        )
        bottom.set_ylabel('cumulative, g')
        _finish(top, data, ax, xlabel=False)
        _finish(bottom, data, ax)

    return Plot(
        'giveaway',
        'Give-away and under-fill',
        'Top: per grasp, give-away max(w - T, 0) upwards and under-fill max(T - w, 0) '
        'downwards, in grams. Bottom: their running sums over the record.',
        _render(draw, 4.2),
    )


def _trend(data: ShiftData, ax: _Axis) -> Plot:
    trend = data.trend
    assert trend is not None
    x = ax.at(trend.t_s)
    d = trend.z.shape[1]
    cycle = ['#1565c0', '#d84315', '#2e7d32', '#6a1b9a', '#f9a825', '#00838f']

    def draw(fig: Figure) -> None:
        a = fig.add_subplot()
        for j in range(d):
            colour = cycle[j % len(cycle)]
            if trend.pairs:
                for k in range(0, len(x) - 1, 2):
                    a.plot(
                        x[k : k + 2],
                        trend.z[k : k + 2, j],
                        color=colour,
                        lw=1.2,
                        ls='--',
                        marker='o',
                        ms=4,
                        label=f'z{j + 1}' if k == 0 else None,
                    )
            else:
                a.plot(x, trend.z[:, j], color=colour, lw=1.3, label=f'z{j + 1}')
        a.set_ylabel('Trend z')
        _finish(a, data, ax)

    return Plot(
        'trend',
        'The Trend over time',
        f'The latent Trend z ({d} dimension{"s" if d > 1 else ""}) the node estimates from the '
        f'weights: how the material behaves now. From {trend.what}.'
        + (' Each lot is drawn from its first to its last state.' if trend.pairs else ''),
        _render(draw, 3.0),
    )
