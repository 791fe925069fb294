"""A new model into a running node: ``~/load_model``, the lifecycle path, refusals, kill -9.

Two quickly trained models of the same data (training seeds differ, so fingerprints and Trend
spaces do). Ground truth for a swap is a fresh node started with the new model on a copy of
the same state_dir: its Trend state (``trend/state``, to 1e-9) and lot library. The kill -9
case runs the node as a real process; the rest in the test process (test/node_in_process.py).
"""

from __future__ import annotations

import json
import shutil
import signal
import statistics
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from node_harness import (
    WAIT_S,
    CellClient,
    cell_client,
    log_on_failure,
    node_in_process,
    sim_images,
    start_node,
    tiny_model,
    wait_until,
)
from std_msgs.msg import Float64
from trendid_interfaces.msg import LotRecord as LotRecordMsg
from trendid_interfaces.srv import LoadModel

from trendid_ros.core.lots import LIBRARY_NAME, LotLibrary, model_fingerprint, read_library
from trendid_ros.core.model import GraspModel, ModelConfig
from trendid_ros.nodes import topics
from trendid_ros.nodes.fleet_link import FLEET_QOS, FLEET_TOPIC
from trendid_ros.nodes.journal import Journal

pytestmark = [pytest.mark.ros, pytest.mark.slow]

NODE = f'/{topics.NODE_NAME}'
TOL = 1e-9
FIRST, SECOND = 6, 5
"""Grasps of the lot that ends (announced), then of the current lot before the swap."""
PARAMS = {'fleet_min_grasps': 1, 'image_reliability': 'reliable'}


def _fp(path: Path) -> str:
    return model_fingerprint(GraspModel.load(path))


def _cycle(c: CellClient, image: np.ndarray, t_s: float, grams: float) -> None:
    n = c.counter('trend_updates')
    c.decide(c.image(image, t_s))
    c.weigh(grams)
    wait_until(lambda: c.counter('trend_updates') > n, WAIT_S, 'the Trend update')


def _two_lots(c: CellClient, images: list[np.ndarray], times: list[float]) -> None:
    """FIRST grasps, an announced lot change, SECOND grasps (the current lot)."""
    for i in range(FIRST):
        _cycle(c, images[i], times[i], 9.0 + 0.1 * i)
    c.reset()
    for i in range(FIRST, FIRST + SECOND):
        _cycle(c, images[i], times[i], 10.0 + 0.1 * i)


def _idle(c: CellClient, labelled: int) -> np.ndarray:
    """The newest Trend state once ``labelled`` grasps are counted and all are applied."""
    wait_until(
        lambda: (
            c.counter('labelled_grasps_total') == labelled
            and c.counter('trend_updates_pending') == 0
            and c.counter('grasps_in_lot') >= 0
        ),
        WAIT_S,
        f'{labelled} grasps applied',
    )
    n = c.counter('trend_updates')
    wait_until(lambda: c.counter('trend_updates') == n, WAIT_S, 'updates settled')
    return c.trends[-1].copy()


def _load(c: CellClient, path: Path | str) -> LoadModel.Response:
    client = getattr(c, '_load_client', None) or c.create_client(LoadModel, f'{NODE}/load_model')
    c._load_client = client  # type: ignore[attr-defined]
    return c._call(client, LoadModel.Request(model_path=str(path)))


def _records(state: Path) -> tuple[str, list[dict[str, object]]]:
    blob = json.loads((state / LIBRARY_NAME).read_text())
    return blob['fingerprint'], blob['records']


def _same_records(a: list[dict[str, object]], b: list[dict[str, object]]) -> None:
    assert [r['lot_id'] for r in a] == [r['lot_id'] for r in b]
    for x, y in zip(a, b, strict=True):
        for key in ('start_state', 'final_state', 'final_cov'):
            np.testing.assert_allclose(x[key], y[key], rtol=0, atol=TOL)
        assert (x['grasps'], x['t_start_s'], x['t_end_s']) == (
            y['grasps'],
            y['t_start_s'],
            y['t_end_s'],
        )


