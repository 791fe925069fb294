# mypy: disable-error-code="no-untyped-call"
"""``~/load_model``: the service that swaps the model of a configured node (:mod:`.model_swap`).

The node's executor is single-threaded and must go on answering images while a swap is
prepared, and rclpy answers a request only when its callback returns (an ``async`` callback
awaiting a future keeps Jazzy's executor polling its task and starves every other callback),
so the service lives on a helper node ``<node>_load_model`` in the same namespace and
Context, spun by an executor thread of its own; the service's name is the node's
(``<node>/load_model``). A request, on that thread (one at a time; another while one runs is
refused): load and check the checkpoint (`model_swap.load_checked`), hold the Trend worker,
prepare (`model_swap.prepare`: refit, re-seed, save), then trigger a guard condition of the
node, whose callback switches on the executor thread (:meth:`SwapService._on_switch`:
the node's model, its limits and calibration, the worker and library, ``model_path``), and
answer. Every refusal leaves the old model serving and is counted (``model_swaps_refused``)
and logged; the node's cleanup cancels a swap in flight (refused).
"""

from __future__ import annotations

import threading
import time
from contextlib import ExitStack, suppress
from typing import TYPE_CHECKING

from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from trendid_interfaces.srv import LoadModel

from trendid_ros.nodes.diagnostics import model_info
from trendid_ros.nodes.model_swap import (
    Prepared,
    SwapRefusedError,
    elapsed,
    load_checked,
    prepare,
    reseed_text,
)

if TYPE_CHECKING:
    from trendid_ros.nodes.grasp_weight_node import GraspWeightNode

HOLD_S = 60.0
"""Longest wait for the Trend worker to apply its backlog and hold, s."""


class SwapService:
    """``~/load_model`` of one configured node (module docstring); ``close`` undoes it."""

    def __init__(self, node: GraspWeightNode) -> None:
        self._node = node
        self._busy = threading.Lock()
        self._ready: Prepared | None = None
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
        try:
            model, checked = load_checked(
                n._load_model, path, n.params, n._cal.ctx.camera_focal_px
            )
        except SwapRefusedError as e:
            return self._refused(response, path, str(e))
        lots, journal = n._lots, n._journal
        held = threading.Event()
        end: list[int | None] = [None]

        def on_held() -> None:  # the worker's thread: nothing is being appended
            end[0] = journal.size() if journal is not None else None
            held.set()

        lots.worker.hold(on_held)
        if not held.wait(HOLD_S):
            lots.worker.release()
            return self._refused(response, path, f'the Trend worker did not hold in {HOLD_S} s')
        try:
            prepared = prepare(
                model, path, n.params, lots.cell, journal, end[0], lots.store, checked,
                lots.reports_for, t0,
            )  # fmt: skip
        except Exception as e:  # a library save, a refit: the old model serves on
            lots.worker.release()
            return self._refused(response, path, f'preparing the swap failed: {e!r}')
        self._ready = prepared
        self._switched.clear()
        self._guard.trigger()
        self._switched.wait()
        if self._cancelled:
            return self._refused(response, path, 'the switch failed or the node was cleaned up')
        s = n.stats
        r = prepared.reseeded
        response.success = True
        response.fingerprint = prepared.fingerprint
        response.refit_grasps = prepared.refit_grasps
        response.reseeded_lots = r.refitted if r is not None else 0
        response.seeded_lots = r.seeded if r is not None else 0
        response.dropped_lots = len(r.dropped) if r is not None else 0
        response.swap_s = s.last_swap_s
        response.message = (
            f'model {path} in force (fingerprint {prepared.fingerprint[:12]}) after '
            f'{s.last_swap_s:.3f} s (the switch held decisions for {self.switch_ms:.1f} ms): '
            f'Trend refitted on the {prepared.refit_grasps} grasps of the '
            'current lot; lot library '
            + (reseed_text(prepared.store) if prepared.store is not None else 'off')
        )
        n.get_logger().info(response.message)
        for reason in prepared.no_volume:
            n._rejections.reject('image_volume', reason)
        return response

    def _on_switch(self) -> None:
        """The switch, on the node's executor thread (atomic for its callbacks)."""
        prepared, self._ready = self._ready, None
        if prepared is None:
            return
        t0 = time.perf_counter()
        try:
            if not self._cancelled:
                self._use(prepared)
                s = self._node.stats
                s.swaps += 1
                s.last_swap_s = elapsed(prepared.started)
                s.last_swap = f'{prepared.path}: in force'
        except Exception as e:  # a callback must not crash the node
            self._node._rejections.internal('model swap', e)
            self._cancelled = True
        finally:
            self.switch_ms = 1e3 * (time.perf_counter() - t0)
            self._switched.set()

    def _use(self, prepared: Prepared) -> None:
        """The node's state a swap replaces, replaced (executor thread)."""
        n, cfg = self._node, prepared.model.config
        n._lots.swap_in(prepared)
        n._worker, n.model = n._lots.worker, prepared.model
        n._model_range = (float(cfg.depth_min_mm), float(cfg.depth_max_mm))
        n._model_region_mm = float(cfg.region_mm)
        s = n.stats
        n._cal.adopt(prepared.ctx, n.params, s)
        n._swapped_to = prepared.path
        n.set_parameters([Parameter('model_path', value=prepared.path)])
        s.model, s.model_info = prepared.path, model_info(cfg)
        s.model_fingerprint = prepared.fingerprint
        n._publish_trend()
        n._diag_now.trigger()

    def _refused(self, response: LoadModel.Response, path: str, why: str) -> LoadModel.Response:
        n = self._node
        n.stats.swaps_refused += 1
        n.stats.last_swap = f'{path}: refused: {why}'
        n.get_logger().warning(f'model swap to {path} refused, the old model serves on: {why}')
        response.success = False
        response.message = why
        response.fingerprint = n.stats.model_fingerprint
        return response
