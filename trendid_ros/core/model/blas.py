"""Single-threaded BLAS around the tiny linear algebra of Trend estimation.

numpy's bundled OpenBLAS splits any matrix product with m n k > 262144 (e.g. 92 x 90 x 92)
across threads; on a busy 2-core machine each hand-off costs milliseconds instead of the
~0.1 ms the product takes on one thread. `single_threaded()` finds the loaded OpenBLAS (as
threadpoolctl does, via /proc/self/maps) and sets it to one thread while at least one caller is
inside, then restores the previous count. Where no OpenBLAS is found it does nothing.
"""

from __future__ import annotations

import ctypes
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

_NAMES = (
    ('scipy_openblas_get_num_threads64_', 'scipy_openblas_set_num_threads64_'),
    ('openblas_get_num_threads64_', 'openblas_set_num_threads64_'),
    ('openblas_get_num_threads', 'openblas_set_num_threads'),
)


def _find() -> tuple[Callable[[], int], Callable[[int], None]] | None:
    """(get, set) of the loaded OpenBLAS thread count, or None."""
    import numpy  # noqa: F401  (loads numpy's OpenBLAS)

    maps = Path('/proc/self/maps')
    if not maps.exists():
        return None
    paths = sorted({ln.split()[-1] for ln in maps.read_text().splitlines() if 'openblas' in ln})
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for get_name, set_name in _NAMES:
            if hasattr(lib, get_name) and hasattr(lib, set_name):
                get_fn, set_fn = getattr(lib, get_name), getattr(lib, set_name)
                get_fn.restype = ctypes.c_int
                set_fn.argtypes = [ctypes.c_int]
                return get_fn, set_fn
    return None


_LOCK = threading.Lock()
_STATE: dict[str, int] = {'depth': 0, 'saved': 0}
_API = _find()


@contextmanager
def single_threaded() -> Iterator[None]:
    """Run the body with OpenBLAS on one thread (re-entrant and thread-safe)."""
    if _API is None:
        yield
        return
    get_fn, set_fn = _API
    with _LOCK:
        if _STATE['depth'] == 0:
            _STATE['saved'] = get_fn()
            set_fn(1)
        _STATE['depth'] += 1
    try:
        yield
    finally:
        with _LOCK:
            _STATE['depth'] -= 1
            if _STATE['depth'] == 0:
                set_fn(_STATE['saved'])
