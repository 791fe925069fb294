"""Soak: 640x480 16UC1 depth images at 60 Hz for 45 s while a grasp is weighed every second.

A camera peer process (test/peers/reliability_load_peer.py) publishes on a fixed schedule;
the test process is the robot and the scale. Latency is measured from the publisher side on
probe frames whose predictions are unmistakable (flat images at 65535 mm and 10000 mm, ~4000 g
and ~570 g against under 50 g for real images; the premise is checked before the soak): a
decision classified as probe X received at r answered the last probe X sent at least 5 ms
before r (same-kind probes are 100 ms apart). Asserted, with generous bounds (the figures
themselves go to docs/RELIABILITY.md):

- latency stays flat: p99 of the second half <= 2 x p99 of the first half + 25 ms;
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
from node_harness import WAIT_S, cell_client, start_node, wait_until
from std_msgs.msg import Float64, Float64MultiArray

from trendid_ros.bagio.reader import read_session
from trendid_ros.nodes import process, topics
from trendid_ros.nodes.journal import Journal

pytestmark = [pytest.mark.ros, pytest.mark.slow]

RATE_HZ = 60
SOAK_S = 45.0
PEER = Path(__file__).parent / 'peers' / 'reliability_load_peer.py'
BAG = Path(__file__).resolve().parents[1] / 'bags' / 'f3_chili_2026-03-03'
PROBES = {'A': 65535.0, 'B': 10000.0}
MIN_PROCESSING_S = 0.005
"""No decision on a 640x480 image takes less than this (attribution of probe answers)."""


def _rss_mb(pid: int) -> float:
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024
    raise AssertionError('no VmRSS')


def _rolled_back(diag: dict[str, str]) -> int:
    return int(diag.get('rejected.trend_update_rolled_back', '0'))


def _p(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float('nan')


def test_60hz_soak_holds_latency_memory_and_every_grasp(tmp_path: Path) -> None:
    session = read_session(BAG).session
    state = tmp_path / 'state'
    received: list[tuple[float, float]] = []  # (monotonic receive time, mean of mean_g)
    rss: list[tuple[float, float]] = []
    node_ms: list[float] = []
    with (
        start_node(tmp_path, {'state_dir': str(state), 'diagnostics_period_s': 0.5}) as node,
        cell_client() as c,
    ):
        c.create_subscription(
            Float64MultiArray,
            topics.PREDICTION,
            lambda m: received.append((time.monotonic(), float(np.mean(m.data[1::3])))),
            topics.EVENT_QOS,
        )
        c.wait_ready()

        # The premise of the probe attribution, on this model.
        calib = {}
        for name, mm in {'normal': None, **PROBES}.items():
            img = session.images_mm[0] if mm is None else np.full((480, 640), mm, np.float32)
            n = len(c.predictions)
            for _ in range(50):  # best effort: a lone 614 kB image is often lost on loopback
                c.pub_image.publish(c.image(img, time.time()))
                if len(c.predictions) > n or time.sleep(0.1) or len(c.predictions) > n:
                    break
            wait_until(lambda n=n: len(c.predictions) > n, WAIT_S, f'a decision on {name}')
            calib[name] = float(c.predictions[-1][:, 1].mean())
        assert calib['normal'] * 3 < calib['B'] and calib['B'] * 3 < calib['A'], calib
        cut_ab = (calib['A'] * calib['B']) ** 0.5
        cut_nb = (calib['normal'] * calib['B']) ** 0.5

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
                node_ms.append(float(ms))

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        grasps, phases = [], []
        for sec in range(1, int(SOAK_S)):  # a grasp at every whole second, between probes
            time.sleep(max(0.0, t0 + sec - time.monotonic()))
            i = sec % len(session)
            phases.append(time.monotonic() - t0 - sec)
            c.pub_exec.publish(Float64(data=float(session.depths_mm[i])))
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
    sends = {kind: [f[2] for f in frames if f[1] == kind] for kind in PROBES}
    last_send = frames[-1][2]
    soak = [(r, m) for r, m in received if r >= t0]
    latencies: list[tuple[float, float]] = []  # (send time, latency)
    for r, m in soak:
        kind = 'A' if m > cut_ab else 'B' if m > cut_nb else None
        if kind is None:
            continue
        k = np.searchsorted(sends[kind], r - MIN_PROCESSING_S) - 1
        assert k >= 0
        latencies.append((sends[kind][k], r - sends[kind][k]))
    mid = t0 + SOAK_S / 2
    first = [1e3 * lat for s, lat in latencies if s < mid]
    second = [1e3 * lat for s, lat in latencies if s >= mid]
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
        'probes_sent': sum(len(v) for v in sends.values()),
        'probes_answered': len(latencies),
        'latency_ms_first_half': {'p50': _p(first, 50), 'p99': _p(first, 99), 'n': len(first)},
        'latency_ms_second_half': {'p50': _p(second, 50), 'p99': _p(second, 99), 'n': len(second)},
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
    assert _p(second, 99) <= 2 * _p(first, 99) + 25.0, figures
    assert figures['rss_mb_second_half_median'] <= figures['rss_mb_first_half_median'] + 50
    assert len(late) <= 1, figures
    # A machine that keeps up answers every frame (with the shipped profile an idle one does);
    # a busy one answers fewer, dropping the older frames, never queueing them (late above).
    assert len(soak) <= len(frames)
    assert [g.weight_g for g in grasps_journaled] == [session.weights_g[i] for i in grasps]
