# mypy: disable-error-code="no-untyped-call"
"""A real `GraspWeightNode` inside the benchmark process, for calling its callbacks directly.

rclpy gets a context of its own (no signal handlers) on this process's isolated DDS domain;
no executor spins, so no message arrives and nothing but the node's own publishers runs.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import try_shutdown

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.nodes import process
from trendid_ros.nodes.cell_calibration import PARAMETER
from trendid_ros.nodes.grasp_weight_node import GraspWeightNode


def calibration_parameters(cal: CellCalibration | None) -> list[Parameter]:
    """Node parameters stating every field of ``cal`` (none for None)."""
    if cal is None:
        return []
    return [Parameter(PARAMETER[k], value=v) for k, v in cal.to_dict().items()]


@contextmanager
def inprocess_node(
    model_path: Path,
    num_candidates: int,
    calibration: CellCalibration | None = None,
    namespace: str = '',
) -> Iterator[GraspWeightNode]:
    """The node with ``model_path`` and K candidates; destroyed (and rclpy shut down) after.

    ``calibration``: the cell's, as the node's parameters (`calibration_parameters`; None: the
    model's training calibration, which a model trained on several cells does not have).
    ``namespace``: the node's (two nodes in one process need two, or their loggers clash).
    """
    process.child_env()  # isolates this process's DDS first if nothing has yet
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = GraspWeightNode(
            context=context,
            namespace=namespace,
            parameter_overrides=[
                Parameter('model_path', value=str(model_path)),
                Parameter('num_candidates', value=num_candidates),
                *calibration_parameters(calibration),
            ],
        )
        node.configure_and_activate()
        yield node
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        try_shutdown(context=context)