def _fresh(
    tmp_path: Path, state: Path, model: Path
) -> tuple[np.ndarray, dict[str, str], list[dict[str, object]]]:
    """Trend state, diagnostics and library file of a node just started on ``state``.

    The library is read while it runs (its stop closes the current lot into the file).
    """
    params = {**PARAMS, 'model_path': str(model), 'state_dir': str(state)}
    with node_in_process(tmp_path, params) as node, cell_client(beside=node) as c:
        c.wait_ready()
        wait_until(lambda: c.counter('labelled_grasps_resumed') >= 0, WAIT_S, 'diagnostics')
        records = _records(state)[1] if (state / LIBRARY_NAME).exists() else []
        return c.trends[-1].copy(), dict(c.diag), records


def test_load_model_refits_and_reseeds_as_a_fresh_node_and_shares_the_new_lots(
    tmp_path: Path,
) -> None:
    images, times = sim_images(FIRST + SECOND + 2)
    a, b = tiny_model(), tiny_model(1)
    fp_a, fp_b = _fp(a), _fp(b)
    assert fp_a != fp_b
    state, before, after = tmp_path / 'state', tmp_path / 'before', tmp_path / 'after'
    params = {**PARAMS, 'model_path': str(a), 'state_dir': str(state)}
    heard: list[LotRecordMsg] = []
    with (
        node_in_process(tmp_path, params) as node,
        cell_client(beside=node) as c,
        log_on_failure(node),
    ):
        c.create_subscription(LotRecordMsg, FLEET_TOPIC, heard.append, FLEET_QOS)
        c.wait_ready()
        assert c.diag['model_fingerprint'] == fp_a
        _two_lots(c, images, times)
        k = FIRST + SECOND
        c.decide(c.image(images[k], times[k]))  # decided under the old model, weighed after
        old = _idle(c, k)
        shutil.copytree(state, before)
        r = _load(c, b)
        assert r.success, r.message
        assert (r.fingerprint, r.refit_grasps, r.reseeded_lots, r.dropped_lots) == (
            fp_b,
            SECOND,
            1,
            0,
        ), r.message
        assert r.seeded_lots > 0 and r.swap_s > 0
        c.weigh(10.5)  # its features are recomputed under the new model
        new = _idle(c, k + 1)
        assert not np.allclose(new, old)
        assert c.diag['model_fingerprint'] == fp_b and c.diag['model'] == str(b)
        assert (c.diag['model_swaps'], c.diag['model_swaps_refused']) == ('1', '0')
        assert c.get_params('model_path') == {'model_path': str(b)}
        fingerprint, records = _records(state)
        assert fingerprint == fp_b and all(x['model_fingerprint'] == fp_b for x in records)
        assert [x['source'] for x in records].count('local') == 1
        wait_until(
            lambda: any(m.model_fingerprint == fp_b and m.cell == NODE for m in heard),
            WAIT_S,
            'the re-seeded lot on the fleet topic under the new fingerprint',
        )
        # The old fingerprint's records are another model's now.
        other = c.counter('fleet_lots_other_model')
        old_record = next(m for m in heard if m.model_fingerprint == fp_a)
        c.create_publisher(LotRecordMsg, FLEET_TOPIC, FLEET_QOS).publish(old_record)
        wait_until(
            lambda: c.counter('fleet_lots_other_model') > other, WAIT_S, 'the old lot refused'
        )
        shutil.copytree(state, after)
        assert node.stop() == 0

    # A fresh node with the new model on the state the swap left: the same Trend, same lots.
    trend, diag, _ = _fresh(tmp_path, after, b)
    np.testing.assert_allclose(trend, new, rtol=0, atol=TOL)
    assert diag['labelled_grasps_resumed'] == str(SECOND + 1)
    assert diag['lot_library_lots'] == str(len(records))
    # A fresh node with the new model on the state before the swap re-seeds the same library.
    _, diag, reseeded = _fresh(tmp_path, before, b)
    assert diag['lot_library'] == 'reseeded'
    assert diag['model_fingerprint'] == fp_b
    _same_records(reseeded, records)


