"""kill -9 at random moments across a replayed session: no acknowledged grasp lost, none twice.

The test is the cell and its scale: it replays two shipped session bags (90 grasps) cycle by
cycle into a real ``grasp_weight_node`` with a ``state_dir``, and a timer thread sends SIGKILL
at a random moment: half of the lives are killed during start-up (import, model load,
journal refit, DDS discovery), the rest 50-1000 ms into the grasp cycles, whatever the node
is doing then (converting an image, journaling, fsyncing, updating the Trend, publishing).
Small random pauses between the steps of a cycle spread the kills over its phases. After
each kill the node is restarted on the same state_dir, and the cycles go on with the next
grasp of the session (a weight the dead node may have missed is not sent again).

Definitions:

- A grasp is *published* when the scale has published its weight.
- It is *acknowledged* when, after that, a ``/diagnostics`` message of the node shows
  ``labelled_grasps_total`` counting it. The node journals (write, flush, fsync) before it
  counts, so an acknowledged grasp is on disk. A grasp published but not acknowledged at the
  kill may or may not be in the journal; both are correct.

Checked at every restart, on a copy of the journal as the killed node left it: every
acknowledged grasp is there, every record is a published grasp with exactly its image,
executed depth, weight and stamp, in order, none twice; and the restarted node's
``trend/state`` equals a from-scratch Trend fit of the test's own on those records
(the node's ``LotTracker``: lot detection on, the seeded library; fed in journal order, as a
fresh process would; tolerance 1e-9, both sides use one torch thread and the same float32
features).

The cell's side of each life (the DDS client) runs in a process of its own,
test/peers/kill_client.py, which reports what it published, saw acknowledged and observed to
this test, and the test asserts on that. Tearing an rclpy client down right after its peer
died by SIGKILL can crash inside rmw/Fast DDS (a segfault in ``destroy_node``, 1 of 3 CI
runs); out of the pytest worker, such a crash is counted (and printed), never a failure, but
only when it comes after the client's complete report: a client that dies before it, reports
an error, or exits otherwise fails the test.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from node_harness import BAGS, SOAK, start_node, tiny_model

from trendid_ros.bagio.reader import read_session
from trendid_ros.core.lots import LotConfig, LotTracker, library_from_model
from trendid_ros.core.model import GraspModel, TrackerConfig
from trendid_ros.core.session import Grasp, Session
from trendid_ros.nodes import process, ros_messages
from trendid_ros.nodes.journal import JOURNAL_NAME, Journal

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.xdist_group(SOAK)]

KILLS = 20
"""Lives ended by SIGKILL (one more life runs to the end and stops cleanly)."""
STARTUP_EVERY = 2
"""Every other life is killed during start-up, 0.3-3.5 s after spawning."""
CLIENT_S = 600.0
"""A life's client ends long before this (it waits on events, each bounded by WAIT_S)."""


def _replayed_session() -> Session:
    """Two shipped bags back to back (their times follow each other): 90 grasps."""
    parts = [
        read_session(BAGS / n).session
        for n in ('f3_chili_2026-03-03', 'f3_green_onion_2026-03-05')
    ]
    return Session(
        'killed',
        np.concatenate([p.images_mm for p in parts]),
        np.concatenate([p.depths_mm for p in parts]),
        np.concatenate([p.weights_g for p in parts]),
        np.concatenate([p.times_s for p in parts]),
    )


def _tracker(model: GraspModel) -> LotTracker:
    """What the node runs with its default parameters."""
    return LotTracker(
        model, TrackerConfig(), LotConfig(), library_from_model(model), '/grasp_weight_predictor'
    )


def _wire_stamp(t_s: float) -> float:
    return ros_messages.stamp_to_s(ros_messages.s_to_stamp(t_s))


