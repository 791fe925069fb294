# mypy: disable-error-code="no-untyped-call"
"""Spinning rclpy: the node executables' ``main`` tail, and a background spinner.

:func:`spin_main` is what every node executable's ``main`` shares: the Fast DDS profile,
``rclpy.init``, the caller's start (its nodes and executor), spinning until a future is done
(the shutdown transition) and ``FINAL_SPIN_S`` more, then the teardown; SIGINT/SIGTERM is a
clean stop, a refused start exits 1.

:class:`BackgroundSpinner`: an rclpy Context with a SingleThreadedExecutor spun on a
background thread, torn down safely. The thread loops ``spin_once(timeout_sec=period_s)``
until told to stop. Teardown joins the thread *before* anything is destroyed: the executor's
own ``shutdown`` in Jazzy destroys its guard condition without waiting for a spin in
progress, and a node destroyed while another thread is inside ``rcl_wait`` on it crashes the
process (seen as a segfault in ``destroy_node`` on a loaded machine).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager

import rclpy
from rclpy.context import Context
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future
from rclpy.utilities import ok, try_shutdown

from trendid_ros import rosenv

FINAL_SPIN_S = 0.5
"""After the shutdown transition, spin this long so its answer reaches the caller, s."""

Start = Callable[[ExitStack], tuple[Executor, Future]]
"""``start(owned) -> (executor, done)``: make the nodes (registering each one's teardown on
``owned``, run in reverse before rclpy shuts down) and the executor that spins them until
``done``."""


def spin_main(args: list[str] | None, name: str, start: Start, refused: type[Exception]) -> int:
    """Run a node executable (module docstring) with ``args``; its exit code.

    ``refused``: the start error (logged as fatal ``cannot start: ...`` under ``name``: 1).
    """
    rosenv.use_fastdds_profile()  # before rclpy: loopback UDP, big SHM segments
    with ExitStack() as owned:
        owned.callback(try_shutdown)
        try:
            rclpy.init(args=args)
            executor, done = start(owned)
            executor.spin_until_future_complete(done)
            deadline = time.monotonic() + FINAL_SPIN_S
            while time.monotonic() < deadline:
                executor.spin_once(timeout_sec=deadline - time.monotonic())
        except refused as e:
            rclpy.logging.get_logger(name).fatal(f'cannot start: {e}')
            return 1
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except Exception:
            if ok():
                raise
            # SIGINT/SIGTERM shut the context down while the executor was building its wait
            # set (rclpy raises RCLError 'context is not valid' then): a clean stop all the same.
    return 0


class BackgroundSpinner:
    """A Context of its own, an executor on a thread, and the nodes added to it."""

    def __init__(self, period_s: float = 0.05) -> None:
        """Initialise rclpy in a new Context (no signal handlers: the caller owns Ctrl-C)."""
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.executor = SingleThreadedExecutor(context=self.context)
        self._period_s = period_s
        self._stop = threading.Event()
        self._nodes: list[Node] = []
        self._thread = threading.Thread(target=self._spin, name='rclpy-spin', daemon=True)

    def add(self, node: Node) -> None:
        """Spin ``node`` too (it must have been made with ``context=self.context``)."""
        self._nodes.append(node)
        self.executor.add_node(node)

    def start(self) -> None:
        """Start the spinning thread."""
        self._thread.start()

    def _spin(self) -> None:
        try:
            while not self._stop.is_set() and self.context.ok():
                self.executor.spin_once(timeout_sec=self._period_s)
        except ExternalShutdownException:
            pass

    def close(self) -> None:
        """Stop and join the thread, then destroy the nodes and shut the Context down."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        self.executor.shutdown()
        for node in reversed(self._nodes):
            node.destroy_node()
        self._nodes.clear()
        try_shutdown(context=self.context)


@contextmanager
def background_spinner(period_s: float = 0.05) -> Iterator[BackgroundSpinner]:
    """A :class:`BackgroundSpinner`, closed on exit: add nodes made in its context, start."""
    spinner = BackgroundSpinner(period_s)
    try:
        yield spinner
    finally:
        spinner.close()