class _Lifecycle:
    def __init__(self, c: CellClient) -> None:
        self._c = c
        self._change = c.create_client(ChangeState, f'{NODE}/change_state')

    def __call__(self, transition: int) -> None:
        req = ChangeState.Request(transition=Transition(id=transition))
        assert self._c._call(self._change, req).success, transition


def test_refusals_keep_the_old_model_and_the_lifecycle_path_equals_a_fresh_node(
    tmp_path: Path,
) -> None:
    from model_data import SMALL_SIM, random_model

    images, times = sim_images(FIRST + SECOND + 1)
    a, b = tiny_model(), tiny_model(1)
    volume = tmp_path / 'volume.pt'  # footprints differ between its factories: none to use
    cals = (SMALL_SIM.calibration('f1'), SMALL_SIM.calibration('f2'))
    random_model(ModelConfig(inputs='volume'), calibrations=cals).save(volume)
    state, before = tmp_path / 'state', tmp_path / 'before'
    params = {**PARAMS, 'model_path': str(a), 'state_dir': str(state)}
    with (
        node_in_process(tmp_path, params) as node,
        cell_client(beside=node) as c,
        log_on_failure(node),
    ):
        c.wait_ready()
        _two_lots(c, images, times)
        old = _idle(c, FIRST + SECOND)
        for path, why in ((tmp_path / 'none.pt', 'no such file'), (volume, 'footprint')):
            r = _load(c, path)
            assert not r.success and why in r.message, r.message
            assert r.fingerprint == _fp(a)
        k = FIRST + SECOND
        c.decide(c.image(images[k], times[k]))  # the old model serves on
        c.weigh(10.5)
        old = _idle(c, k + 1)
        assert c.diag['model_swaps_refused'] == '2' and 'refused' in c.diag['model_swap_last']
        (p,) = c.set_params(model_path=str(b))  # while configured: ~/load_model's job
        assert not p.successful and 'load_model' in p.reason
        shutil.copytree(state, before)
        life = _Lifecycle(c)
        life(Transition.TRANSITION_DEACTIVATE)
        life(Transition.TRANSITION_CLEANUP)
        (p,) = c.set_params(model_path=str(b))
        assert p.successful, p.reason
        n = len(c.trends)
        life(Transition.TRANSITION_CONFIGURE)
        life(Transition.TRANSITION_ACTIVATE)
        wait_until(lambda: len(c.trends) > n, WAIT_S, 'the refitted Trend')
        wait_until(lambda: c.diag.get('model_fingerprint') == _fp(b), WAIT_S, 'diagnostics')
        swapped = c.trends[-1].copy()
        assert not np.allclose(swapped, old)
        assert c.diag['lot_library'] == 'reseeded'
        _, records = _records(state)
        assert node.stop() == 0
    trend, _, reseeded = _fresh(tmp_path, before, b)
    np.testing.assert_allclose(trend, swapped, rtol=0, atol=TOL)
    _same_records(reseeded, records)


