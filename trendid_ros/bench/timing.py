"""Repeated wall-clock timing and its percentiles.

Each call is timed alone with ``time.perf_counter_ns`` after ``warmup`` untimed calls and a
garbage collection; the percentiles are numpy's linear-interpolation ones.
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

    @property
    def p50(self) -> float:
        """Median, ms."""
        return float(np.percentile(self.ms, 50))

    @property
    def p99(self) -> float:
        """99th percentile, ms."""
        return float(np.percentile(self.ms, 99))

    @property
    def n(self) -> int:
        """Number of timed calls."""
        return len(self.ms)


def time_calls(fn: Callable[[int], object], reps: int, warmup: int = 0) -> Timing:
    """Time ``fn(i)`` for i = 0..reps-1 after ``warmup`` untimed calls fn(0..warmup-1)."""
    for i in range(warmup):
        fn(i)
    gc.collect()
    out = np.empty(reps)
    for i in range(reps):
        t0 = time.perf_counter_ns()
        fn(i)
        out[i] = (time.perf_counter_ns() - t0) / 1e6
    return Timing(out)


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the block with ``torch.set_num_threads(n)``, then restore the previous count."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)
