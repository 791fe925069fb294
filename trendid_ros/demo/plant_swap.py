# mypy: disable-error-code="no-untyped-call"
"""The plant demo's model swap: ``~/load_model`` of each running cell, over DDS.

One rclpy node in the demo's process with a ``trendid_interfaces/srv/LoadModel`` client per
cell ``K`` (``/K/grasp_weight_predictor/load_model``, docs/INTERFACE.md "Model swap"); the
demo's spinner spins it, so a call waits on its future's event, never on time. The swap is
this module's :meth:`ModelSwapper.swap` alone: the rest of the demo only reads its
:class:`SwapOutcome`.
"""

from __future__ import annotations

import threading
from dataclasses import asdict, dataclass
from typing import Any

from rclpy.node import Node
from trendid_interfaces.srv import LoadModel

from trendid_ros.demo.config import DemoError
from trendid_ros.nodes import topics

SERVICE = 'load_model'
"""The node's swap service (``~/load_model``)."""


@dataclass(frozen=True)
class SwapOutcome:
    """A cell's answer to ``~/load_model`` (the LoadModel response's fields)."""

    success: bool
    """The new model is in force."""
    message: str
    """What was done, or why refused."""
    fingerprint: str
    """``model_fingerprint`` of the model in force after the call."""
    refit_grasps: int
    """Labelled grasps of the current lot refitted under the new model."""
    reseeded_lots: int
    """Library lots refitted from the journal."""
    seeded_lots: int
    """Training seeds of the new checkpoint in the new library."""
    dropped_lots: int
    """Library lots dropped (their grasps are not in the cell's journal)."""
    swap_s: float
    """Request to switch, s, as the node measured it."""

    def as_dict(self) -> dict[str, Any]:
        """The JSON object of the answer."""
        return asdict(self)


class ModelSwapper(Node):
    """A ``~/load_model`` client per cell (module docstring)."""

    def __init__(self, cells: list[str], **kw: Any) -> None:
        """``kw``: of `rclpy.node.Node` (context)."""
        super().__init__('trendid_demo_model_swapper', **kw)
        self._load = {
            c: self.create_client(LoadModel, f'/{c}/{topics.NODE_NAME}/{SERVICE}') for c in cells
        }

    def offered(self, cell: str) -> bool:
        """True once the cell's node offers ``~/load_model``."""
        return bool(self._load[cell].service_is_ready())

    def swap(self, cell: str, model_path: str, timeout_s: float) -> SwapOutcome:
        """Ask ``cell`` to swap to ``model_path``; its answer (DemoError: no answer in time)."""
        done = threading.Event()
        future = self._load[cell].call_async(LoadModel.Request(model_path=model_path))
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(timeout_s):
            future.cancel()
            raise DemoError(f'{cell}: no answer from ~/{SERVICE} within {timeout_s:g} s')
        r = future.result()
        if r is None:
            raise DemoError(f'{cell}: ~/{SERVICE} call failed: {future.exception()}')
        return SwapOutcome(
            bool(r.success),
            str(r.message),
            str(r.fingerprint),
            int(r.refit_grasps),
            int(r.reseeded_lots),
            int(r.seeded_lots),
            int(r.dropped_lots),
            float(r.swap_s),
        )