def test_images_are_answered_through_a_swap_and_the_gap_is_measured(tmp_path: Path) -> None:
    images, times = sim_images(FIRST + SECOND)
    params = {**PARAMS, 'model_path': str(tiny_model()), 'state_dir': str(tmp_path / 's')}
    with (
        node_in_process(tmp_path, params) as node,
        cell_client(beside=node) as c,
        log_on_failure(node),
    ):
        c.wait_ready()
        _two_lots(c, images, times)
        arrivals: list[float] = []
        c.create_subscription(
            Float64,
            topics.INSERTION_DEPTH,
            lambda _: arrivals.append(time.monotonic()),
            topics.EVENT_LISTENER_QOS,
        )
        wait_until(lambda: c.pub_image.get_subscription_count() > 0, WAIT_S, 'subscribed')
        stop, sent = threading.Event(), [0]
        t_last = times[-1]

        def stream() -> None:  # 20 Hz, newer stamps each time
            while not stop.is_set():
                sent[0] += 1
                i = sent[0] % len(images)
                c.pub_image.publish(c.image(images[i], t_last + 0.05 * sent[0]))
                time.sleep(0.05)

        streamer = threading.Thread(target=stream, daemon=True)
        streamer.start()
        wait_until(lambda: len(arrivals) >= 20, WAIT_S, 'decisions streaming')
        t0 = time.monotonic()
        r = _load(c, tiny_model(1))
        t1 = time.monotonic()
        n = len(arrivals)
        wait_until(lambda: len(arrivals) >= n + 20, WAIT_S, 'decisions after the swap')
        stop.set()
        streamer.join()
        assert r.success, r.message
        # none refused: the old model answers until the switch (the image QoS keeps the last 1,
        # so under load the node may skip a superseded image; that is not a refusal)
        answered = len(arrivals)
        wait_until(lambda: c.counter('decisions') >= answered, WAIT_S, 'diagnostics caught up')
        assert c.counter('rejected_total') == 0, c.diag
        during = [t for t in arrivals if t0 <= t <= t1]
        gaps = np.diff(arrivals)
        around = [g for g, t in zip(gaps, arrivals[1:], strict=True) if t0 - 1 <= t <= t1 + 1]
        print(
            f'\nswap {r.swap_s:.3f} s (request to switch, node), {t1 - t0:.3f} s (client); '
            f'{len(during)} decisions during it; largest gap between decisions within 1 s of '
            f'the swap {1e3 * max(around):.1f} ms, median gap {1e3 * statistics.median(gaps):.1f}'
            f' ms, images every 50 ms\n{r.message}'
        )
        assert node.stop() == 0


def test_kill_9_right_after_a_swap_request_loses_no_grasp_and_leaves_one_whole_library(
    tmp_path: Path,
) -> None:
    images, times = sim_images(FIRST + SECOND + 1)
    a, b = tiny_model(), tiny_model(1)
    fps = {_fp(a), _fp(b)}
    state = tmp_path / 'state'
    params = {**PARAMS, 'state_dir': str(state)}
    with start_node(tmp_path, params) as node, cell_client() as c, log_on_failure(node):
        c.wait_ready()
        _two_lots(c, images, times)
        client = c.create_client(LoadModel, f'{NODE}/load_model')
        assert client.wait_for_service(timeout_sec=WAIT_S)
        future = client.call_async(LoadModel.Request(model_path=str(b)))
        k = FIRST + SECOND
        c.decide(c.image(images[k], times[k]))  # answered while the swap runs, or after it
        c.weigh(10.5)
        wait_until(lambda: c.counter('labelled_grasps_total') == k + 1, WAIT_S, 'journaled')
        answered = future.done() and future.result().success
        outcome = (
            'swap answered' if answered else 'swap unanswered (killed mid-swap or just after)'
        )
        c.leave()  # before the kill (CellClient.leave says why); the swap goes on meanwhile
        node.popen.send_signal(signal.SIGKILL)
        assert node.wait(10.0) == -signal.SIGKILL
    assert Journal(state).report.grasps == FIRST + SECOND + 1
    fingerprint, records = read_library(state / LIBRARY_NAME)
    assert fingerprint in fps
    print(
        f'\nkill -9: {outcome}, library of the {"new" if fingerprint == _fp(b) else "old"} model'
    )
    assert len(LotLibrary.load(state / LIBRARY_NAME, fingerprint)) == len(records)
    for model in (a, b):  # restarted with either model: every labelled grasp refitted
        copy = tmp_path / f'restart_{model.stem}'
        shutil.copytree(state, copy)
        _, diag, _ = _fresh(tmp_path, copy, model)
        assert diag['labelled_grasps_resumed'] == str(SECOND + 1), diag
        assert diag['model_fingerprint'] == _fp(model)
        expected = 'file' if fingerprint == _fp(model) else 'reseeded'
        assert diag['lot_library'] == expected
        assert read_library(copy / LIBRARY_NAME)[0] == _fp(model)
