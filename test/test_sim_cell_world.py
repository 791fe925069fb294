"""``sim_cell`` serving the live node from a world file (the MuJoCo cell) over real DDS.

The node's model is trained here on a few sessions of the tiny world itself: a model of the
closed-form simulator has 64 mm regions and 10-50 mm depths, so the node rightly refuses the
tiny world's 30 mm images (the region-scale check); a model of the world states the world's
region, depth range and calibration, as a commissioning integrator's would.
"""

from __future__ import annotations

import functools
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from node_harness import REPO, WAIT_S, cell_client, start_node, start_sim_cell, wait_until

from trendid_ros.nodes.journal_sessions import JournalLots
from trendid_ros.nodes.monitor import CellMonitor
from trendid_ros.nodes.spinner import background_spinner

pytestmark = [pytest.mark.ros, pytest.mark.slow]

TINY = REPO / 'config' / 'worlds' / 'tiny.yaml'
GRASPS = 4


@functools.cache
def _world_model() -> Path:
    """An inputs-cnn model of 3 tiny-world sessions x 8 grasps (once per worker)."""
    import torch

    from trendid_ros.core.model import TrainConfig, select_and_train
    from trendid_ros.core.world import generate_world_dataset, load_world

    world = load_world(TINY).with_session(sessions_per_material=3, grasps_per_session=8)
    sessions = generate_world_dataset(world, jobs=1)
    path = Path(tempfile.mkdtemp(prefix='trendid_world_model_')) / 'tiny_world.pt'
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        tc = TrainConfig().quick()
        select_and_train(sessions, replace(tc, model=replace(tc.model, inputs='cnn'))).save(path)
    finally:
        torch.set_num_threads(threads)
    return path


def test_sim_cell_serves_the_node_from_a_world_file(tmp_path: Path) -> None:
    from trendid_ros.core.world import load_world

    world = load_world(TINY)
    lo, hi = world.session.depth_min_mm, world.session.depth_max_mm
    state = tmp_path / 'state'
    params = {'model_path': str(_world_model()), 'state_dir': str(state)}
    with background_spinner() as spinner:
        monitor = CellMonitor(context=spinner.context)
        spinner.add(monitor)
        spinner.start()
        with start_node(tmp_path, params) as node, cell_client() as c:
            c.wait_ready()
            wait_until(monitor.hears_node, WAIT_S, 'the monitor to hear the node')
            cell = start_sim_cell(
                tmp_path,
                {
                    'world_file': str(TINY),
                    'factory': 'f1',
                    'material': 'green_onion',
                    'seed': 7,
                    'grasps': GRASPS,
                    'min_subscribers': 2,
                },
            )
            assert cell.wait(WAIT_S) == 0, cell.log_text()
            assert 'tiny.yaml' in cell.log_text()  # the world's cell, not the closed-form one
            wait_until(lambda: c.counter('labelled_grasps_total') == GRASPS, WAIT_S, 'every grasp')
            assert c.counter('decisions') == GRASPS
            assert c.counter('rejected_total') == 0, c.diag
            wait_until(lambda: monitor.count() == GRASPS, WAIT_S, 'the monitor')
            recs = monitor.records
            assert all(lo <= r.executed_mm <= hi for r in recs)
            assert all(np.isfinite(r.weight_g) and r.weight_g >= 0 for r in recs)
            assert node.poll() is None
    sessions = list(JournalLots(state))
    assert [g for s in sessions for g in s.weights_g] == pytest.approx([r.weight_g for r in recs])
    assert [d for s in sessions for d in s.depths_mm] == pytest.approx(
        [r.executed_mm for r in recs]
    )
    assert all(s.images_mm.shape[1:] == (16, 16) for s in sessions)


def test_a_bad_world_file_ends_the_cell_naming_it(tmp_path: Path) -> None:
    bad = tmp_path / 'bad.yaml'
    bad.write_text(TINY.read_text().replace('f1:', 'f7:'))
    cell = start_sim_cell(tmp_path, {'world_file': str(bad), 'factory': 'f1'})
    assert cell.wait(WAIT_S) == 1
    assert 'bad.yaml' in cell.log_text() and 'f1' in cell.log_text()