@dataclass
class Scale:
    """What the test (the cell's scale) published and had acknowledged."""

    session: Session
    published: dict[float, int] = field(default_factory=dict)
    """Image stamp -> session index of every grasp whose weight was published."""
    acked: set[int] = field(default_factory=set)
    """Session indices of acknowledged grasps."""
    next_i: int = 0
    """Next grasp of the session to play."""
    in_flight_at_kill: list[int] = field(default_factory=list)
    """Published but unacknowledged when the node died."""

    def check_journal(self, grasps: list[Grasp]) -> list[int]:
        """The module docstring's journal checks; the session indices of the records."""
        stamps = [g.t_s for g in grasps]
        assert len(stamps) == len(set(stamps)), 'a labelled grasp is in the journal twice'
        unknown = [t for t in stamps if t not in self.published]
        assert not unknown, f'the journal holds grasps never published: stamps {unknown}'
        idx = [self.published[t] for t in stamps]
        assert idx == sorted(idx), 'journal out of order'
        s = self.session
        for g, i in zip(grasps, idx, strict=True):
            sent = ros_messages.image_to_mm(ros_messages.mm_to_image(s.images_mm[i]))
            assert np.array_equal(g.image_mm, sent, equal_nan=True), f'image of grasp {i}'
            assert (g.depth_mm, g.weight_g) == (s.depths_mm[i], s.weights_g[i]), i
        lost = self.acked - set(idx)
        assert not lost, f'acknowledged grasps missing from the journal: {sorted(lost)}'
        return idx


def _journal_copy(state: Path, scratch: Path) -> tuple[list[Grasp], int, int]:
    """The journal as the dead node left it (read on a copy: the next node must cut any tear)."""
    scratch.mkdir()
    if (state / JOURNAL_NAME).exists():
        shutil.copy(state / JOURNAL_NAME, scratch / JOURNAL_NAME)
    j = Journal(scratch)
    grasps = list(j.iter_grasps())  # every lot's
    j.close()
    return grasps, j.report.torn_bytes, j.count_since_reset


CLIENT = Path(__file__).parent / 'peers' / 'kill_client.py'
"""The cell's side of one life, in a process of its own (its docstring says why and how)."""

CRASHES = (-signal.SIGSEGV, -signal.SIGABRT)
"""Exit codes of a client that crashed (in rmw/Fast DDS): accepted only after its report."""


@dataclass
class ClientLife:
    """What one life's client process reported, and how it ended."""

    report: dict[str, Any]
    teardown_crash: str | None
    """``life N: exit code`` when it crashed tearing down (after its complete report):
    counted and printed, not a failure."""


def _client_life(tmp_path: Path, life: int, node: process.RosProcess, spec: dict[str, Any]):
    """Run one life's client (test/peers/kill_client.py) against ``node``; its report."""
    folder = tmp_path / f'client_{life}'
    folder.mkdir()
    (folder / 'life.json').write_text(
        json.dumps({'pid': node.pid, 'log': str(node.log_path)} | spec)
    )
    out = folder / 'report.json'
    cmd = [sys.executable, str(CLIENT), str(folder / 'life.json'), str(out)]
    with process.RosProcess(cmd, folder / 'client.log') as client:
        code = client.wait(CLIENT_S)
        log = client.log_text()
        assert code is not None, f'life {life}: the client did not finish in {CLIENT_S} s:\n{log}'
    report = json.loads(out.read_text()) if out.is_file() else None
    assert report is not None, f'life {life}: the client exited {code} without a report:\n{log}'
    assert report['complete'], f'life {life}: {report.get("error")}\n{node.log_text()[-4000:]}'
    crashed = code in CRASHES and 'REPORTED' in log.splitlines()
    assert code == 0 or crashed, f'life {life}: the client exited {code}:\n{log}'
    return ClientLife(report, f'life {life}: exit {code}' if crashed else None)


