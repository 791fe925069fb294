# mypy: disable-error-code="no-untyped-call"
"""What the demo driver hears and says over DDS: lot announcements, lot changes, the fleet.

One rclpy node in the demo's process (root namespace, absolute names) that, for each cell
``K``: publishes the lot announcements (``trendid_interfaces/LotStart`` on ``/K/lot/start``),
keeps every ``/K/trend/lot_change``, and calls ``/K/grasp_weight_predictor/load_model``
(``trendid_interfaces/srv/LoadModel``, docs/INTERFACE.md "Model swap"; a call waits on its
future's event, never on time); and, for the plant: keeps every ``LotRecord`` heard on
``/fleet/lots`` (the cells' own QoS, transient local: none is missed) and each cell's newest
``/diagnostics`` values. Thread-safe reads; it never touches a cell's state otherwise.
"""

from __future__ import annotations

import threading
from dataclasses import asdict, dataclass
from functools import partial
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from trendid_interfaces.msg import LotChange, LotRecord, LotStart
from trendid_interfaces.srv import LoadModel

from trendid_ros.demo.config import DemoError
from trendid_ros.nodes import ros_messages, topics
from trendid_ros.nodes.fleet_link import FLEET_QOS, FLEET_TOPIC


@dataclass(frozen=True)
class Heard:
    """A record as it went over ``/fleet/lots``."""

    lot_id: str
    cell: str
    """The closing node's fully qualified name."""
    batch: str
    material: str
    grasps: int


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


class FleetWatch(Node):
    """The demo's ears and voice on the plant (module docstring)."""

    def __init__(self, cells: list[str], **kw: Any) -> None:
        """``kw``: of `rclpy.node.Node` (context)."""
        super().__init__('trendid_demo_fleet_watch', **kw)
        self._lock = threading.Lock()
        self._changes: dict[str, list[LotChange]] = {c: [] for c in cells}
        self._heard: dict[str, Heard] = {}
        self._diag: dict[str, dict[str, str]] = {}
        self._starts = {
            c: self.create_publisher(LotStart, f'/{c}/{topics.LOT_START}', topics.LOT_QOS)
            for c in cells
        }
        for c in cells:
            self.create_subscription(
                LotChange,
                f'/{c}/{topics.LOT_CHANGE}',
                partial(self._add_change, c),
                topics.LOT_QOS,
            )
        self._load = {
            c: self.create_client(LoadModel, f'/{c}/{topics.NODE_NAME}/load_model') for c in cells
        }
        self.create_subscription(LotRecord, FLEET_TOPIC, self._on_record, FLEET_QOS)
        self.create_subscription(
            DiagnosticArray, topics.DIAGNOSTICS, self._on_diag, topics.DIAGNOSTICS_QOS
        )

    def _add_change(self, cell: str, msg: LotChange) -> None:
        with self._lock:
            self._changes[cell].append(msg)

    def _on_record(self, msg: LotRecord) -> None:
        h = Heard(msg.lot_id, msg.cell, msg.batch, msg.material, int(msg.grasps))
        with self._lock:
            self._heard.setdefault(h.lot_id, h)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        with self._lock:
            for s in msg.status:
                self._diag[s.hardware_id] = {kv.key: kv.value for kv in s.values}

    def announce(self, cell: str, material: str, batch: str, stamp_s: float) -> None:
        """Publish a LotStart to ``cell`` (once its node listens: see ``listened``)."""
        msg = LotStart(material=material, batch=batch)
        msg.header.stamp = ros_messages.s_to_stamp(stamp_s)
        self._starts[cell].publish(msg)

    def listened(self, cell: str) -> bool:
        """True once the cell's node subscribes to its ``lot/start``."""
        return self._starts[cell].get_subscription_count() > 0

    def changes(self, cell: str) -> list[LotChange]:
        """Every lot change the cell published so far, in order."""
        with self._lock:
            return list(self._changes[cell])

    def heard(self) -> dict[str, Heard]:
        """Every record heard on the fleet topic, by lot_id."""
        with self._lock:
            return dict(self._heard)

    def diagnostics(self, cell: str) -> dict[str, str]:
        """The cell's newest ``/diagnostics`` values (empty before the first)."""
        with self._lock:
            return dict(self._diag.get(f'/{cell}/{topics.NODE_NAME}', {}))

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
            raise DemoError(f'{cell}: no answer from ~/load_model within {timeout_s:g} s')
        r = future.result()
        if r is None:
            raise DemoError(f'{cell}: ~/load_model call failed: {future.exception()}')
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
