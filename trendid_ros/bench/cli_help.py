"""Start-up of the command line: ``trendid --help`` and every ``trendid COMMAND --help``.

Each is a fresh process of the ``trendid`` console script (the one beside this interpreter;
``python -m trendid_ros.cli.main`` where none is installed), run ``help_reps`` times in turn
after one untimed round (the disk cache warm); wall time from start to exit, and the CPU time
of the child (``RUSAGE_CHILDREN``). ``help_s``: the slowest command's median wall time (target
<= 0.5 s: the parser loads no torch, numpy, rclpy or evaluation, `cli/options.py`).
"""

from __future__ import annotations

import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from trendid_ros.bench.config import BenchConfig
from trendid_ros.bench.errors import BenchError


def trendid_command() -> list[str]:
    """The ``trendid`` console script of this interpreter's environment."""
    script = Path(sys.executable).parent / 'trendid'
    return [str(script)] if script.exists() else [sys.executable, '-m', 'trendid_ros.cli.main']


def _one(argv: list[str]) -> tuple[float, float]:
    """(wall s, child CPU s) of one run of ``argv``; BenchError unless it exits 0."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(argv, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise BenchError(f'{" ".join(argv)} exited with {done.returncode}: {done.stderr[-500:]}')
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def bench_cli_help(cfg: BenchConfig, subcommands: Sequence[str]) -> dict[str, Any]:
    """``help_s`` (the slowest median), ``help_cpu_s`` (its CPU) and each command's figures.

    ``subcommands``: the names to time beside ``trendid --help`` (`cli.main.SUBCOMMANDS`).
    """
    base = trendid_command()
    commands = {'': [*base, '--help'], **{n: [*base, n, '--help'] for n in subcommands}}
    for argv in commands.values():  # untimed: warm the disk cache
        _one(argv)
    runs: dict[str, list[tuple[float, float]]] = {name: [] for name in commands}
    for _ in range(cfg.help_reps):
        for name, argv in commands.items():
            runs[name].append(_one(argv))
    per = {
        name or 'trendid': {
            'wall_s': statistics.median(w for w, _ in r),
            'cpu_s': statistics.median(c for _, c in r),
        }
        for name, r in runs.items()
    }
    slowest = max(per, key=lambda n: per[n]['wall_s'])
    return {
        'help_s': per[slowest]['wall_s'],
        'help_cpu_s': per[slowest]['cpu_s'],
        'slowest': slowest,
        'reps': cfg.help_reps,
        'commands': per,
    }
