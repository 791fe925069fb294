"""The evaluation report: JSON with plain floats, a progress table, machine information.

The report's keys follow the interface contract (``methods.<name>.{mae_g, nll, coverage90}``,
``forgetting.*``, ``closed_loop.<policy>.success_rate``, ``splits``, ``shots``); non-finite
numbers are written as ``null`` so the file stays strict JSON.
"""

from __future__ import annotations

import json
import math
import os
import platform
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TextIO

import numpy as np
import torch

from trendid_ros.core.machine import cpu_model, load_average
from trendid_ros.core.metrics import mean_std

JsonValue = object
"""A value of the report tree: dict, list, str, bool, None or a number."""


class ReportError(OSError):
    """The report (or a figure) cannot be written where asked."""


def plain(value: JsonValue) -> JsonValue:
    """A copy of a report tree with numpy scalars/arrays as Python floats; nan/inf -> None."""
    if isinstance(value, Mapping):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return [plain(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return f if math.isfinite(f) else None
    if value is None or isinstance(value, str):
        return value
    raise TypeError(f'report value of type {type(value).__name__} is not JSON: {value!r}')


def ensure_writable(path: Path) -> None:
    """Fail early (ReportError) if a report cannot be written at ``path``."""
    probe = path.with_name(path.name + '.probe')
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        probe.write_text('')
        probe.unlink()
    except OSError as e:
        raise ReportError(f'cannot write the evaluation report {path}: {e.strerror}') from e


def write_report(path: Path, report: Mapping[str, JsonValue]) -> None:
    """Write the report as indented strict JSON (atomically: temp file then rename)."""
    text = json.dumps(plain(report), indent=2, allow_nan=False) + '\n'
    tmp = path.with_name(path.name + '.tmp')
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(text)
        tmp.replace(path)
    except OSError as e:
        raise ReportError(f'cannot write the evaluation report {path}: {e.strerror}') from e


def machine_info() -> dict[str, JsonValue]:
    """Cores, CPU model, load average, torch version and threads, Python and platform."""
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        usable = os.cpu_count() or 1
    return {
        'cores': usable,
        'cpu_count': os.cpu_count() or 1,
        'torch_version': torch.__version__,
        'torch_threads': torch.get_num_threads(),
        'python': sys.version.split()[0],
        'platform': platform.platform(),
        'processor': platform.machine(),
        'cpu_model': cpu_model(),
        'load_average_1min': load_average(),
    }


def summary(values: Sequence[float]) -> dict[str, float]:
    """``{mean, std}`` of per-split values (population std)."""
    m, s = mean_std(list(values))
    return {'mean': m, 'std': s}


def format_pm(values: Sequence[float], digits: int = 3) -> str:
    """``mean +- std`` of per-split values, fixed width (exponent form from 1e4)."""
    m, s = mean_std(list(values))
    kind = 'e' if max(abs(m), s) >= 1e4 else 'f'
    return f'{m:8.{digits}{kind}} +- {s:<7.{digits}{kind}}'


NAME_WIDTH = 20
"""Width of a table's row-name column."""


class Table:
    """A fixed-width table printed row by row as results arrive."""

    def __init__(self, title: str, columns: Sequence[str], out: TextIO, width: int = 20) -> None:
        self._out = out
        self._width = width
        self._columns = list(columns)
        print(f'\n{title}', file=out)
        header = f'{"":{NAME_WIDTH}s}' + ''.join(f'{c:>{width}s}' for c in self._columns)
        print(header, file=out)
        print('-' * len(header), file=out, flush=True)

    def row(self, name: str, cells: Sequence[str]) -> None:
        """Print one row (cells in column order)."""
        if len(cells) != len(self._columns):
            raise ValueError(f'row {name}: {len(cells)} cells for {len(self._columns)} columns')
        cols = ''.join(f'{c:>{self._width}s}' for c in cells)
        print(f'{name:{NAME_WIDTH}s}{cols}', file=self._out)
        self._out.flush()


def goal(value: float, met: bool, **bounds: JsonValue) -> dict[str, JsonValue]:
    """An acceptance target of a report: the value measured, its bounds, whether it is met."""
    return {'value': value, **bounds, 'met': met}


def print_targets(
    targets: Mapping[str, Mapping[str, JsonValue]], out: TextIO, title: str, width: int = 36
) -> None:
    """One line per acceptance target: measured value, goal, met or missed."""
    print(f'\n{title}', file=out)
    for name, t in targets.items():
        bounds = ' '.join(f'{k} {v}' for k, v in t.items() if k not in ('value', 'met'))
        print(
            f'  {name:{width}s} {t["value"]:8.3f}  ({bounds}): {"met" if t["met"] else "MISSED"}',
            file=out,
        )
    out.flush()


@contextmanager
def timed(seconds: dict[str, float], phase: str) -> Iterator[None]:
    """Add the block's wall time to ``seconds[phase]``, s."""
    t0 = time.perf_counter()
    yield
    seconds[phase] = seconds.get(phase, 0.0) + time.perf_counter() - t0


def seconds_line(seconds: Mapping[str, float]) -> str:
    """``phase 1.2  phase 3.4``: a progress line's wall times."""
    return '  '.join(f'{k} {v:.1f}' for k, v in seconds.items())
