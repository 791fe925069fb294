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


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The modules holding a ``slow`` test first, each module's tests together and in order.

    pytest-xdist hands the workers the items in this order; long tests started last leave one
    worker running them while the other has nothing left (the suite's tail). Nothing else
    changes: every module still runs as a whole (module fixtures are set up once), in file
    order within each of the two parts.
    """
    slow = {item.module for item in items if item.get_closest_marker('slow') is not None}
    items.sort(key=lambda item: item.module not in slow)  # stable: file order kept
