"""Repeated timing and its percentiles.

Each call is timed alone after ``warmup`` untimed calls and a garbage collection (one per
block of calls: a full collection of a process holding torch and MuJoCo costs ~0.3 s): wall time
(``time.perf_counter_ns``, the figure) and the calling thread's CPU time
(``time.thread_time_ns``: what the call cost without the waits for a busy CPU, to read a
figure from a loaded machine by). Percentiles are numpy's linear-interpolation ones.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch

MsArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Timing:
    """Milliseconds of repeated calls."""

    ms: MsArray
    """(n,) wall time of each timed call, ms."""
    cpu_ms: MsArray | None = None
    """(n,) CPU time of the calling thread in each call, ms (None: not recorded)."""

    @property
    def p50(self) -> float:
        """Median, ms."""
        return float(np.percentile(self.ms, 50))

    @property
    def p99(self) -> float:
        """99th percentile, ms."""
        return float(np.percentile(self.ms, 99))

    def cpu(self, q: float) -> float:
        """Percentile q of the thread CPU time, ms (NaN when not recorded)."""
        return float(np.percentile(self.cpu_ms, q)) if self.cpu_ms is not None else float('nan')

    @property
    def n(self) -> int:
        """Number of timed calls."""
        return len(self.ms)


def time_calls(
    fn: Callable[[int], object], reps: int, warmup: int = 0, collect: bool = True
) -> Timing:
    """Time ``fn(i)`` for i = 0..reps-1 after ``warmup`` untimed calls fn(0..warmup-1).

    ``collect``: a garbage collection before the timed calls (False: the caller made one).
    """
    for i in range(warmup):
        fn(i)
    if collect:
        gc.collect()
    wall, cpu = np.empty(reps), np.empty(reps)
    for i in range(reps):
        t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
        fn(i)
        cpu[i] = (time.thread_time_ns() - c0) / 1e6
        wall[i] = (time.perf_counter_ns() - t0) / 1e6
    return Timing(wall, cpu)


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the block with ``torch.set_num_threads(n)``, then restore the previous count."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def interleaved(
    calls: dict[str, tuple[Callable[[int], object], int]], rounds: int, warmup: int = 0
) -> dict[str, Timing]:
    """Time several ``fn(i)`` (name -> (fn, reps)) in ``rounds`` alternating blocks.

    Each fn gets ``warmup`` untimed calls, then round r times calls
    ``r * reps // rounds .. (r + 1) * reps // rounds - 1`` of each fn in turn, so a change of
    the machine's load during the run falls on all of them alike (their ratios stay fair). One
    garbage collection starts each round.
    """
    for fn, _ in calls.values():
        for i in range(warmup):
            fn(i)
    parts: dict[str, list[Timing]] = {name: [] for name in calls}
    for r in range(rounds):
        gc.collect()
        for name, (fn, reps) in calls.items():
            lo, hi = r * reps // rounds, (r + 1) * reps // rounds
            if hi > lo:
                parts[name].append(time_calls(_shifted(fn, lo), hi - lo, collect=False))
    return {
        name: Timing(
            np.concatenate([t.ms for t in ts]),
            np.concatenate([t.cpu_ms for t in ts if t.cpu_ms is not None]),
        )
        for name, ts in parts.items()
    }


def _shifted(fn: Callable[[int], object], lo: int) -> Callable[[int], object]:
    """The call fn(lo + i) for i."""
    return lambda i: fn(lo + i)
