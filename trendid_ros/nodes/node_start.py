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
from trendid_ros.nodes.journal import Journal, JournalError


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