def test_kill_9_at_random_moments_loses_no_acknowledged_grasp(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    model = GraspModel.load(tiny_model())
    scale = Scale(_replayed_session())
    s = scale.session
    session = tmp_path / 'session.npz'
    np.savez(
        session,
        images_mm=s.images_mm,
        depths_mm=s.depths_mm,
        weights_g=s.weights_g,
        times_s=s.times_s,
    )
    rng = np.random.default_rng(20260307)
    state = tmp_path / 'state'
    params = {'state_dir': str(state), 'diagnostics_period_s': 0.2}
    reference = _tracker(model)
    fed = 0
    killed_in_startup = torn_restarts = 0
    teardown_crashes: list[str] = []
    t_start = time.monotonic()
    for life in range(KILLS + 1):
        grasps, torn, in_lot = _journal_copy(state, tmp_path / f'journal_after_{life}')
        scale.check_journal(grasps)
        torn_restarts += torn > 0
        for g in grasps[fed:]:
            reference.add(model.features(g.image_mm[None])[0], g.depth_mm, g.weight_g, g.t_s)
        fed = len(grasps)
        last = life == KILLS
        with start_node(tmp_path, params) as node:
            timer: threading.Timer | None = None

            def kill(pid: int = node.pid) -> None:
                os.kill(pid, signal.SIGKILL)

            if not last and life % STARTUP_EVERY == 0:
                timer = threading.Timer(rng.uniform(0.3, 3.5), kill)
                timer.start()
            after_ready = rng.uniform(0.05, 1.0) if timer is None and not last else None
            spec = {'session': str(session), 'next_i': scale.next_i, 'base': in_lot}
            spec |= {'seed': int(rng.integers(2**32)), 'kill_after_ready_s': after_ready}
            spec |= {'last': last}
            run = _client_life(tmp_path, life, node, spec)
            r = run.report
            if run.teardown_crash is not None:
                teardown_crashes.append(run.teardown_crash)
            start = scale.next_i
            if r['ready']:
                np.testing.assert_allclose(r['trend'], reference.posterior.Z, rtol=0, atol=1e-9)
                assert r['resumed'] == in_lot  # the current lot's
            else:
                killed_in_startup += 1
            scale.published |= {stamp: i for stamp, i in r['published']}
            scale.acked |= set(r['acked'])
            scale.in_flight_at_kill += r['in_flight']
            scale.next_i = r['next_i']
            if last:
                assert r['ready'] and scale.next_i == len(s), 'the last life must finish'
                assert r['trends'] == 1 + len(s) - start, 'every Trend update'
                final_state = np.array(r['final_state'])
                assert node.stop() == 0, node.log_text()
            else:
                assert timer is not None or r['killed']
                if timer is not None:
                    timer.join()
                assert node.wait(10.0) == -signal.SIGKILL
    elapsed = time.monotonic() - t_start

    final, _, _ = _journal_copy(state, tmp_path / 'journal_final')
    idx = scale.check_journal(final)
    assert len(scale.acked) >= len(scale.session) - KILLS  # at most one in flight per kill
    fresh = _tracker(model)  # the live end state equals a from-scratch fit on the journal
    for g in final:
        fresh.add(model.features(g.image_mm[None])[0], g.depth_mm, g.weight_g, g.t_s)
    np.testing.assert_allclose(final_state, fresh.posterior.Z, rtol=0, atol=1e-9)
    in_flight_kept = sum(i in idx for i in scale.in_flight_at_kill)
    print(
        f'\nRELIABILITY kill -9: {KILLS} kills ({killed_in_startup} before ready), '
        f'{len(scale.published)} grasps published, {len(scale.acked)} acknowledged, '
        f'{len(final)} journaled, {len(scale.in_flight_at_kill)} in flight at a kill '
        f'({in_flight_kept} of them journaled), {torn_restarts} restarts found a torn tail, '
        f'0 lost, 0 duplicated; {len(teardown_crashes)} client teardowns crashed after their '
        f'complete report {teardown_crashes}; {elapsed:.0f} s'
    )
