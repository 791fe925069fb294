"""`trendid replay` of a real cell's bags into the node over DDS: a streaming camera, an image
the node refuses, a node that exits. Bags written by the rosbags writer (test/cell_bags.py)."""

from __future__ import annotations

import functools
import json
import os
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest
from cell_bags import CELL, CellBag, paired_offset_s, paired_stamp, write_cell_bag
from node_harness import BAGS, BIN, start_node, tiny_model

from trendid_ros.core.session import Session
from trendid_ros.core.sim import SimConfig, generate_dataset
from trendid_ros.nodes.bag_replayer import ReplayConfig, run_replay
from trendid_ros.nodes.journal import Journal

pytestmark = [pytest.mark.ros, pytest.mark.slow]

CAMERA_HZ = 5.0
TOPIC_OPTIONS = [
    '--image-topic',
    CELL.image,
    '--executed-depth-topic',
    CELL.executed_depth,
    '--weight-topic',
    CELL.weight,
    '--roi-topic',
    CELL.roi,
]


@functools.cache
def held_out(grasps: int = 30) -> Session:
    """A simulated session none of the tiny model's training sessions is (seed 77)."""
    return generate_dataset(
        SimConfig(seed=77, sessions_per_material=1, grasps_per_session=grasps)
    )[0]


def test_replay_of_a_streaming_camera_scores_the_decision_each_grasp_used(tmp_path: Path) -> None:
    """A 5 Hz camera (30 frames per 6 s cycle), one weight per grasp, against the same grasps
    recorded one frame per cycle.

    The streaming bag's grasp i pairs with the last frame before its executed depth (stamp
    t_i + 1.4 s), which shows the same tray as the one-frame bag's image (stamped the same):
    the node makes the same decisions with the same Trend (both bags from the population
    prior), so the replay of either bag scores the same predictions (to float64 rounding,
    rtol 1e-9), and the node journals exactly those grasps. (The replayer of before scored
    the last frame before each weight, the tray after the grasp, at the depth chosen for it.)
    """
    session = held_out()
    n = len(session)
    one = tmp_path / 'one_frame_per_cycle'
    stream = tmp_path / 'camera_5hz'
    write_cell_bag(one, session, CellBag(camera_hz=0, stamp_offset_s=paired_offset_s(CAMERA_HZ)))
    write_cell_bag(stream, session, CellBag(camera_hz=CAMERA_HZ))
    state = tmp_path / 'state'
    # No lot library: the second bag starts from the prior as the first did, not from its lot.
    with start_node(tmp_path, {'state_dir': str(state), 'lot_library': False}) as node:
        report = run_replay([one, stream], ReplayConfig(rate=0.0, bag_topics=CELL))
        assert node.poll() is None
    assert report.images_undecided == report.images_rejected == 0
    assert report.labelled_grasps_sent == 2 * n == report.labelled_grasps_seen
    first, second = report.grasps[:n], report.grasps[n:]
    stamps = [paired_stamp(i, CAMERA_HZ) for i in range(n)]
    for half in (first, second):
        np.testing.assert_allclose([g.stamp_s for g in half], stamps, rtol=0, atol=1e-6)
        np.testing.assert_array_equal([g.weight_g for g in half], session.weights_g)
        np.testing.assert_array_equal([g.depth_mm for g in half], session.depths_mm)
    np.testing.assert_allclose([g.mean_g for g in second], [g.mean_g for g in first], rtol=1e-9)
    np.testing.assert_allclose([g.std_g for g in second], [g.std_g for g in first], rtol=1e-9)
    frames = report.images_sent - n
    assert frames == len(np.arange(0.0, (n - 1) * 6.0 + 3.2 + 1.0 + 1e-9, 1 / CAMERA_HZ))
    # One frame per cycle: every weight labels a grasp; streaming: every frame but the paired
    # ones is left unpaired, and no weight is lost.
    assert report.weights_unpaired == {}
    # The node journaled the streaming bag's grasps (after the reset between the bags) with
    # the same stamps, depths and weights as the replay scored.
    journal = Journal(state)
    try:
        journaled = list(journal.iter_since_reset())
    finally:
        journal.close()
    assert len(journaled) == n
    np.testing.assert_allclose([g.t_s for g in journaled], stamps, rtol=0, atol=1e-6)
    np.testing.assert_array_equal([g.weight_g for g in journaled], session.weights_g)
    np.testing.assert_array_equal([g.depth_mm for g in journaled], session.depths_mm)
    mae = float(np.mean([abs(g.weight_g - g.mean_g) for g in second]))
    assert report.scores() is not None
    print(f'5 Hz camera replay MAE {mae:.3f} g over {n} grasps (= one frame per cycle)')


