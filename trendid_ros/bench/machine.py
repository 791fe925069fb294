"""The machine a benchmark ran on: cores, CPU model, torch version and threads, load."""

from __future__ import annotations

import os
import platform
from typing import Any

import torch

from trendid_ros.core.machine import cpu_model, load_average


def machine_facts() -> dict[str, Any]:
    """Cores, usable cores, CPU model, torch version and default threads, Python, OS, load."""
    usable = len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else os.cpu_count()
    return {
        'cores': float(os.cpu_count() or 0),
        'usable_cores': float(usable or 0),
        'cpu_model': cpu_model(),
        'torch_version': torch.__version__,
        'threads': float(torch.get_num_threads()),
        'interop_threads': float(torch.get_num_interop_threads()),
        'python': platform.python_version(),
        'platform': platform.platform(),
        'load_average_start': load_average(),
    }
