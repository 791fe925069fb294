"""The node inside the test process: for the tests whose subject is not DDS between processes.

:class:`InProcessNode` builds a real :class:`GraspWeightNode` in an rclpy Context of its own,
with the ``--ros-args`` a process would get (the same list, parsed by rcl as the node's own
arguments: parameters, ``--params-file``, remaps, ``__ns``), does what ``main`` does with
``autostart`` (``configure_and_activate``), and spins it on a SingleThreadedExecutor thread,
as ``main`` does. The test's client joins that Context (:meth:`InProcessNode.beside`) on an
executor thread of its own, so its messages reach the node inside one DDS participant: no
process start, no discovery, nothing lost on the way. The object answers as a
:class:`~trendid_ros.nodes.process.RosProcess` does where the tests look:

- ``poll()``: None while the node runs; the "exit code" once it stopped (0; 1 if a callback
  raised, which in a process kills it: the traceback is in the log);
- ``wait(t)``: 0 once the shutdown transition finalized the node (``main`` then exits 0);
- ``stop()``: what ``main`` does on SIGINT (stop spinning, ``close``, destroy), idempotent;
- ``log_text()``: every line the node logged, as the process log has it (``[LEVEL] [stamp]
  [logger]: message``), also written to a log file under the test's directory.

Lines are taken by :class:`LogTap`, a logger that passes every call on to rcutils unchanged
(console, ``/rosout``) and keeps the text; this module is registered among rclpy's internal
logging callers so that call sites (and rclpy's per-call-site filters) stay the node's own.
"""

from __future__ import annotations

import os
import threading
import time
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import TracebackType
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl import rcutils_logger
from rclpy.impl.logging_severity import LoggingSeverity
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import try_shutdown

from trendid_ros.nodes.grasp_weight_node import GraspWeightNode

# rclpy documents this list as extendable by third parties: frames of these files are not
# taken for the caller of a log call.
rcutils_logger._internal_callers.append(os.path.realpath(__file__))


class LogLines:
    """The node's log lines, in order (thread-safe), and a file holding the same."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._lock = threading.Lock()
        self._lines: list[str] = []
        self._file = open(path, 'w')  # noqa: SIM115 - closed in close()

    def add(self, line: str) -> None:
        with self._lock:
            self._lines.append(line)
            if not self._file.closed:
                self._file.write(line + '\n')
                self._file.flush()

    def text(self) -> str:
        with self._lock:
            return ''.join(line + '\n' for line in self._lines)

    def close(self) -> None:
        with self._lock:
            self._file.close()


class LogTap(rcutils_logger.RcutilsLogger):
    """A node's logger that also keeps what it logged (module docstring)."""

    def __init__(self, name: str, lines: LogLines) -> None:
        super().__init__(name)
        self._lines = lines

    def log(self, message: Any, severity: Any, **kwargs: Any) -> bool:
        logged = bool(super().log(message, severity, **kwargs))
        if logged:
            level = LoggingSeverity(severity).name
            self._lines.add(f'[{level}] [{time.time():.9f}] [{self.name}]: {message}')
        return logged


class _TappedNode(GraspWeightNode):
    """The node, its log kept, its finalization (the shutdown transition) an event."""

    def __init__(self, lines: LogLines, **kwargs: Any) -> None:
        self._log_lines = lines
        self.finalized = threading.Event()
        super().__init__(**kwargs)

    def get_logger(self) -> LogTap:
        tap = self.__dict__.get('_log_tap')
        if tap is None:
            tap = self._log_tap = LogTap(super().get_logger().name, self._log_lines)
        return tap

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        result = super().on_shutdown(state)
        self.finalized.set()
        return result


class _Spun:
    """A SingleThreadedExecutor with one node, spun on a thread until :meth:`stop`.

    An exception out of a callback ends the thread and is kept (:attr:`error`), as it would
    end a process. :meth:`stop` joins the thread before anything is destroyed (see
    trendid_ros/nodes/spinner.py for why).
    """

    def __init__(self, context: Context, node: Node, period_s: float = 0.05) -> None:
        self.context = context
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(node)
        self.error = ''
        """Traceback of the exception that ended the spinning ('' if none)."""
        self._period_s = period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name='rclpy-spin', daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            while not self._stop.is_set() and self.context.ok():
                self.executor.spin_once(timeout_sec=self._period_s)
        except ExternalShutdownException:
            pass
        except BaseException:
            self.error = traceback.format_exc()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        self.executor.shutdown()


class InProcessNode:
    """The node in this process (module docstring); a context manager that stops it on exit."""

    def __init__(self, ros_args: list[str], log_path: Path) -> None:
        """Start the node with ``ros_args`` (``--ros-args -p name:=value ...``), as main would."""
        self.command = ['grasp_weight_node (in the test process)', *ros_args]
        self._lines = LogLines(log_path)
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self._code: int | None = None
        self._spun: _Spun | None = None
        node = None
        try:
            node = _TappedNode(self._lines, context=self.context, cli_args=ros_args)
            if node.get_parameter('autostart').value:  # what main does
                node.configure_and_activate()
            self._spun = _Spun(self.context, node)
        except BaseException:
            if node is not None:
                node.close()
                node.destroy_node()
            self._close_context()
            raise
        self.node = node

    def poll(self) -> int | None:
        """None while the node runs; else its exit code (class docstring of the module)."""
        if self._code is None and self._spun is not None and self._spun.error:
            self._lines.add(self._spun.error)
            self._code = 1
        if self._code is None and self.node.finalized.is_set():
            self._code = 0
        return self._code

    def wait(self, timeout_s: float) -> int | None:
        """The exit code once the node is finalized or failed, None if it still runs then."""
        deadline = time.monotonic() + timeout_s
        while self.poll() is None and time.monotonic() < deadline:
            self.node.finalized.wait(0.02)
        return self.poll()

    def log_text(self) -> str:
        """Everything the node logged so far."""
        return self._lines.text()

    def stop(self, grace_s: float = 5.0) -> int:
        """Stop spinning, close and destroy the node (``main``'s end); the exit code."""
        if self._spun is not None:
            self._spun.stop()
            code = self.poll()
            self._spun = None
            self.node.close()
            self.node.destroy_node()
            self._code = 0 if code is None else code
        return self._code if self._code is not None else 0

    @contextmanager
    def beside(self, node: Node) -> Iterator[Node]:
        """Spin ``node`` (made with ``context=self.context``) on a thread of its own meanwhile;
        destroyed after."""
        spun = _Spun(self.context, node)
        try:
            yield node
        finally:
            spun.stop()
            node.destroy_node()

    def _close_context(self) -> None:
        try_shutdown(context=self.context)
        self._lines.close()

    def __enter__(self) -> InProcessNode:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        try:
            self.stop()
        finally:
            self._close_context()
