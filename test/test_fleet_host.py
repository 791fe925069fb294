"""fleet_host: several namespaced cells in one process, one model, over real DDS."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest
from fleet_harness import fleet_client, start_host
from node_harness import WAIT_S, log_on_failure, sim_images, tiny_model, wait_until

from trendid_ros.core.model import GraspModel, TrackerConfig, TrendTracker
from trendid_ros.nodes.fleet_host import SharedModels, check_cells, parse_cells
from trendid_ros.nodes.grasp_weight_node import NodeStartError

CELLS = ['cell1', 'cell2', 'cell3']


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize('executor', ['per_cell', 'multi'])
def test_cells_answer_on_their_own_topics_with_their_own_trend(
    tmp_path: Path, executor: str
) -> None:
    """Each cell answers on its own topics, learns alone, journals in state_root/<cell>, and
    a lot one cell closes reaches the others in the same process over /fleet/lots."""
    images, times = sim_images(6)
    state = tmp_path / 'state'
    extra = [
        '-p',
        'diagnostics_period_s:=0.2',
        '-p',
        f'executor:={executor}',
        '-p',
        f'state_root:={state}',
        '-p',
        'fleet_min_grasps:=3',
    ]
    with (
        start_host(tmp_path, CELLS, extra) as host,
        fleet_client(CELLS) as client,
        log_on_failure(host),
    ):
        client.wait_ready()
        assert 'with 1 model copy' in host.log_text()
        assert f'executor {executor}' in host.log_text()
        for i, cell in enumerate(CELLS):
            client.decide(cell, images[i], times[i])
        assert all(len(client.depths[c]) == 1 for c in CELLS)  # no cell answered another's
        start = {c: client.trends[c][-1].copy() for c in CELLS}
        for k in range(3):
            depth = client.decide('cell2', images[3 + k], times[3 + k])
            client.grasp('cell2', depth, 7.5 + 0.1 * k)
        wait_until(lambda: client.counter('cell2', 'labelled_grasps_total') == 3, WAIT_S, 'grasps')
        wait_until(lambda: len(client.trends['cell2']) > 3, WAIT_S, "cell2's Trend updates")
        assert not np.allclose(client.trends['cell2'][-1], start['cell2'])
        for cell in ('cell1', 'cell3'):  # their Trend never moved
            assert client.counter(cell, 'labelled_grasps_total') == 0
            assert all(np.array_equal(t, start[cell]) for t in client.trends[cell])
        journals = {c: (state / c / 'journal.jsonl').read_text() for c in CELLS}
        assert journals['cell2'].count('\n') >= 3 > journals['cell1'].count('\n')
        assert client.reset('cell2').success  # closes cell2's 3-grasp lot: shared in-process
        for cell in ('cell1', 'cell3'):
            wait_until(
                lambda cell=cell: client.counter(cell, 'fleet_lots_added') == 1, WAIT_S, cell
            )
        assert host.stop() == 0


@pytest.mark.ros
def test_a_bad_cell_list_is_refused_with_the_reason(tmp_path: Path) -> None:
    with start_host(tmp_path, ['cell1', '9lives']) as host:
        assert host.wait(WAIT_S) == 1
        assert "'9lives' is not a ROS namespace token" in host.log_text()


@pytest.mark.ros
def test_an_unknown_executor_is_refused(tmp_path: Path) -> None:
    with start_host(tmp_path, ['cell1'], ['-p', 'executor:=fastest']) as host:
        assert host.wait(WAIT_S) == 1
        assert "parameter executor 'fastest' is not one of" in host.log_text()


def test_cell_names_parse_and_check() -> None:
    assert parse_cells('cell1, cell2,cell3') == CELLS
    assert parse_cells("['cell1', 'cell2', 'cell3']") == CELLS
    for bad, why in (('', 'empty'), ('a,b,a', 'a named more than once'), ('a/b', 'not a ROS')):
        with pytest.raises(NodeStartError, match=why):
            check_cells(parse_cells(bad) if bad else [])


def test_shared_models_load_one_copy_per_checkpoint(tmp_path: Path) -> None:
    models = SharedModels()
    link = tmp_path / 'same.pt'
    link.symlink_to(tiny_model())
    assert models(str(tiny_model())) is models(str(link))
    assert models.loaded == 1
    with pytest.raises(NodeStartError, match='no such file'):
        models(str(tmp_path / 'missing.pt'))


def test_concurrent_cells_on_one_model_compute_what_one_cell_alone_does() -> None:
    """Decisions and Trend updates of 4 cells in 4 threads on one model equal serial ones.

    Same machine, same batch shapes: the only difference is concurrency, so the results must
    agree to float rounding (1e-9 g; they are equal in practice).
    """
    model = GraspModel.load(tiny_model())
    images, times = sim_images(12, seed=11)
    depths = np.linspace(model.config.depth_min_mm, model.config.depth_max_mm, 16)

    def cell(out: list[np.ndarray], offset: int) -> None:
        tracker = TrendTracker(model, TrackerConfig())
        for k in range(len(images)):
            i = (k + offset) % len(images)
            feat = model.features(images[i][None])[0]
            mu, sigma = tracker.posterior.predict(model, feat, depths, times[k])
            out.append(np.concatenate([mu, sigma]))
            tracker.add(feat, float(depths[i % len(depths)]), 5.0 + 0.1 * i, times[k])
        out.append(np.asarray(tracker.posterior.Z))

    serial: list[list[np.ndarray]] = []
    for offset in range(4):
        serial.append([])
        cell(serial[-1], offset)
    parallel: list[list[np.ndarray]] = [[] for _ in range(4)]
    threads = [threading.Thread(target=cell, args=(parallel[k], k)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for s, p in zip(serial, parallel, strict=True):
        assert len(s) == len(p)
        for a, b in zip(s, p, strict=True):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
