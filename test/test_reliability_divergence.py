"""Numerical faults: a diverging Trend update is rolled back exactly, reported, and survived.

Two faults that pass every input check: a weight of 999 g (max_weight_g is 1000) on a cell
whose grasps weigh about 10 g, and a labelled grasp on a finite but absurd image (32FC1 at
3e35 m, features of order 1e37). Without a rollback the first sends the Trend to z ~ 5 and
predictions to 9x the truth for the rest of the window, the second sends z to 1e34 and every
prediction to 0 until a reset. Core level: the tracker raises TrendDivergedError and is left
bit for bit as before, so every later update equals that of a tracker that never saw the
fault. Engine level: the worker reports it and goes on. Live: the node counts it in
/diagnostics, keeps answering, and a kill -9 restart refits to the same state.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from pathlib import Path

import numpy as np
import pytest
import torch
from node_harness import WAIT_S, cell_client, start_node, tiny_model, wait_until
from std_msgs.msg import Float64
from worker_reports_log import ReportsLog

from trendid_ros.bagio.reader import read_session
from trendid_ros.core.lots import LotConfig, LotTracker
from trendid_ros.core.model import GraspModel, TrackerConfig, TrendTracker
from trendid_ros.core.model.errors import TrendDivergedError
from trendid_ros.core.session import Session
from trendid_ros.nodes import ros_messages
from trendid_ros.nodes.engine import LabelledItem, TrendWorker

BAG = Path(__file__).resolve().parents[1] / 'bags' / 'f2_green_onion_2026-03-02'


@pytest.fixture(scope='module')
def setup() -> tuple[GraspModel, Session, np.ndarray]:
    torch.set_num_threads(1)
    model = GraspModel.load(tiny_model())
    session = read_session(BAG).session
    return model, session, model.features(session.images_mm)


def _absurd_image_feat(model: GraspModel) -> np.ndarray:
    """Features of the 32FC1 image of 3e35 m everywhere, as the node converts it."""
    msg = ros_messages.mm_to_image(np.full((48, 48), 3e38, np.float32), '32FC1')
    image = ros_messages.image_to_mm(msg)
    assert np.isfinite(image).all()  # a valid image for the node
    return model.features(image[None])[0]


def _same_state(a: TrendTracker, b: TrendTracker) -> None:
    pa, pb = a.posterior, b.posterior
    for x, y in ((pa.states, pb.states), (pa.covs, pb.covs), (pa.times_s, pb.times_s)):
        np.testing.assert_array_equal(x, y)
    assert pa.loss == pb.loss


@pytest.mark.parametrize('fault', ['weight_999g', 'absurd_image', 'feature_1e38'])
@pytest.mark.parametrize('window', [64, 6])  # 6: the fault lands after the window has slid
def test_diverging_update_is_rolled_back_exactly(setup, fault: str, window: int) -> None:
    model, s, f = setup
    cfg = TrackerConfig(window=window)
    hit, clean = TrendTracker(model, cfg), TrendTracker(model, cfg)
    k = 10
    for i in range(k):
        hit.add(f[i], s.depths_mm[i], s.weights_g[i], s.times_s[i])
        clean.add(f[i], s.depths_mm[i], s.weights_g[i], s.times_s[i])
    before = hit.posterior
    feat, weight = f[k], s.weights_g[k]
    if fault == 'weight_999g':
        weight = 999.0
    elif fault == 'absurd_image':
        feat = _absurd_image_feat(model)
    else:
        feat = np.full_like(f[k], 1e38)
    with pytest.raises(TrendDivergedError, match='rolled back'):
        hit.add(feat, s.depths_mm[k], weight, s.times_s[k])
    assert hit.posterior is before
    _same_state(hit, clean)
    for i in range(k + 1, k + 12):  # the tracker goes on as if the fault never came
        hit.add(f[i], s.depths_mm[i], s.weights_g[i], s.times_s[i])
        clean.add(f[i], s.depths_mm[i], s.weights_g[i], s.times_s[i])
        _same_state(hit, clean)


def test_ordinary_session_never_trips_the_divergence_check(setup) -> None:
    """The threshold is far from real data: all 45 grasps of a bag, and a 3x heavy outlier."""
    model, s, f = setup
    tracker = TrendTracker(model)
    for i in range(len(s)):
        w = 3 * s.weights_g[i] if i == 30 else s.weights_g[i]
        tracker.add(f[i], s.depths_mm[i], w, s.times_s[i])
    assert tracker.posterior.n_grasps == len(s)


def test_worker_reports_the_rollback_and_keeps_its_last_good_state(setup) -> None:
    model, s, f = setup
    reports = ReportsLog()
    updates, errors = reports.updates, reports.errors
    tracker = LotTracker(model, TrackerConfig(), LotConfig(library=False))
    worker = TrendWorker(tracker, reports)
    reference = TrendTracker(model)
    worker.start()
    try:
        for i in range(8):
            if i == 4:
                worker.submit(LabelledItem(f[i], s.depths_mm[i], 999.0, s.times_s[i]))
                continue
            worker.submit(LabelledItem(f[i], s.depths_mm[i], s.weights_g[i], s.times_s[i]))
            reference.add(f[i], s.depths_mm[i], s.weights_g[i], s.times_s[i])
        assert worker.wait_idle(20.0)
    finally:
        worker.stop()
    assert len(errors) == 1 and isinstance(errors[0], TrendDivergedError)
    assert len(updates) == 7
    np.testing.assert_array_equal(worker.posterior.states, reference.posterior.states)
    mu, sigma = worker.posterior.predict(model, f[9], np.linspace(15, 45, 5), s.times_s[9])
    assert np.isfinite(mu).all() and np.all(sigma > 0)


@pytest.mark.ros
@pytest.mark.slow
def test_node_counts_the_rollback_keeps_serving_and_restarts_to_the_same_state(
    tmp_path: Path, setup
) -> None:
    _, s, _ = setup
    params = {'state_dir': str(tmp_path / 'state'), 'diagnostics_period_s': 0.2}
    cycles = [(i, s.weights_g[i]) for i in range(4)] + [(4, 999.0)] + [(5, s.weights_g[5])]
    with start_node(tmp_path, params) as node, cell_client() as c:
        c.wait_ready()
        for n, (i, grams) in enumerate(cycles):
            trends = len(c.trends)
            rows, _ = c.decide(c.image(s.images_mm[i], s.times_s[i]))
            assert np.isfinite(rows).all()
            c.pub_exec.publish(Float64(data=float(s.depths_mm[i])))
            c.weigh(grams)
            wait_until(lambda n=n: c.counter('labelled_grasps_total') == n + 1, WAIT_S, 'pairing')
            if grams == 999.0:
                wait_until(
                    lambda: c.counter('rejected.trend_update_rolled_back') == 1, WAIT_S, 'rollback'
                )
                assert len(c.trends) == trends  # no new trend/state for a rolled-back update
            else:
                wait_until(lambda t=trends: len(c.trends) == t + 1, WAIT_S, 'trend/state')
        live = c.trends[-1].copy()
        assert c.counter('trend_updates') == 5
        rows, _ = c.decide(c.image(s.images_mm[6], s.times_s[6]))
        assert np.isfinite(rows).all() and rows[:, 1].max() < 100.0
        node.popen.send_signal(signal.SIGKILL)
        node.wait(10.0)
    with start_node(tmp_path, params) as node, cell_client() as c:
        c.wait_ready()
        wait_until(lambda: c.counter('labelled_grasps_resumed') == 6, WAIT_S, 'resume')
        assert c.counter('rejected.trend_update_rolled_back') == 1  # refit skipped it again
        np.testing.assert_allclose(c.trends[-1], live, rtol=0, atol=1e-9)
        assert node.stop() == 0


def test_rollback_is_safe_while_another_thread_reads_the_posterior(setup) -> None:
    """Readers only ever see complete posteriors: before the fault or after a good update."""
    model, s, f = setup
    tracker = TrendTracker(model)
    seen: list[int] = []
    stop = threading.Event()

    def read() -> None:
        while not stop.is_set():
            post = tracker.posterior
            assert np.isfinite(post.states).all() and len(post.states) == post.n_grasps
            seen.append(post.n_grasps)

    reader = threading.Thread(target=read)
    reader.start()
    try:
        for i in range(12):
            w = 999.0 if i % 3 == 2 else s.weights_g[i]
            with contextlib.suppress(TrendDivergedError):
                tracker.add(f[i], s.depths_mm[i], w, s.times_s[i])
    finally:
        stop.set()
        reader.join()
    assert tracker.posterior.n_grasps == 8
    assert seen == sorted(seen) and max(seen) <= 8
