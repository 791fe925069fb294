# mypy: disable-error-code="no-untyped-call"
"""What the node's configure opens, each failure a :class:`NodeStartError` naming what and why.

The model checkpoint (parameter ``model_path``) and the journal in ``state_dir`` (a torn last
record or damaged records are repaired and logged, not fatal); the parameters' start values
are :mod:`.ros_params`'s.
"""

from __future__ import annotations

from pathlib import Path

from rclpy.impl.rcutils_logger import RcutilsLogger

from trendid_ros.core.model import CheckpointError, GraspModel
from trendid_ros.nodes.diagnostics import NodeStats
from trendid_ros.nodes.journal import Journal, JournalError
from trendid_ros.nodes.params import NodeParams


class NodeStartError(RuntimeError):
    """The node cannot start (model file, state directory); the message says why."""


def load_model(path: str) -> GraspModel:
    """The checkpoint ``path`` (parameter ``model_path``)."""
    if not path:
        raise NodeStartError(
            'parameter model_path is empty: pass a checkpoint, '
            'e.g. --ros-args -p model_path:=model.pt (trendid train writes one)'
        )
    if not Path(path).is_file():
        raise NodeStartError(f'model_path {path}: no such file')
    try:
        return GraspModel.load(path)
    except CheckpointError as e:
        raise NodeStartError(f'model_path {path}: {e}') from e


def open_journal(state_dir: str, logger: RcutilsLogger) -> Journal | None:
    """The journal of ``state_dir`` (None: ``''``, in memory only); repairs logged."""
    if not state_dir:
        return None
    try:
        journal = Journal(Path(state_dir))
    except JournalError as e:
        raise NodeStartError(f'state_dir {state_dir}: {e}') from e
    r = journal.report
    if r.torn_bytes or r.damaged_lines:
        logger.warning(
            f'journal {r.path}: cut a torn last record ({r.torn_bytes} bytes), '
            f'skipped {r.damaged_lines} damaged records'
        )
    return journal


def log_configured(
    logger: RcutilsLogger, p: NodeParams, stats: NodeStats, region_mm: float
) -> None:
    """Log what a configured node runs with, and any caveat."""
    logger.info(
        f'configured: model {p.model_path} ({stats.model_info}), {p.num_candidates} '
        f'candidates in [{p.depth_min_mm:g}, {p.depth_max_mm:g}] mm, policy {p.policy}, '
        f'state_dir {p.state_dir or "(none)"}, region of interest {p.roi.text()}, '
        f'lot detection {stats.lot_detection}, lot library {stats.library}, '
        f'cell calibration {stats.calibration} ({stats.calibration_source})'
    )
    if p.roi_mm_per_px and not region_mm:
        logger.warning(
            'the model does not record its trained region size (an older checkpoint): '
            'the scale of the region of interest is not checked'
        )
