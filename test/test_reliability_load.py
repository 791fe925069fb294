"""Soak: 640x480 16UC1 depth images at 60 Hz for 45 s while a grasp is weighed every second.

A camera peer process (test/peers/reliability_load_peer.py) publishes on a fixed schedule;
the test process is the robot and the scale. Latency is measured from the publisher side on
the probe frames (flat images at 65535 mm and 10000 mm, sent 0.3-0.7 s into each second,
away from the grasps): a decision answered the frame whose stamp its ``grasp/prediction``
carries (every frame's stamp is distinct), latency = its arrival - that frame's sending.
Asserted, with generous bounds (the figures themselves go to docs/RELIABILITY.md):

- latency stays flat: the typical second's worst probe (the median over the seconds of a
  half of each second's slowest probe latency) of the second half <= 2 x that of the first
  half + 25 ms. A half holds ~95 probes, so its p99 is its slowest probe or two: one stall of
  the machine (another process's burst) decides it, and a p99 of halves failed beside a busy
  process with nothing wrong in the node. A drift (a growing backlog, a leak slowing every
  decision) moves most seconds and is caught; a burst of up to ~10 s of foreign load is not a
  drift and is not. The p50/p99 of the halves are reported as before;
- resident memory stays flat: median RSS of the second half <= first half + 50 MB;
- no backlog (newest image wins): at most one decision arrives more than 0.3 s after the
  last image was sent, and the node never answers more images than were sent (as many on a
  machine that keeps up, fewer on a busy one);
- no labelled grasp dropped: every weight is paired, journaled, and applied to the Trend
  (grasps are made at whole seconds, probes only 0.3-0.7 s into a second; should a busy
  machine delay a grasp into the probes, it pairs with a probe image, is journaled all the
  same, and its diverging update is rolled back: counted, never applied).
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from node_harness import SOAK, WAIT_S, cell_client, start_node, wait_until
from trendid_interfaces.msg import GraspPrediction

from trendid_ros.bagio.reader import read_session
from trendid_ros.nodes import process, topics
from trendid_ros.nodes.journal import Journal

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.xdist_group(SOAK)]

RATE_HZ = 60
SOAK_S = 45.0
PEER = Path(__file__).parent / 'peers' / 'reliability_load_peer.py'
BAG = Path(__file__).resolve().parents[1] / 'bags' / 'f3_chili_2026-03-03'
PROBES = {'A': 65535.0, 'B': 10000.0}


def _rss_mb(pid: int) -> float:
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024
    raise AssertionError('no VmRSS')


def _rolled_back(diag: dict[str, str]) -> int:
    return int(diag.get('rejected.trend_update_rolled_back', '0'))


def _p(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float('nan')


def _typical_second_ms(latencies: list[tuple[float, float]]) -> float:
    """Median over whole seconds of send time of each second's slowest (send, latency ms)."""
    slowest: dict[int, float] = {}
    for sent, ms in latencies:
        slowest[int(sent)] = max(ms, slowest.get(int(sent), 0.0))
    return float(np.median(list(slowest.values()))) if slowest else float('nan')


