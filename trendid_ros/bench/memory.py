"""Resident memory of a process, from ``/proc/PID/status`` (Linux)."""

from __future__ import annotations

from pathlib import Path

from trendid_ros.bench.errors import BenchError


def status_mb(pid: int, key: str = 'VmRSS') -> float:
    """A ``kB`` field of /proc/PID/status in MB (2^20 bytes): VmRSS now, VmHWM its peak."""
    path = Path(f'/proc/{pid}/status')
    try:
        text = path.read_text()
    except OSError as e:
        raise BenchError(f'{path}: cannot read ({e}); is process {pid} running?') from e
    for line in text.splitlines():
        if line.startswith(f'{key}:'):
            value, unit = line.split(':', 1)[1].split()
            if unit != 'kB':
                break
            return int(value) / 1024.0
    raise BenchError(f'{path}: no {key} in kB')
