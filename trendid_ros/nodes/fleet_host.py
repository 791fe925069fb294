# mypy: disable-error-code="no-untyped-call"
"""``fleet_host``: several cells' ``grasp_weight_predictor`` nodes in one process, one model.

    python -m trendid_ros.nodes.fleet_host --ros-args -p model_path:=model.pt
        -p cells:='[cell1, cell2, cell3]' -p state_root:=/var/lib/trendid    (one line)

Each cell K is a :class:`GraspWeightNode` in namespace ``/K``, exactly as a separate
``grasp_weight_node`` with ``namespace:=K`` would be; all share one :class:`SharedModels` copy
of the weights (immutable after loading, so concurrent forwards are safe). Each cell runs on a
thread of its own (``executor`` ``per_cell``: :class:`CellSpinners`) or all on one
``MultiThreadedExecutor`` (``multi``; each node keeps its mutually exclusive default callback
group), so one cell's callbacks never run concurrently while different cells' do. Parameters
and exit codes: docs/INTERFACE.md ("The fleet").
"""

from __future__ import annotations

import os
import re
import sys
import threading
import time
from contextlib import ExitStack
from pathlib import Path

from rclpy.exceptions import InvalidParameterTypeException
from rclpy.executors import (
    Executor,
    ExternalShutdownException,
    MultiThreadedExecutor,
    SingleThreadedExecutor,
)
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future
from rclpy.utilities import ok

from trendid_ros.core.model import GraspModel
from trendid_ros.nodes.grasp_weight_node import GraspWeightNode
from trendid_ros.nodes.node_start import NodeStartError, load_model
from trendid_ros.nodes.spinner import spin_main

HOST_NAME = 'fleet_host'
"""Node name of the host's own (parameter-holding) node."""

EXECUTORS = ('per_cell', 'multi')
"""``per_cell``: a SingleThreadedExecutor per cell on its own thread (default);
``multi``: one MultiThreadedExecutor over every cell (``threads`` threads)."""

_CELL = re.compile(r'[A-Za-z][A-Za-z0-9_]*')