def _replay_cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(BIN / 'trendid'), 'replay', *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def test_replay_prints_why_the_node_rejects_images_and_stops(tmp_path: Path) -> None:
    """Full 160 x 120 frames into a node told the camera's scale (1 mm/px) but no region: the
    whole frame covers 120 mm, the model was trained on 64 mm; the node refuses every image
    (image_roi_scale) and replay says so, then stops after --max-rejected of them."""
    session = held_out(4)
    bag = tmp_path / 'full_frames'
    write_cell_bag(bag, session, CellBag(camera_hz=0, frame=(120, 160), region_at=(40, 30)))
    done = _replay_cli(
        str(bag),
        '--rate',
        '0',
        '--model',
        str(tiny_model()),
        '--param',
        'roi_mm_per_px=1.0',
        '--max-rejected',
        '3',
        *TOPIC_OPTIONS,
    )
    assert done.returncode == 1, done.stdout + done.stderr
    lines = [ln for ln in done.stderr.splitlines() if 'rejected by the node' in ln]
    assert len(lines) == 3, done.stderr
    assert lines[0].startswith('image 1 (stamp 1772000000.000 s) rejected by the node: ')
    assert all('image_roi_scale' in ln for ln in lines)
    assert 'the node rejected 3 images in a row, the last one: image_roi_scale' in done.stderr


def test_a_node_that_cannot_start_ends_replay_at_once_with_its_message(tmp_path: Path) -> None:
    """--wait 600 s, but the node exits at start: replay ends with the node's own reason (the
    subprocess bound, 120 s, would fail a replay that waited for the node)."""
    bad = tmp_path / 'not_a_model.pt'
    bad.write_text('not a checkpoint')
    bag = BAGS / 'f2_green_onion_2026-03-02'
    done = _replay_cli(str(bag), '--model', str(bad), '--wait', '600', timeout=120)
    assert done.returncode == 1, done.stdout + done.stderr
    assert 'grasp_weight_node exited with code 1' in done.stderr, done.stderr
    assert 'cannot start' in done.stderr and str(bad) in done.stderr


def test_a_node_killed_during_replay_ends_it_at_once(tmp_path: Path) -> None:
    """The node replay started is killed after its first grasp: replay ends, naming it."""
    bag = BAGS / 'f2_green_onion_2026-03-02'
    cmd = [str(BIN / 'trendid'), 'replay', str(bag), '--rate', '1', '--no-progress']
    cmd += ['--model', str(tiny_model())]
    with subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    ) as replay:
        assert replay.stdout is not None and replay.stderr is not None
        started = replay.stderr.readline()
        assert started.startswith('started grasp_weight_node (pid '), started
        pid = int(started.split('pid ')[1].split(',')[0])
        first = replay.stdout.readline()
        assert f'   1 {bag.name}' in first, first
        os.kill(pid, signal.SIGKILL)
        out, err = replay.communicate(timeout=120)
    assert replay.returncode == 1, out + err
    assert 'grasp_weight_node exited with code -9' in err, err


def test_replay_shows_progress_and_the_pairing_it_used(tmp_path: Path) -> None:
    """A long replay shows a progress line (recorded seconds played) and its summary names
    what the node got: images, rejections, scale messages that labelled nothing."""
    session = held_out(6)
    bag = tmp_path / 'camera_5hz'
    write_cell_bag(bag, session, CellBag(camera_hz=CAMERA_HZ))
    done = _replay_cli(
        str(bag),
        '--rate',
        '0',
        '--quiet',
        '--model',
        str(tiny_model()),
        '--state-dir',
        str(tmp_path / 'state'),
        *TOPIC_OPTIONS,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert 's of recording' in done.stderr and 'replay: ' in done.stderr, done.stderr
    assert '6 grasps' in done.stderr
    assert 'labelled grasps sent 6, seen by the node 6' in done.stdout
    assert 'rejected by the node 0' in done.stdout
    assert 'scale messages 6, labelling no grasp: none' in done.stdout


def test_a_float64_stream_is_replayed_only_at_its_recorded_rate(tmp_path: Path) -> None:
    bag = tmp_path / 'stream'
    write_cell_bag(bag, held_out(2), CellBag(camera_hz=0, scale='stream'))
    done = _replay_cli(str(bag), '--rate', '0', '--scale-mode', 'stream', *TOPIC_OPTIONS)
    assert done.returncode == 2
    assert '--rate 0 with a Float64 scale stream' in done.stderr and '--rate 1' in done.stderr


def test_a_load_cell_stream_labels_each_grasp_once_in_the_node(tmp_path: Path) -> None:
    """A 5 Hz camera and a stamped load cell streaming its reading (WrenchStamped, the
    simulated load cell of core/sim/load_cell.py: ring-down, noise, vibration, drift): the
    node in ``scale_mode`` stream labels each grasp once with its settled step, and the tare
    readings between grasps label nothing (the replayer's own ScaleFeed sends the same)."""
    session = held_out(8)
    bag = tmp_path / 'stream'
    write_cell_bag(bag, session, CellBag(camera_hz=CAMERA_HZ, scale='stream', wrench=True))
    state = tmp_path / 'state'
    out = tmp_path / 'r.json'
    done = _replay_cli(
        str(bag),
        '--rate',
        '0',
        '--quiet',
        '--scale-mode',
        'stream',
        '--scale-type',
        'wrench',
        '--model',
        str(tiny_model()),
        '--state-dir',
        str(state),
        '--out',
        str(out),
        *TOPIC_OPTIONS,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads(out.read_text())
    assert report['labelled_grasps_sent'] == 8 == report['labelled_grasps_seen'], report
    assert report['weights_unpaired'] == {}, report
    journal = Journal(state)
    try:
        journaled = list(journal.iter_since_reset())
    finally:
        journal.close()
    # The settled step is the grasp's mass within the detector's stated 0.3 g.
    np.testing.assert_allclose([g.weight_g for g in journaled], session.weights_g, atol=0.3)
