"""The cell's side of one life of test/test_reliability_kill.py, in a process of its own.

Usage: ``kill_client.py LIFE_JSON REPORT_JSON`` (the test writes LIFE_JSON and reads REPORT).

Why a process of its own: the test kills the node 20 times, and tearing down an rclpy client
right after its peer died by SIGKILL can crash inside rmw/Fast DDS (seen: a segfault in
``Node.destroy_node`` -> ``destroy_when_not_in_use`` in 1 of 3 CI runs). In a pytest worker
that crash takes the worker and the test with it; here it only ends this process, after its
report is on disk. The protocol that keeps this honest:

1. The life runs: wait until the node is ready (or dead), the Trend and ``labelled_grasps_resumed``
   it showed then, grasp cycles until the node dies (sending SIGKILL itself ``kill_after_ready_s``
   after ready, when asked) or the session ends, for the last life every Trend update.
2. The report is written atomically (``complete: true`` only when step 1 finished without an
   exception; otherwise ``error`` holds the traceback), then ``REPORTED`` is printed.
3. The client is torn down, then ``CLOSED`` is printed, and the process exits 0.

The test accepts a crash (SIGSEGV/SIGABRT) only after ``REPORTED`` with a complete report, and
counts it; anything else (no report, an incomplete one, another exit code) fails the test.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # test/: node_harness

import numpy as np
from node_harness import WAIT_S, CellClient, cell_client, wait_until

from trendid_ros.nodes import ros_messages

RESEND_IMAGE_S = 2.0
"""An image unanswered this long is sent again (until WAIT_S): a lost best-effort image, not
a failure. Every other wait is on its event, bounded by WAIT_S (generous for a loaded machine:
a node starting beside 20 runnable processes took over 30 s to log its first line)."""


def _alive(pid: int) -> bool:
    """The node (the test's child, not ours: it stays a zombie until the test reaps it)."""
    try:
        stat = Path(f'/proc/{pid}/stat').read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(')', 1)[1].split()[0] not in ('Z', 'X')


class Life:
    """One life's client side (module docstring)."""

    def __init__(self, spec: dict[str, Any]) -> None:
        self.pid: int = spec['pid']
        self.log = Path(spec['log'])
        data = np.load(spec['session'])
        self.images, self.depths = data['images_mm'], data['depths_mm']
        self.weights, self.times = data['weights_g'], data['times_s']
        self.next_i: int = spec['next_i']
        self.base: int = spec['base']
        self.rng = np.random.default_rng(spec['seed'])
        self.kill_after_ready_s: float | None = spec['kill_after_ready_s']
        self.last: bool = spec['last']
        self.report: dict[str, Any] = {'ready': False, 'published': [], 'acked': []}
        self.report |= {'in_flight': [], 'killed': False, 'complete': False}

    def _node_log(self) -> str:
        return self.log.read_text(errors='replace')[-4000:]

    def _wait(self, pred: Any, timeout_s: float = WAIT_S) -> bool:
        """True once pred holds; False if the node died first (a live node has ``timeout_s``)."""
        deadline = time.monotonic() + timeout_s
        while not pred():
            if not _alive(self.pid):
                return bool(pred())
            if time.monotonic() > deadline:
                raise AssertionError(
                    f'live node did not answer in {timeout_s} s:\n{self._node_log()}'
                )
            time.sleep(0.005)
        return True

    def _kill(self) -> None:
        os.kill(self.pid, signal.SIGKILL)
        self.report['killed'] = True

    def run(self, c: CellClient) -> None:
        r = self.report
        ready = self._wait(
            lambda: (
                c.pub_image.get_subscription_count() > 0
                and c.pub_weight.get_subscription_count() > 0
                and bool(c.trends)
                and bool(c.diag)
            ),
        )
        r['ready'] = ready
        timer: threading.Timer | None = None
        if ready:
            r['trend'] = c.trends[-1].ravel().tolist()
            r['resumed'] = c.counter('labelled_grasps_resumed')
            if self.kill_after_ready_s is not None:
                timer = threading.Timer(self.kill_after_ready_s, self._kill)
                timer.start()
            start = self.next_i
            self._cycles(c)
            if self.last:
                live = len(self.times) - start
                wait_until(lambda: len(c.trends) == 1 + live, WAIT_S, 'every Trend update')
                r['final_state'] = c.trends[-1].ravel().tolist()
        if timer is not None:
            timer.join()
        r['trends'] = len(c.trends)
        r['next_i'] = self.next_i

    def _cycles(self, c: CellClient) -> None:
        """Play grasps until the node dies or the session ends."""
        r = self.report
        sent_here = 0
        while self.next_i < len(self.times) and _alive(self.pid):
            i = self.next_i
            msg = c.image(self.images[i], float(self.times[i]))
            n = len(c.depths)
            deadline = time.monotonic() + WAIT_S
            while True:  # images are best effort: resend every RESEND_IMAGE_S if lost
                c.pub_image.publish(msg)
                try:
                    if not self._wait(lambda n=n: len(c.depths) > n, RESEND_IMAGE_S):
                        return
                    break
                except AssertionError:
                    if time.monotonic() > deadline:
                        raise AssertionError(
                            f'no decision for grasp {i} in {WAIT_S} s:\n{self._node_log()}'
                        ) from None
            self.next_i += 1
            time.sleep(self.rng.uniform(0, 0.02))
            c.execute(float(self.depths[i]), lambda: not _alive(self.pid))
            time.sleep(self.rng.uniform(0, 0.02))
            c.weigh(float(self.weights[i]))
            stamp = ros_messages.stamp_to_s(ros_messages.s_to_stamp(float(self.times[i])))
            r['published'].append([stamp, i])
            sent_here += 1
            want = self.base + sent_here
            if not self._wait(lambda w=want: c.counter('labelled_grasps_total') >= w):
                r['in_flight'].append(i)
                return
            r['acked'].append(i)


def _write(path: Path, report: dict[str, Any]) -> None:
    tmp = path.with_suffix('.tmp')
    tmp.write_text(json.dumps(report))
    tmp.replace(path)


def main() -> None:
    spec = json.loads(Path(sys.argv[1]).read_text())
    out = Path(sys.argv[2])
    life = Life(spec)
    with cell_client() as c:
        try:
            life.run(c)
            life.report['complete'] = True
        except Exception:
            life.report['error'] = traceback.format_exc()
        _write(out, life.report)
        print('REPORTED', flush=True)
    print('CLOSED', flush=True)


if __name__ == '__main__':
    main()
