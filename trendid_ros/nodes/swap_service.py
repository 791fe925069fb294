# mypy: disable-error-code="no-untyped-call"
"""``~/load_model``: the service that swaps the model of a configured node's cell session.

The node's executor is single-threaded and must go on answering images while a swap is
prepared, and rclpy answers a request only when its callback returns (an ``async`` callback
awaiting a future keeps Jazzy's executor polling its task and starves every other callback),
so the service lives on a helper node ``<node>_load_model`` in the same namespace and
Context, spun by an executor thread of its own; the service's name is the node's
(``<node>/load_model``). A request, on that thread (one at a time; another while one runs is
refused): load and check the checkpoint (`cell_session.load_checked`), hold the Trend worker
of the session in force (`TrendWorker.hold`: what is queued is applied, then grasps are
journaled but kept), open the next session on the journal up to its size then
(`cell_session.open_session`: refit, re-seed, save), then trigger a guard condition of the
node, whose callback asks the node to install it on the executor thread
(`GraspWeightNode.install`: replaced whole, the kept grasps handed over), and answer. Every
refusal leaves the old model serving and is counted (``model_swaps_refused``) and logged; the
node's cleanup cancels a swap in flight (refused).
"""

from __future__ import annotations

import threading
import time
from contextlib import ExitStack, suppress
from typing import TYPE_CHECKING

from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from trendid_interfaces.srv import LoadModel

from trendid_ros.nodes.cell_session import (
    CellSession,
    SwapRefusedError,
    load_checked,
    open_session,
    reseed_text,
)
from trendid_ros.nodes.worker_reports import NodeReports

if TYPE_CHECKING:
    from trendid_ros.nodes.grasp_weight_node import GraspWeightNode

HOLD_S = 60.0
"""Longest wait for the Trend worker to apply its backlog and hold, s."""


class SwapService:
    """``~/load_model`` of one configured node (module docstring); ``close`` undoes it."""

    def __init__(self, node: GraspWeightNode) -> None:
        self._node = node
        self._busy = threading.Lock()
        self._ready: CellSession[NodeReports] | None = None
        self._t0 = 0.0  # time.monotonic() of the request in flight
        self._switched = threading.Event()
        self._cancelled = False
        self.switch_ms = 0.0
        """How long the last switch held the executor thread (no image answered), ms."""
        self._owned = ExitStack()
        guard = node.create_guard_condition(self._on_switch)
        self._owned.callback(node.destroy_guard_condition, guard)
        self._guard = guard
        helper = Node(
            f'{node.get_name()}_load_model',
            namespace=node.get_namespace(),
            context=node.context,
            start_parameter_services=False,
        )
        self._owned.callback(helper.destroy_node)
        name = f'{node.get_fully_qualified_name()}/load_model'
        helper.create_service(LoadModel, name, self._on_request)
        self._executor = SingleThreadedExecutor(context=node.context)
        self._executor.add_node(helper)
        self._thread = threading.Thread(target=self._spin, name='load-model', daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        with suppress(ExternalShutdownException):
            self._executor.spin()

    def close(self) -> None:
        """Cancel a swap in flight, stop the helper's executor, destroy what was made."""
        self._cancelled = True
        self._switched.set()
        self._executor.shutdown(timeout_sec=HOLD_S)
        self._thread.join(HOLD_S)
        self._owned.close()

    def _on_request(
        self, request: LoadModel.Request, response: LoadModel.Response
    ) -> LoadModel.Response:
        t0 = time.monotonic()
        if not self._busy.acquire(blocking=False):
            return self._refused(response, request.model_path, 'another swap is in progress')
        try:
            return self._swap(request.model_path, t0, response)
        finally:
            self._busy.release()

    def _swap(self, path: str, t0: float, response: LoadModel.Response) -> LoadModel.Response:
        n = self._node
        n.get_logger().info(f'model swap to {path}: loading and checking')
        old = n.session
        try:
            f = old.cal.ctx.camera_focal_px
            model = load_checked(n.model_loader, path, n.params, f)
        except SwapRefusedError as e:
            return self._refused(response, path, str(e))
        journal, held = n.cell.journal, threading.Event()
        end: list[int | None] = [None]

        def on_held() -> None:  # the worker's thread: nothing is being appended
            end[0] = journal.size() if journal is not None else None
            held.set()

        old.worker.hold(on_held)
        if not held.wait(HOLD_S):
            old.worker.release()
            return self._refused(response, path, f'the Trend worker did not hold in {HOLD_S} s')
        try:
            new = open_session(n.cell, model, path, n.params, old, end[0])
        except Exception as e:  # a library save, a refit: the old model serves on
            old.worker.release()
            return self._refused(response, path, f'preparing the swap failed: {e!r}')
        self._ready, self._t0 = new, t0
        self._switched.clear()
        self._guard.trigger()
        self._switched.wait()
        if self._cancelled:
            return self._refused(response, path, 'the switch failed or the node was cleaned up')
        s, r, k = n.stats, new.store.reseeded if new.store else None, len(new.refit.current)
        response.success = True
        response.fingerprint = new.fingerprint
        response.refit_grasps = k
        response.reseeded_lots = r.refitted if r is not None else 0
        response.seeded_lots = r.seeded if r is not None else 0
        response.dropped_lots = len(r.dropped) if r is not None else 0
        response.swap_s = s.last_swap_s
        response.message = (
            f'model {path} in force (fingerprint {new.fingerprint[:12]}) after '
            f'{s.last_swap_s:.3f} s (the switch held decisions for {self.switch_ms:.1f} ms): '
            f'Trend refitted on the {k} grasps of the current lot; lot library '
            + (reseed_text(new.store) if new.store is not None else 'off')
        )
        n.get_logger().info(response.message)
        return response

    def _on_switch(self) -> None:
        """The switch, on the node's executor thread (atomic for its callbacks)."""
        new, self._ready = self._ready, None
        if new is None:
            return
        t0 = time.perf_counter()
        try:
            if not self._cancelled:
                self._node.install(new)
                s = self._node.stats
                s.swaps += 1
                s.last_swap_s = time.monotonic() - self._t0
                s.last_swap = f'{new.path}: in force'
        except Exception as e:  # a callback must not crash the node
            self._node.rejections.internal('model swap', e)
            self._cancelled = True
        finally:
            self.switch_ms = 1e3 * (time.perf_counter() - t0)
            self._switched.set()

    def _refused(self, response: LoadModel.Response, path: str, why: str) -> LoadModel.Response:
        n = self._node
        n.stats.swaps_refused += 1
        n.stats.last_swap = f'{path}: refused: {why}'
        n.get_logger().warning(f'model swap to {path} refused, the old model serves on: {why}')
        response.success = False
        response.message = why
        response.fingerprint = n.stats.model_fingerprint
        return response
