"""Test harness: every test process keeps DDS on loopback with a domain id of its own."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest
from quick_runs import QuickRuns, readme_commands

from trendid_ros import rosenv

# Set before any test imports rclpy or starts a process; children inherit it. Under
# pytest-xdist each worker is a process of its own and claims a domain id of its own here.
rosenv.isolate()


HELD_DOMAINS = 3
"""Domain ids a worker keeps claimed after their modules ended (`own_domain`)."""
_ended: list[int] = []


@pytest.fixture(scope='module', autouse=True)
def own_domain() -> Iterator[int]:
    """A domain id of its own for each test module (autouse: before the module's fixtures).

    What a module starts (nodes in and out of the test process, clients, children) joins the
    module's domain: a process an earlier module left behind on its worker (a node still
    shutting down, a killed peer's traffic) cannot reach it. The ids of the last `HELD_DOMAINS`
    ended modules stay claimed, so the next modules on either worker take other ids.
    """
    base = os.environ['ROS_DOMAIN_ID']
    domain = rosenv.claim_domain_id()
    rosenv.isolate(domain_id=domain)
    yield domain
    rosenv.isolate(domain_id=int(base))
    _ended.append(domain)
    while len(_ended) > HELD_DOMAINS:
        rosenv.release_domain_id(_ended.pop(0))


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
