# mypy: disable-error-code="no-untyped-call"
"""Several cells in one ``fleet_host`` process: its memory and one cell's decision latency.

A real ``fleet_host`` (`process.RosProcess`, DDS isolated) serving 1 cell, then
``fleet_cells``, then those from one MultiThreadedExecutor (``many_multi``); a driver in this
process runs every cell's grasp cycle at ``fleet_rate_hz`` for ``fleet_seconds`` from seeded
random phases. Figures and targets (``fleet.rss_ratio``, ``fleet.p99_ratio``):
docs/BENCHMARKS.md.
"""

from __future__ import annotations

import heapq
import math
import os
import random
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import Image
from std_msgs.msg import Float64

from trendid_ros.bench.config import BenchConfig
from trendid_ros.bench.data import image_messages
from trendid_ros.bench.errors import BenchError
from trendid_ros.bench.memory import status_mb
from trendid_ros.core.session import Session
from trendid_ros.nodes import process, ros_messages, topics
from trendid_ros.nodes.spinner import background_spinner

START_TIMEOUT_S = 120.0
"""Longest wait for every cell to answer its first image, s."""
WARMUP = 5
"""Answered images per cell before the drive (not timed)."""
DIAG_TIMEOUT_S = 20.0
"""Longest wait for a status of the measured cell after the drive, s."""


def cell_names(n: int) -> list[str]:
    """``cell1`` .. ``cellN``."""
    return [f'cell{i}' for i in range(1, n + 1)]


def host_command(
    model_path: Path, cells: list[str], executor: str = 'per_cell', extra: tuple[str, ...] = ()
) -> list[str]:
    """``python -m trendid_ros.nodes.fleet_host --ros-args ...`` for these cells."""
    cmd = [sys.executable, '-m', process.FLEET_HOST_MODULE]
    cmd += process.ros_args({'model_path': str(model_path), 'executor': executor})
    return [*cmd, '-p', f'cells:=[{",".join(cells)}]', *extra]


@dataclass
class _Cell:
    """One driven cell: its publishers, the pending image and the measured round trips."""

    name: str
    image: Any
    depth: Any
    weight: Any
    session: Session
    msgs: list[Image]
    sent: int = 0
    pending_t: float = math.nan
    pending_i: int = -1
    round_trips_ms: list[float] = field(default_factory=list)
    answered: threading.Event = field(default_factory=threading.Event)


class _Driver:
    """Runs every cell's grasp cycle at a fixed rate (module docstring)."""

    def __init__(self, node: Node, cells: list[str], sessions: list[Session]) -> None:
        self.node = node
        self.lock = threading.Lock()
        self.cells: dict[str, _Cell] = {}
        self.status: dict[str, dict[str, str]] = {}
        self.status_seen = threading.Condition(self.lock)
        for i, name in enumerate(cells):
            s = sessions[i % len(sessions)]
            c = _Cell(
                name,
                node.create_publisher(
                    Image, f'/{name}/{topics.IMAGE}', topics.PUBLISHER_IMAGE_QOS
                ),
                node.create_publisher(
                    Float64, f'/{name}/{topics.EXECUTED_DEPTH}', topics.EVENT_QOS
                ),
                node.create_publisher(Float64, f'/{name}/{topics.WEIGHT}', topics.EVENT_QOS),
                s,
                image_messages(s),
            )
            self.cells[name] = c
            node.create_subscription(
                Float64,
                f'/{name}/{topics.INSERTION_DEPTH}',
                self._depth_callback(c),
                topics.EVENT_LISTENER_QOS,
            )
        node.create_subscription(
            DiagnosticArray, topics.DIAGNOSTICS, self._on_diag, topics.DIAGNOSTICS_QOS
        )

    def send_image(self, c: _Cell) -> None:
        i = c.sent % len(c.msgs)
        msg = c.msgs[i]
        now = time.time()
        msg.header.stamp = ros_messages.s_to_stamp(now)
        with self.lock:
            c.pending_t, c.pending_i = time.perf_counter(), i
        c.sent += 1
        c.image.publish(msg)

    def _depth_callback(self, c: _Cell) -> Callable[[Float64], None]:
        return lambda _: self._on_depth(c)

    def _on_depth(self, c: _Cell) -> None:
        with self.lock:
            t, i = c.pending_t, c.pending_i
            c.pending_t = math.nan
        if math.isnan(t):
            return  # an answer to a repeated image
        c.round_trips_ms.append(1e3 * (time.perf_counter() - t))
        c.answered.set()
        c.depth.publish(Float64(data=float(c.session.depths_mm[i])))
        c.weight.publish(Float64(data=float(c.session.weights_g[i])))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        with self.lock:
            for s in msg.status:
                cell = s.hardware_id.strip('/').split('/')[0]
                if cell in self.cells:
                    self.status[cell] = {kv.key: kv.value for kv in s.values}
            self.status_seen.notify_all()

    def wait_status(self, cell: str, decisions: int, timeout_s: float) -> dict[str, str]:
        """The cell's newest status once it counts at least ``decisions`` decisions."""
        deadline = time.monotonic() + timeout_s
        with self.lock:
            while True:
                st = self.status.get(cell)
                if st is not None and int(st.get('decisions', '0')) >= decisions:
                    return st
                left = deadline - time.monotonic()
                if left <= 0:
                    raise BenchError(f'no status of {cell} with {decisions} decisions: {st}')
                self.status_seen.wait(left)


