"""The shift report (`trendid report`): one HTML page from a node's state_dir or a bag.

Layers: :mod:`.data` (the arrays a report is drawn from), :mod:`.journal_data` and
:mod:`.bag_data` (reading them, :mod:`.load` picks), :mod:`.stats` (the figures' numbers and
their definitions), :mod:`.figures` (matplotlib SVG), :mod:`.page` (the HTML). ROS-free.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from trendid_ros.bagio import TopicConfig
from trendid_ros.shift_report.data import (
    LotStart,
    ReportSourceError,
    ShiftData,
    TargetOptions,
    TrendTrace,
)
from trendid_ros.shift_report.figures import Plot, draw_all
from trendid_ros.shift_report.load import load_source
from trendid_ros.shift_report.page import render_page
from trendid_ros.shift_report.stats import (
    DEFAULT_WINDOW,
    ShiftStats,
    Summary,
    report_dict,
    shift_stats,
)


@dataclass(frozen=True)
class Report:
    """A built report."""

    data: ShiftData
    """What it was drawn from."""
    stats: ShiftStats
    """Its numbers."""
    plots: tuple[Plot, ...]
    """Its figures."""
    html: str
    """The page."""


def build_report(
    source: Path,
    options: TargetOptions = TargetOptions(),  # noqa: B008 - frozen
    topics: TopicConfig = TopicConfig(),  # noqa: B008 - frozen
    window: int = DEFAULT_WINDOW,
    title: str = '',
) -> Report:
    """Read ``source``, compute and draw everything, render the page (ReportSourceError)."""
    data = load_source(source, options, topics)
    stats = shift_stats(data, window)
    plots = tuple(draw_all(data, stats))
    name = title or f'Shift report: {Path(source).resolve().name}'
    return Report(data, stats, plots, render_page(data, stats, plots, name))


__all__ = [
    'DEFAULT_WINDOW',
    'LotStart',
    'Plot',
    'Report',
    'ReportSourceError',
    'ShiftData',
    'ShiftStats',
    'Summary',
    'TargetOptions',
    'TrendTrace',
    'build_report',
    'load_source',
    'report_dict',
    'shift_stats',
]