def test_60hz_soak_holds_latency_memory_and_every_grasp(tmp_path: Path) -> None:
    session = read_session(BAG).session
    state = tmp_path / 'state'
    received: list[tuple[float, tuple[int, int]]] = []  # (monotonic arrival, image stamp)
    rss: list[tuple[float, float]] = []
    node_ms: list[float] = []
    with (
        start_node(tmp_path, {'state_dir': str(state), 'diagnostics_period_s': 0.5}) as node,
        cell_client() as c,
    ):
        c.create_subscription(
            GraspPrediction,
            topics.GRASP_PREDICTION,
            lambda m: received.append(
                (time.monotonic(), (m.header.stamp.sec, m.header.stamp.nanosec))
            ),
            topics.EVENT_LISTENER_QOS,
        )
        c.wait_ready()

        out = tmp_path / 'frames.json'
        peer = process.RosProcess(
            [sys.executable, str(PEER), str(RATE_HZ), str(SOAK_S), str(out)],
            tmp_path / 'peer.log',
        )
        wait_until(lambda: 'T0 ' in peer.log_text(), WAIT_S, 'the camera peer')
        t0 = float(peer.log_text().split('T0 ')[1].split()[0])
        done = threading.Event()

        def sample() -> None:
            while not done.wait(0.5):
                rss.append((time.monotonic(), _rss_mb(node.pid)))
                ms = c.diag.get('last_decision_ms', 'nan')
                if ms != 'nan':  # before the first decision
                    node_ms.append(float(ms))

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        grasps, phases = [], []
        for sec in range(1, int(SOAK_S)):  # a grasp at every whole second, between probes
            time.sleep(max(0.0, t0 + sec - time.monotonic()))
            i = sec % len(session)
            phases.append(time.monotonic() - t0 - sec)
            c.execute(float(session.depths_mm[i]))
            time.sleep(0.05)
            c.weigh(float(session.weights_g[i]))
            grasps.append(i)
        assert peer.wait(SOAK_S + 30) == 0, peer.log_text()
        time.sleep(1.5)
        done.set()
        sampler.join()
        n = len(grasps)
        wait_until(lambda: c.counter('labelled_grasps_total') == n, WAIT_S, 'every grasp paired')
        wait_until(
            lambda: c.counter('trend_updates') + _rolled_back(c.diag) == n, WAIT_S, 'the updates'
        )
        rolled_back = _rolled_back(c.diag)
        assert c.counter('rejected_total') == rolled_back, c.diag
        assert node.stop() == 0

    frames = json.loads(out.read_text())['frames']
    by_stamp = {(f[3], f[4]): (f[1], f[2]) for f in frames}
    assert len(by_stamp) == len(frames), 'two frames with one stamp'
    probes_sent = sum(f[1] in PROBES for f in frames)
    last_send = frames[-1][2]
    soak = [(r, by_stamp[stamp]) for r, stamp in received if stamp in by_stamp]
    latencies = [(sent, r - sent) for r, (kind, sent) in soak if kind in PROBES]
    mid = t0 + SOAK_S / 2
    first_at = [(s - t0, 1e3 * lat) for s, lat in latencies if s < mid]
    second_at = [(s - t0, 1e3 * lat) for s, lat in latencies if s >= mid]
    first, second = [ms for _, ms in first_at], [ms for _, ms in second_at]
    rss_first = [m for t, m in rss if t0 + 5 <= t < mid]
    rss_second = [m for t, m in rss if mid <= t <= last_send]
    late = [r for r, _ in soak if r > last_send + 0.3]
    journal = Journal(state)
    grasps_journaled = list(journal.iter_grasps())  # all lots: a detection may split them
    # A grasp sent late (a busy machine) may pair with a probe's decision: its absurd image is
    # then journaled like any other and its diverging Trend update rolled back, never applied.
    on_probe = sum(
        any(np.all(g.image_mm == mm) for mm in PROBES.values()) for g in grasps_journaled
    )
    assert rolled_back <= on_probe
    figures = {
        'rate_hz': len(frames) / (last_send - frames[0][2]),
        'seconds': last_send - frames[0][2],
        'images_sent': len(frames),
        'decisions': len(soak),
        'probes_sent': probes_sent,
        'probes_answered': len(latencies),
        'latency_ms_first_half': {'p50': _p(first, 50), 'p99': _p(first, 99), 'n': len(first)},
        'latency_ms_second_half': {'p50': _p(second, 50), 'p99': _p(second, 99), 'n': len(second)},
        'typical_second_worst_ms': {
            'first_half': _typical_second_ms(first_at),
            'second_half': _typical_second_ms(second_at),
        },
        'node_decision_ms': {'p50': _p(node_ms, 50), 'p99': _p(node_ms, 99)},
        'rss_mb_first_half_median': float(np.median(rss_first)),
        'rss_mb_second_half_median': float(np.median(rss_second)),
        'rss_mb_max': max(m for _, m in rss),
        'decisions_after_last_image': len(late),
        'grasps_sent': n,
        'grasps_journaled': journal.report.grasps,
        'grasps_on_a_probe_image': on_probe,
        'updates_rolled_back': rolled_back,
        'latest_grasp_phase_s': max(phases),
    }
    print('\nRELIABILITY load:', json.dumps(figures, indent=1))
    assert len(first) >= 30 and len(second) >= 30, figures
    typical = figures['typical_second_worst_ms']
    assert typical['second_half'] <= 2 * typical['first_half'] + 25.0, figures
    assert figures['rss_mb_second_half_median'] <= figures['rss_mb_first_half_median'] + 50
    assert len(late) <= 1, figures
    # A machine that keeps up answers every frame (with the shipped profile an idle one does);
    # a busy one answers fewer, dropping the older frames, never queueing them (late above).
    assert len(soak) <= len(frames)
    assert [g.weight_g for g in grasps_journaled] == [session.weights_g[i] for i in grasps]