def _warm_up(driver: _Driver, host: process.RosProcess) -> None:
    """Send every cell images until each answered WARMUP (discovery, first-call costs)."""
    deadline = time.monotonic() + START_TIMEOUT_S
    for c in driver.cells.values():
        while len(c.round_trips_ms) < WARMUP:
            c.answered.clear()
            driver.send_image(c)
            if not c.answered.wait(0.5) and (
                host.poll() is not None or time.monotonic() > deadline
            ):
                raise BenchError(
                    f'cell {c.name} never answered; host exit {host.poll()}:\n'
                    f'{host.log_text()[-2000:]}'
                )
    for c in driver.cells.values():
        c.round_trips_ms.clear()


def _drive(driver: _Driver, rate_hz: float, seconds: float, seed: int) -> None:
    """Each cell's image every 1 / rate_hz s from a random phase, for ``seconds``."""
    period = 1.0 / rate_hz
    rng = random.Random(seed)
    t0 = time.monotonic()
    heap = [(t0 + rng.uniform(0.0, period), name) for name in driver.cells]
    heapq.heapify(heap)
    end = t0 + seconds
    while heap:
        due, name = heapq.heappop(heap)
        if due >= end:
            continue
        wait = due - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        driver.send_image(driver.cells[name])
        heapq.heappush(heap, (due + period, name))


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (/proc/PID/stat)."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def run_fleet(
    model_path: Path,
    cells: list[str],
    sessions: list[Session],
    cfg: BenchConfig,
    log_dir: Path,
    executor: str = 'per_cell',
    extra: tuple[str, ...] = (),
) -> dict[str, float]:
    """One host with ``cells`` driven at ``cfg.fleet_rate_hz`` (module docstring)."""
    env = process.child_env()
    log = log_dir / f'fleet_host_{len(cells)}_{executor}.log'
    with (
        process.RosProcess(host_command(model_path, cells, executor, extra), log, env=env) as host,
        background_spinner() as spinner,
    ):
        node = Node('fleet_bench_driver', context=spinner.context)
        spinner.add(node)
        driver = _Driver(node, cells, sessions)
        spinner.start()
        _warm_up(driver, host)
        first = cells[0]
        before = int(driver.wait_status(first, 1, DIAG_TIMEOUT_S).get('decisions', '0'))
        cpu0, t0 = _cpu_s(host.pid), time.monotonic()
        _drive(driver, cfg.fleet_rate_hz, cfg.fleet_seconds, cfg.test_seed)
        cores = (_cpu_s(host.pid) - cpu0) / (time.monotonic() - t0)
        time.sleep(1.0 / cfg.fleet_rate_hz)  # the last answers
        answered_first = len(driver.cells[first].round_trips_ms)
        st = driver.wait_status(first, before + answered_first, DIAG_TIMEOUT_S)
        if host.poll() is not None:
            raise BenchError(f'fleet_host exited with {host.poll()}:\n{host.log_text()[-2000:]}')
        rss, peak = status_mb(host.pid), status_mb(host.pid, 'VmHWM')
        trips = [np.asarray(driver.cells[c].round_trips_ms) for c in cells]
        p99s = [float(driver.status[c]['decision_ms_p99']) for c in cells if c in driver.status]
    pooled = np.concatenate(trips)
    return {
        'cells': float(len(cells)),
        'rss_mb': rss,
        'peak_rss_mb': peak,
        'p50_ms': float(np.percentile(trips[0], 50)),
        'p99_ms': float(np.percentile(trips[0], 99)),
        'answered': float(len(trips[0])),
        'node_p50_ms': float(st['decision_ms_p50']),
        'node_p99_ms': float(st['decision_ms_p99']),
        'node_p99_median_ms': float(np.median(p99s)),
        'pooled_p99_ms': float(np.percentile(pooled, 99)),
        'pooled_answered': float(len(pooled)),
        'host_cores': cores,
        'lot_changes': float(
            int(st.get('lot_changes_detected', '0')) + int(st.get('lot_changes_announced', '0'))
        ),
        'library_lots': float(int(st.get('lot_library_lots', '0'))),
    }


def bench_fleet(
    model_path: Path, sessions: list[Session], cfg: BenchConfig, log_dir: Path
) -> dict[str, Any]:
    """``fleet.{rss_ratio, p99_ratio, one, many}`` (module docstring)."""
    one = run_fleet(model_path, cell_names(1), sessions, cfg, log_dir)
    many = run_fleet(model_path, cell_names(cfg.fleet_cells), sessions, cfg, log_dir)
    multi = run_fleet(model_path, cell_names(cfg.fleet_cells), sessions, cfg, log_dir, 'multi')
    return {
        'cells': float(cfg.fleet_cells),
        'rate_hz': cfg.fleet_rate_hz,
        'seconds': cfg.fleet_seconds,
        'rss_ratio': many['rss_mb'] / one['rss_mb'],
        'p99_ratio': many['p99_ms'] / one['p99_ms'],
        'node_p99_ratio': many['node_p99_ms'] / one['node_p99_ms'],
        'multi_p99_ratio': multi['p99_ms'] / one['p99_ms'],
        'one': one,
        'many': many,
        'many_multi': multi,
    }
