"""Test harness: every test process keeps DDS on loopback with a domain id of its own."""

from __future__ import annotations

import pytest
from quick_runs import QuickRuns, readme_commands

from trendid_ros import rosenv

# Set before any test imports rclpy or starts a process; children inherit it. Under
# pytest-xdist each worker is a process of its own and claims a domain id of its own here.
rosenv.isolate()


@pytest.fixture(scope='session')
def quick_runs(tmp_path_factory: pytest.TempPathFactory) -> QuickRuns:
    """The README's `trendid` lines, run once per session (test/quick_runs.py)."""
    return QuickRuns(tmp_path_factory.mktemp('readme'), readme_commands())
