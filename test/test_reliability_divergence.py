"""Numerical faults: a diverging Trend update is rolled back exactly, reported, and survived.

Two faults that pass every input check: a weight of 999 g (max_weight_g is 1000) on a cell
whose grasps weigh about 10 g, and a labelled grasp on a finite but absurd image (32FC1 at
3e35 m, features of order 1e37). Without a rollback the first sends the Trend to z ~ 5 and
predictions to 9x the truth for the rest of the window, the second sends z to 1e34 and every
prediction to 0 until a reset. A third fault passes the loss check: a posterior that leaves
the range the model was trained on (an environment 10x denser than any: z chases it 5
trained spans beyond the range; an estimator with no curvature on the newest velocity:
z sd ~ 10^3 and predictions of 10^4 g); the tracker refuses it as a rollback too. Core
level: the tracker raises TrendDivergedError and is left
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
from worker_reports_log import ReportsLog

from trendid_ros.bagio.reader import read_session
from trendid_ros.core.lots import LotConfig, LotTracker
from trendid_ros.core.model import (
    BoundsConfig,
    GraspModel,
    TrackerConfig,
    TrainConfig,
    TrendOutOfRangeError,
    TrendTracker,
    fit_trend,
    select_and_train,
)
from trendid_ros.core.model.errors import TrendDivergedError
from trendid_ros.core.session import Session
from trendid_ros.core.sim import SimConfig, generate_dataset
from trendid_ros.evaluation.config import ABLATIONS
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
            c.execute(float(s.depths_mm[i]))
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
        c.leave()  # before the kill (CellClient.leave says why)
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


def test_an_impossible_environment_is_refused_and_predictions_stay_in_range(setup) -> None:
    """From grasp 10 the cell weighs 10x what the simulator made (no trained material is that
    dense): the updates that would carry z beyond the trained range's margin are rolled back
    and counted, every posterior the tracker shows stays within it, and so do its
    predictions; unbounded, the same tracker sends z 5 trained spans beyond the range."""
    model, s, f = setup
    heavy = np.where(np.arange(len(s)) >= 10, 10.0, 1.0) * s.weights_g
    bounded, free = TrendTracker(model), TrendTracker(model, TrackerConfig(bounds=None))
    bounds = bounded.bounds
    assert bounds is not None and bounds.low is not None
    margin = bounds.cfg.margin
    refused = 0
    for i in range(len(s)):
        free.add(f[i], s.depths_mm[i], heavy[i], s.times_s[i])
        before = bounded.posterior
        try:
            bounded.add(f[i], s.depths_mm[i], heavy[i], s.times_s[i])
        except TrendOutOfRangeError as e:
            assert 'left the trained range' in str(e) and 'rolled back' in str(e)
            assert isinstance(e, TrendDivergedError)  # what the node counts as a rollback
            assert bounded.posterior is before
            refused += 1
        assert bounds.excess(bounded.posterior).mean_spans <= margin
    assert refused >= 15  # of the 35 heavy grasps
    assert bounded.rollbacks == {'out_of_range': refused, 'diverged': 0, 'failed': 0}
    assert bounded.posterior.n_grasps == len(s) - refused
    assert bounds.excess(free.posterior).mean_spans > margin + 1.0  # the fault is real
    depths = np.linspace(10.0, 50.0, 5)
    t_next = s.times_s[-1] + 30.0
    mu, sigma = bounded.posterior.predict(model, f[-1], depths, t_next)
    mu_free, _ = free.posterior.predict(model, f[-1], depths, t_next)
    assert np.isfinite(mu).all() and np.all(sigma > 0)
    assert mu.max() < 0.5 * mu_free.max()


@pytest.fixture(scope='module')
def no_beta() -> tuple[GraspModel, Session]:
    """The ``no_beta`` ablation model, trained quickly, and an unseen simulated session."""
    torch.set_num_threads(1)
    data = generate_dataset(SimConfig(sessions_per_material=2, grasps_per_session=30))
    return select_and_train(data[:3], ABLATIONS['no_beta'](TrainConfig().quick())), data[3]


def test_an_estimator_without_curvature_is_refused_not_predicted_from(no_beta) -> None:
    """With beta = 0 nothing bounds the newest velocity: its Laplace variance is ~1/ridge and
    predictions from it are thousands of grams off. Bounded, the tracker refuses those
    posteriors (counted) and predicts from the population prior: errors of grams."""
    model, s = no_beta
    f = model.features(s.images_mm, s.calibration)
    errors: dict[bool, list[float]] = {True: [], False: []}
    trackers = {True: TrendTracker(model), False: TrendTracker(model, TrackerConfig(bounds=None))}
    for bounded, tracker in trackers.items():
        for i in range(len(s)):
            if i:
                mu, _ = tracker.posterior.predict(model, f[i], [s.depths_mm[i]], s.times_s[i])
                errors[bounded].append(abs(float(mu[0]) - s.weights_g[i]))
            try:
                tracker.add(f[i], s.depths_mm[i], s.weights_g[i], s.times_s[i])
            except TrendOutOfRangeError as e:
                assert 'z variance' in str(e)
    bounded = trackers[True]
    refused = bounded.rollbacks['out_of_range']
    assert refused >= 15 and bounded.posterior.n_grasps == len(s) - refused
    assert trackers[False].rollbacks['out_of_range'] == 0
    assert np.mean(errors[False]) > 100.0  # the 10^4 g rows, in miniature
    assert np.mean(errors[True]) < 2 * s.weights_g.std() + 1.0
    with pytest.raises(TrendOutOfRangeError, match='z variance'):
        fit_trend(model, f, s.depths_mm, s.weights_g, s.times_s, bounds=BoundsConfig())
    post = fit_trend(model, f, s.depths_mm, s.weights_g, s.times_s)  # unbounded: returned
    assert np.sqrt(post.cov[2:, 2:].max()) > 100.0
