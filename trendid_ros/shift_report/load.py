"""Which kind of source a path is, and reading it (:func:`load_source`)."""

from __future__ import annotations

from pathlib import Path

from trendid_ros.bagio import TopicConfig
from trendid_ros.nodes.journal import JOURNAL_NAME
from trendid_ros.shift_report.bag_data import load_bag
from trendid_ros.shift_report.data import ReportSourceError, ShiftData, TargetOptions
from trendid_ros.shift_report.journal_data import load_journal


def load_source(
    path: Path,
    options: TargetOptions = TargetOptions(),  # noqa: B008 - frozen
    topics: TopicConfig = TopicConfig(),  # noqa: B008 - frozen
) -> ShiftData:
    """The shift in ``path``: a state_dir (it holds ``journal.jsonl``) or a rosbag2 bag.

    ReportSourceError (one line naming ``path``) when it is missing, of neither kind,
    unreadable, or holds no labelled grasp.
    """
    path = Path(path)
    if not path.exists():
        raise ReportSourceError(f'{path}: no such state_dir or bag')
    if path.is_dir() and not any(path.iterdir()):
        raise ReportSourceError(f'{path}: empty directory (no {JOURNAL_NAME}, no bag)')
    if path.is_dir() and (path / JOURNAL_NAME).exists():
        return load_journal(path, options)
    if path.is_file() or (path / 'metadata.yaml').is_file():
        return load_bag(path, options, topics)
    raise ReportSourceError(
        f'{path}: neither a node state_dir (no {JOURNAL_NAME}) nor a rosbag2 bag '
        '(no metadata.yaml)'
    )
