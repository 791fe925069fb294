"""A shipped bag replayed into the node over DDS: decisions, predictions, Trend, metrics."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from node_harness import BAGS, BIN, cell_client, node_in_process, tiny_model
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader
from ruamel.yaml import YAML
from std_msgs.msg import Float64MultiArray

from trendid_ros.bagio import read_session
from trendid_ros.nodes import ros_messages
from trendid_ros.nodes.bag_replayer import ReplayConfig, run_replay

pytestmark = [pytest.mark.ros, pytest.mark.slow]

BAG = BAGS / 'f2_green_onion_2026-03-02'


def test_trendid_replay_cli_records_and_reports(tmp_path: Path) -> None:
    out, rec = tmp_path / 'report.json', tmp_path / 'rec'
    cmd = [
        str(BIN / 'trendid'),
        'replay',
        str(BAG),
        '--rate',
        '0',
        '--model',
        str(tiny_model()),
        '--record',
        str(rec),
        '--out',
        str(out),
        '--state-dir',
        str(tmp_path / 'state'),
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads(out.read_text())
    truth = read_session(BAG).session
    n = len(truth)
    assert n == 45
    # Every image decided, every labelled grasp seen and applied once.
    assert report['images_sent'] == n and report['images_undecided'] == 0
    assert report['labelled_grasps_sent'] == n == report['labelled_grasps_seen']
    assert report['trend_updates_seen'] == n
    # Metrics sane for a small quick model: better than predicting the mean of the
    # population badly (MAE below the weights' spread), calibrated-ish.
    spread = float(np.mean(np.abs(truth.weights_g - truth.weights_g.mean())))
    assert 0 < report['mae_g'] < 2.0 * spread
    assert np.isfinite(report['nll'])
    assert 0.5 <= report['coverage90'] <= 1.0
    assert report['realtime_factor'] > 20
    assert f'{n:4d} {BAG.name}' in done.stdout  # the live line per grasp

    # The recording holds what was sent (a readable session bag) and what the node said.
    back = read_session(rec)
    assert back.report.paired == n
    np.testing.assert_array_equal(back.session.weights_g, truth.weights_g)
    reader = Reader(rec)
    reader.open()
    counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts['/grasp/weight_prediction'] == n == counts['/grasp/insertion_depth']
    assert counts['/trend/state'] >= n  # one per update (plus the start state)
    preds = [
        ros_messages.prediction_from_msg(deserialize_message(raw, Float64MultiArray))
        for c, _, raw in reader.messages()
        if c.topic == '/grasp/weight_prediction'
    ]
    reader.close()
    # rosbag2's metadata: the distribution, and each topic's publishers' offered QoS.
    info = YAML(typ='safe').load((rec / 'metadata.yaml').read_text())
    info = info['rosbag2_bagfile_information']
    assert info['ros_distro'] == 'jazzy'
    offered = {
        t['topic_metadata']['name']: t['topic_metadata']['offered_qos_profiles']
        for t in info['topics_with_message_count']
    }
    assert {q['reliability'] for q in offered['/grasp/weight_prediction']} == {'reliable'}
    assert {q['durability'] for q in offered['/trend/state']} == {'transient_local'}
    # What replay offers (DDS discovery carries no history depth: 0, as rosbag2 records it).
    assert {q['reliability'] for q in offered['/depth/image_raw']} == {'reliable'}
    for rows in preds:
        assert rows.shape == (64, 3)
        assert np.all(np.diff(rows[:, 0]) > 0)  # candidate depths ascending
        assert np.all(np.diff(rows[:, 1]) >= -1e-6)  # deeper never grasps less
        assert np.all(rows[:, 2] > 0)


def test_replay_keeps_the_recorded_timing_scaled_by_rate_and_loops(tmp_path: Path) -> None:
    rate = 2000.0  # the two passes span 4387 s of log time: a 2.2 s schedule
    with node_in_process(tmp_path) as node, cell_client(beside=node) as c:
        c.wait_ready()
        t0 = time.monotonic()
        report = run_replay([BAG], ReplayConfig(rate=rate, loops=2))
        wall = time.monotonic() - t0
        assert node.poll() is None
        assert c.counter('rejected_total') == 0  # the second pass's stamps moved on in time
    span = np.ptp(read_session(BAG).session.times_s) + 3.2 - 0.035  # first image to last weight
    assert report.bag_seconds == pytest.approx(2 * span, abs=0.01)
    # Never ahead of the recorded timing; how far behind it falls on a busy machine is the
    # bench's replay figure (a bound here would time the machine, not the replayer).
    assert 2 * span / rate * 0.98 <= wall
    assert report.labelled_grasps_seen == report.labelled_grasps_sent == 90
    assert report.images_undecided == 0


def test_replay_without_a_node_says_what_is_missing() -> None:
    cmd = [str(BIN / 'trendid'), 'replay', str(BAG), '--rate', '0', '--wait', '2']
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert done.returncode == 1
    assert 'no grasp_weight_node' in done.stderr and '--model' in done.stderr


@contextmanager
def _cpu_burners(n: int = 2) -> Iterator[None]:
    """``n`` processes spinning on the CPU while the block runs."""
    burners = [subprocess.Popen([sys.executable, '-c', 'while True: pass']) for _ in range(n)]
    try:
        yield
    finally:
        for p in burners:
            p.kill()
            p.wait()


def test_replay_answers_do_not_depend_on_the_load_beside_the_node(tmp_path: Path) -> None:
    """The same bag into the same node, idle then beside two CPU burners: the same answers.

    Every decision is made with the Trend of all the grasps before it (the replayer waits for
    each update; a reset is seen by the next decision at once), so the load can change how
    long a replay takes but not what the node predicts. Same machine and process, so the
    predictions agree to float64 rounding (rtol 1e-9), not just roughly.
    """
    reports = []
    with node_in_process(tmp_path) as node, cell_client(beside=node) as c:
        c.wait_ready()
        reports.append(run_replay([BAG], ReplayConfig(rate=0.0)))
        assert c.reset().success
        with _cpu_burners():
            reports.append(run_replay([BAG], ReplayConfig(rate=0.0)))
        assert node.poll() is None
    idle, loaded = ([(g.mean_g, g.std_g, g.decided_mm) for g in r.grasps] for r in reports)
    assert len(idle) == len(loaded) == 45
    np.testing.assert_allclose(np.array(loaded), np.array(idle), rtol=1e-9)
    assert reports[0].scores() is not None
