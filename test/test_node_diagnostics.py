"""``/diagnostics`` as ROS tools read it: levels, hardware_id and stamps, on the DDS topic.

The node runs in the test process (test/node_in_process.py), but under RLIMIT_FSIZE: a
process of its own, so that the limit is its alone.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from pathlib import Path

import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from node_harness import (
    BIN,
    REPO,
    WAIT_S,
    CellClient,
    cell_client,
    log_on_failure,
    node_in_process,
    sim_images,
    tiny_model,
    wait_until,
)
from rcl_interfaces.srv import GetParameters
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from trendid_ros.nodes import process, topics
from trendid_ros.nodes.diagnostics import STALL_S, NodeStats, status_array, status_of

pytestmark = [pytest.mark.ros]

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


class Statuses:
    """Every status of the node on ``/diagnostics``, with its header stamp (seconds)."""

    def __init__(self, client: CellClient) -> None:
        self._lock = threading.Lock()
        self.seen: list[tuple[float, DiagnosticStatus]] = []
        client.create_subscription(
            DiagnosticArray, topics.DIAGNOSTICS, self._on, topics.DIAGNOSTICS_QOS
        )

    def _on(self, msg: DiagnosticArray) -> None:
        s = status_of(msg, topics.NODE_NAME)
        if s is not None:
            with self._lock:
                self.seen.append((msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec, s))

    def wait(self, level: bytes, after: int = 0, timeout_s: float = WAIT_S) -> DiagnosticStatus:
        """The first status at ``level`` among those from index ``after`` on."""
        found: list[DiagnosticStatus] = []

        def seen() -> bool:
            with self._lock:
                found[:] = [s for _, s in self.seen[after:] if s.level == level]
            return bool(found)

        wait_until(seen, timeout_s, f'a /diagnostics status at level {level!r}')
        return found[0]

    def count(self) -> int:
        with self._lock:
            return len(self.seen)


def _stats(**kw: object) -> NodeStats:
    s = NodeStats(model='m.pt', decisions=3, labelled_total=2)
    for k, v in kw.items():
        setattr(s, k, v)
    return s


def test_levels_follow_the_last_period() -> None:
    def level(stats: NodeStats, recent: dict[str, int]) -> bytes:
        total = {k: v + 5 for k, v in recent.items()}
        (s,) = status_array('n', '/cell/n', stats, total, recent, Time()).status
        assert s.hardware_id == '/cell/n'
        return s.level

    assert level(_stats(), {}) == OK
    assert level(_stats(), {'weight_no_pending_decision': 2}) == WARN
    assert level(_stats(), {'trend_update_rolled_back': 1}) == WARN
    assert level(_stats(pending=lambda: 11), {}) == WARN
    assert level(_stats(), {'internal_error': 1}) == ERROR
    assert level(_stats(journal_failing=True), {}) == ERROR
    assert level(_stats(library_failing=True), {'library_write_failed': 1}) == ERROR
    assert level(_stats(library_problem='lot library lots.json unusable'), {}) == WARN
    assert level(_stats(stalled_s=STALL_S, pending=lambda: 1), {'image_size': 1}) == ERROR
    assert level(_stats(stalled_s=STALL_S - 0.5, pending=lambda: 1), {}) == OK


@pytest.mark.slow
def test_warn_while_inputs_are_rejected_then_ok_and_hardware_id_is_the_node(
    tmp_path: Path,
) -> None:
    with (
        node_in_process(tmp_path, {'diagnostics_period_s': 0.2}) as node,
        cell_client(beside=node) as c,
        log_on_failure(node),
    ):
        statuses = Statuses(c)
        c.wait_ready()
        s = statuses.wait(OK)
        assert s.hardware_id == f'/{topics.NODE_NAME}'
        values = {kv.key: kv.value for kv in s.values}
        assert values['model'] == str(tiny_model())
        n = statuses.count()
        c.pub_weight.publish(Float64(data=5.0))  # no decision to pair it with
        s = statuses.wait(WARN, n)
        assert 'rejected in the last period: weight_no_pending_decision x1' in s.message
        statuses.wait(OK, statuses.count())  # a period without rejections


@pytest.mark.slow
def test_stamps_and_update_time_come_from_the_node_clock(tmp_path: Path) -> None:
    images, times = sim_images(2)
    with (
        node_in_process(tmp_path, {'use_sim_time': True, 'diagnostics_period_s': 0.2}) as node,
        cell_client(beside=node) as c,
        log_on_failure(node),
    ):
        statuses = Statuses(c)
        clock = c.create_publisher(Clock, '/clock', 10)
        stop = threading.Event()

        def tick() -> None:  # sim time 1000 s on, at the wall rate
            t0 = time.monotonic()
            while not stop.is_set():
                t = 1000.0 + time.monotonic() - t0
                clock.publish(Clock(clock=Time(sec=int(t), nanosec=int(t % 1 * 1e9))))
                stop.wait(0.02)

        ticker = threading.Thread(target=tick, daemon=True)
        ticker.start()
        try:
            c.wait_ready()
            statuses.wait(OK)
            c.decide(c.image(images[0], times[0]))
            c.weigh(6.0)
            wait_until(lambda: c.counter('trend_updates') >= 1, WAIT_S, 'a Trend update')
            n = statuses.count()
            wait_until(lambda: statuses.count() > n, WAIT_S, 'a later status')
        finally:
            stop.set()
            ticker.join(2.0)
        stamp = statuses.seen[-1][0]
        assert 1000.0 <= stamp < 1000.0 + 3600.0, stamp  # sim time, not wall time (~1.7e9)
        update_t = float(c.diag['last_update_time'])
        assert 1000.0 <= update_t <= stamp, (update_t, stamp)


@pytest.mark.slow
def test_error_while_the_journal_cannot_be_written(tmp_path: Path) -> None:
    """The node under RLIMIT_FSIZE: the journal's appends start failing with EFBIG."""
    limit = 40_000  # bytes: the log stays below it; the journal passes it after a few grasps
    wrapper = (
        'import os, resource, sys; '
        f'resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, {limit})); '
        'os.execv(sys.argv[1], sys.argv[1:])'
    )
    params = {'model_path': str(tiny_model()), 'state_dir': str(tmp_path / 'state')}
    params['diagnostics_period_s'] = 0.2
    cmd = [sys.executable, '-c', wrapper, str(BIN / 'grasp_weight_node')]
    cmd += process.ros_args(params)
    images, times = sim_images(40)
    with (
        process.RosProcess(cmd, tmp_path / 'node.log', dict(os.environ)) as node,
        cell_client() as c,
        log_on_failure(node),
    ):
        statuses = Statuses(c)
        c.wait_ready()
        statuses.wait(OK)
        for i in range(len(images)):
            c.decide(c.image(images[i], times[i]))
            c.weigh(6.0)
            wait_until(lambda i=i: c.counter('labelled_grasps_total') > i, WAIT_S, 'the grasp')
            if c.counter('rejected.journal_write_failed') > 0:
                break
        else:
            pytest.fail(f'{len(images)} grasps journaled under a {limit} B file size limit')
        assert i >= 1, 'the first grasp already failed: the limit is too low to test'
        s = statuses.wait(ERROR)
        assert 'journal write failing' in s.message
        rows, _ = c.decide(c.image(images[0], times[-1] + 10.0))  # the cell goes on
        assert rows.shape == (64, 3)
        assert node.poll() is None


@pytest.mark.slow
def test_a_namespaced_node_reads_the_params_file_and_names_itself(tmp_path: Path) -> None:
    text = (REPO / 'config' / 'params.yaml').read_text()
    assert '    tolerance_g: 0.75\n' in text
    params_file = tmp_path / 'params.yaml'
    params_file.write_text(text.replace('    tolerance_g: 0.75\n', '    tolerance_g: 0.5\n'))
    extra = ['--params-file', str(params_file), '-r', '__ns:=/cell1']
    with (
        node_in_process(tmp_path, {}, extra) as node,
        cell_client(beside=node) as c,
        log_on_failure(node),
    ):
        statuses = Statuses(c)
        s = statuses.wait(OK)
        assert s.hardware_id == f'/cell1/{topics.NODE_NAME}'
        get = c.create_client(GetParameters, f'/cell1/{topics.NODE_NAME}/get_parameters')
        (value,) = c._call(get, GetParameters.Request(names=['tolerance_g'])).values
        assert value.double_value == 0.5
