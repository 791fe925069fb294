"""kill -9 and restart with state_dir: the Trend state resumes from the journal; SIGTERM."""

from __future__ import annotations

import signal
from pathlib import Path

import numpy as np
import pytest
from node_harness import BAGS, WAIT_S, cell_client, start_node, wait_until

from trendid_ros.nodes.bag_replayer import ReplayConfig, run_replay
from trendid_ros.nodes.journal import Journal

pytestmark = [pytest.mark.ros, pytest.mark.slow]

BAG = BAGS / 'f3_chili_2026-03-03'


def test_kill_9_then_restart_resumes_the_same_trend_state(tmp_path: Path) -> None:
    state = {'state_dir': str(tmp_path / 'state')}
    with start_node(tmp_path, state) as node, cell_client() as c:
        c.wait_ready()
        prior = c.trends[-1].copy()
        report = run_replay([BAG], ReplayConfig(rate=0.0))
        assert report.labelled_grasps_seen == 45
        wait_until(lambda: c.counter('trend_updates') == 45, WAIT_S, 'all updates')
        with cell_client() as late:  # transient local: a late joiner gets the newest state
            late.wait_ready()
            before = late.trends[-1].copy()
        c.leave()  # before the kill (CellClient.leave says why)
        node.popen.send_signal(signal.SIGKILL)
        assert node.wait(10.0) == -signal.SIGKILL
    assert not np.allclose(before, prior)
    assert Journal(tmp_path / 'state').report.grasps == 45

    with start_node(tmp_path, state) as node, cell_client() as c:
        c.wait_ready()  # trend/state is transient local: the resumed state arrives at once
        resumed = c.trends[-1]
        np.testing.assert_allclose(resumed, before, rtol=0, atol=1e-9)
        wait_until(lambda: c.counter('labelled_grasps_resumed') == 45, WAIT_S, 'diagnostics')
        assert c.counter('labelled_grasps_in_window') == 45
        r = c.reset()
        assert r.success and 'journal kept' in r.message
        wait_until(lambda: len(c.trends) >= 2, WAIT_S, 'the reset state')
        np.testing.assert_allclose(c.trends[-1], prior, atol=1e-12)
        node.popen.send_signal(signal.SIGTERM)  # clean stop: exit 0, journal intact
        assert node.wait(10.0) == 0, node.log_text()

    j = Journal(tmp_path / 'state')
    assert (j.report.grasps, j.report.resets, j.report.torn_bytes) == (45, 1, 0)
    assert j.since_reset == []
    with start_node(tmp_path, state) as node, cell_client() as c:
        c.wait_ready()
        np.testing.assert_allclose(c.trends[-1], prior, atol=1e-12)  # after the reset
        wait_until(lambda: c.counter('labelled_grasps_resumed') == 0, WAIT_S, 'diagnostics')
        assert node.stop() == 0
