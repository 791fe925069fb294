"""The demos' child processes: waiting on an event while they run, and a ``sim_cell`` run.

Shared by `trendid demo` (`loop.py`) and `trendid demo --cells N` (`fleet.py`). Children
are `process.RosProcess` es with the parent's DDS isolation (`process.child_env`), started
from the main thread (their parent-death signal follows it).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Self

from trendid_ros.core.sim import SimConfig
from trendid_ros.demo.config import DemoError, Environment
from trendid_ros.nodes import process
from trendid_ros.nodes.spinner import BackgroundSpinner


class ChildOwner:
    """Owns the listeners of this process (``_spin``) and the children it starts.

    A context manager: entering runs the subclass's ``_start``; leaving (also when ``_start``
    failed) stops listening, then every child, the last started first.
    """

    def __init__(self) -> None:
        self._env = process.child_env()  # isolates this process too, before rclpy starts
        self._children: list[process.RosProcess] = []
        self._spin: BackgroundSpinner | None = None

    def _start(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        try:
            self._start()
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        if self._spin is not None:
            self._spin.close()
        for child in reversed(self._children):
            child.stop()


def wait_for(
    ready: Callable[[], bool], timeout_s: float, watched: Sequence[process.RosProcess]
) -> bool:
    """Poll ``ready`` until true (True) or timeout (False); DemoError if a watched child exits."""
    deadline = time.monotonic() + timeout_s
    while not ready():
        for child in watched:
            if child.poll() is not None:
                raise DemoError(
                    f'{child.log_path.stem} exited with code {child.poll()}:\n'
                    f'{child.log_text()[-2000:]}'
                )
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def start_sim_cell(
    env: Environment,
    sim: SimConfig,
    grasps: int,
    period_s: float,
    namespace: str,
    log_path: Path,
    child_env: Mapping[str, str],
    min_subscribers: int = 2,
) -> process.RosProcess:
    """A ``sim_cell`` of ``env`` in ``namespace`` for ``grasps`` grasps.

    ``min_subscribers``: listeners on its weight before it starts (the node and a monitor).
    """
    return process.RosProcess.module(
        process.SIM_CELL_MODULE,
        {
            'factory': env.factory,
            'material': env.material,
            'seed': env.seed,
            'start_s': env.start_s,
            'condition': env.condition,
            'grasps': grasps,
            'period_s': float(period_s),
            'image_px': sim.image_px,
            'min_subscribers': min_subscribers,
        },
        log_path,
        remaps={'__ns': namespace},
        env=child_env,
    )


def finish_sim_cells(
    cells: Sequence[process.RosProcess], limit_s: float, watched: Sequence[process.RosProcess]
) -> None:
    """Wait for every cell to exit 0 within ``limit_s`` (DemoError if not, or a watched exits)."""
    if not wait_for(lambda: all(c.poll() is not None for c in cells), limit_s, watched):
        late = [c.log_path for c in cells if c.poll() is None]
        raise DemoError(f'sim_cell did not finish within {limit_s:g} s (log: {late[0]})')
    for cell in cells:
        code = cell.stop()
        if code != 0:
            raise DemoError(f'sim_cell exited with code {code}:\n{cell.log_text()[-2000:]}')