class SharedModels:
    """``model_path -> GraspModel``, loaded once per resolved path (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._models: dict[str, GraspModel] = {}

    def __call__(self, path: str) -> GraspModel:
        """The model of ``path``, loaded on first use (NodeStartError as the node's)."""
        key = str(Path(path).resolve()) if path else path
        with self._lock:
            model = self._models.get(key)
            if model is None:
                model = self._models[key] = load_model(path)
            return model

    @property
    def loaded(self) -> int:
        """Distinct models in memory."""
        with self._lock:
            return len(self._models)


def check_cells(cells: list[str]) -> list[str]:
    """The cell names, or NodeStartError naming the bad or repeated one."""
    if not cells:
        raise NodeStartError('parameter cells is empty: name at least one cell, e.g. [cell1]')
    for c in cells:
        if not _CELL.fullmatch(c):
            raise NodeStartError(
                f'parameter cells: {c!r} is not a ROS namespace token (letter, then letters, '
                'digits, _)'
            )
    dup = sorted({c for c in cells if cells.count(c) > 1})
    if dup:
        raise NodeStartError(f'parameter cells: {", ".join(dup)} named more than once')
    return list(cells)


def parse_cells(text: str) -> list[str]:
    """Cell names from ``'cell1,cell2'`` or ``'[cell1, cell2]'`` (launch argument), checked."""
    inner = text.strip().removeprefix('[').removesuffix(']')
    return check_cells([c.strip().strip('\'"') for c in inner.split(',') if c.strip()])


def make_cells(
    cells: list[str],
    model_path: str,
    state_root: str,
    models: SharedModels,
    **node_kwargs: object,
) -> list[GraspWeightNode]:
    """One configured and active node per cell (in namespace ``/cell``), one model for all."""
    nodes: list[GraspWeightNode] = []
    try:
        for cell in check_cells(cells):
            overrides = [Parameter('model_path', value=model_path)]
            if state_root:
                overrides.append(Parameter('state_dir', value=str(Path(state_root) / cell)))
            node = GraspWeightNode(
                model_loader=models,
                namespace=cell,
                parameter_overrides=overrides,
                **node_kwargs,
            )
            nodes.append(node)
            if node.autostart:
                try:
                    node.configure_and_activate()
                except NodeStartError as e:
                    raise NodeStartError(f'cell {cell}: {e}') from e
    except BaseException:
        close_cells(nodes)
        raise
    return nodes


def close_cells(nodes: list[GraspWeightNode]) -> None:
    """Stop every cell's worker, close its journal, destroy it."""
    for node in reversed(nodes):
        node.close()
        node.destroy_node()
    nodes.clear()


def default_threads(cells: int) -> int:
    """One executor thread per cell plus one, at most the CPU count plus one."""
    return min(cells, os.cpu_count() or 1) + 1


class CellSpinners:
    """A SingleThreadedExecutor per cell, each spun on a thread of its own.

    Each thread waits on its own cell's entities only (rclpy builds the wait set in Python
    on every spin, so one executor over every cell's entities costs in proportion to all of
    them per event). Stopping joins every thread before anything is destroyed
    (spinner.py says why).
    """

    def __init__(self, nodes: list[GraspWeightNode], period_s: float = 0.1) -> None:
        self._stop = threading.Event()
        self._period_s = period_s
        self._executors = []
        self._threads = []
        for n in nodes:
            ex = SingleThreadedExecutor()
            ex.add_node(n)
            t = threading.Thread(target=self._spin, args=(ex,), name=f'spin-{n.get_namespace()}')
            self._executors.append(ex)
            self._threads.append(t)
            t.start()

    def _spin(self, executor: SingleThreadedExecutor) -> None:
        try:
            while not self._stop.is_set() and ok():
                executor.spin_once(timeout_sec=self._period_s)
        except ExternalShutdownException:
            pass
        except Exception:
            if ok():
                raise

    def stop(self) -> None:
        """Stop and join every thread, then shut the executors down."""
        self._stop.set()
        for t in self._threads:
            t.join()
        for ex in self._executors:
            ex.shutdown()


def _all_finished(nodes: list[GraspWeightNode]) -> Future:
    """Done once every cell went through its shutdown transition."""
    done = Future()
    left = {id(n) for n in nodes}
    lock = threading.Lock()

    def finished(node: GraspWeightNode) -> None:
        with lock:
            left.discard(id(node))
            if not left and not done.done():
                done.set_result(True)

    for n in nodes:
        n.finished.add_done_callback(lambda _, n=n: finished(n))
    return done


def _serve(owned: ExitStack) -> tuple[Executor, Future]:
    """The host node and its cells (torn down on the way out), spun until all are finalized."""
    host = Node(HOST_NAME)
    owned.callback(host.destroy_node)
    try:
        cells = list(host.declare_parameter('cells', Parameter.Type.STRING_ARRAY).value or [])
    except InvalidParameterTypeException as e:
        raise NodeStartError(
            f'parameter cells must be a list of names, e.g. cells:=[cell1,cell2] ({e})'
        ) from e
    model_path = str(host.declare_parameter('model_path', '').value)
    state_root = str(host.declare_parameter('state_root', '').value)
    threads = int(host.declare_parameter('threads', 0).value)
    models = SharedModels()
    t0 = time.perf_counter()
    nodes = make_cells(cells, model_path, state_root, models)
    owned.callback(close_cells, nodes)
    mode = str(host.declare_parameter('executor', EXECUTORS[0]).value)
    if mode not in EXECUTORS:
        raise NodeStartError(f'parameter executor {mode!r} is not one of {EXECUTORS}')
    if mode == 'multi':
        threads = threads or default_threads(len(nodes))
        executor: Executor = MultiThreadedExecutor(num_threads=threads)
        for n in nodes:
            executor.add_node(n)
    else:
        executor = SingleThreadedExecutor()
        owned.callback(CellSpinners(nodes).stop)  # joined before any node is destroyed
        threads = len(nodes) + 1
    executor.add_node(host)
    host.get_logger().info(
        f'serving cells {", ".join(cells)} with {models.loaded} model copy '
        f'({model_path}), executor {mode} ({threads} threads), started in '
        f'{time.perf_counter() - t0:.2f} s'
    )
    return executor, _all_finished(nodes)


def main(args: list[str] | None = None) -> int:
    """Entry point: spin every cell until SIGINT/SIGTERM or all took the shutdown transition."""
    return spin_main(args, HOST_NAME, _serve, NodeStartError)


if __name__ == '__main__':
    sys.exit(main())
