"""`trendid demo --world`: the two-model demo over DDS with its cells in the MuJoCo world.

On the tiny world (config/worlds/tiny.yaml: one factory, one material), one environment of a
few grasps per model. The models are trained here on a few sessions of the tiny world itself
(a closed-form model has other regions and depths: the node refuses the world's images), as
test/test_sim_cell_world.py does. The world has no E[w]: the demo checks every published
weight against the world replayed on the executed depths, and this test replays it again.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from node_harness import BIN

from helpers import REPO, alive, run_watching
from trendid_ros.cli.main import main
from trendid_ros.core.world import load_world
from trendid_ros.demo.config import DemoConfig, DemoError, Environment, world_envs

pytestmark = [pytest.mark.ros, pytest.mark.slow]

TINY = REPO / 'config' / 'worlds' / 'tiny.yaml'
GRASPS = 4


def _models(folder: Path) -> tuple[Path, Path]:
    """A quick inputs-cnn Trend model of 3 tiny-world sessions x 8 grasps, its no-Trend base."""
    import torch

    from trendid_ros.core.model import TrainConfig, select_and_train
    from trendid_ros.core.world import generate_world_dataset

    world = load_world(TINY).with_session(sessions_per_material=3, grasps_per_session=8)
    sessions = generate_world_dataset(world, jobs=1)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        tc = TrainConfig().quick()
        tc = replace(tc, model=replace(tc.model, inputs='cnn'))
        trend = select_and_train(sessions, tc)
        base = select_and_train(
            sessions, replace(tc, model=replace(tc.model, trend_dim=0)), base=trend
        )
    finally:
        torch.set_num_threads(threads)
    paths = folder / 'trend.pt', folder / 'no_trend.pt'
    trend.save(paths[0])
    base.save(paths[1])
    return paths


def test_demo_runs_on_the_tiny_world(tmp_path: Path) -> None:
    trend, no_trend = _models(Path(tempfile.mkdtemp(prefix='trendid_demo_world_')))
    out_dir = tmp_path / 'demo'
    cmd = [str(BIN / 'trendid'), 'demo', '--world', str(TINY), '--environments', '1']
    cmd += ['--grasps', str(GRASPS), '--period', '0', '--out', str(out_dir)]
    cmd += ['--model', str(trend), '--no-trend-model', str(no_trend)]
    code, out, err, children = run_watching(cmd)
    logs = '\n'.join(f'--- {f.name}:\n{f.read_text()[-3000:]}' for f in out_dir.glob('*.log'))
    assert code == 0, out + err + logs
    assert f'the MuJoCo world {TINY}' in out, out
    assert 'training the' not in out + err  # the given models

    # a host per model and a world sim_cell per run, none left behind
    cells = [c for c in children.values() if 'trendid_ros.nodes.sim_cell' in c]
    assert len(cells) == 2 and all('world_file:=' in c and 'tiny.yaml' in c for c in cells)
    assert {pid: c for pid, c in children.items() if alive(pid)} == {}
    for log in out_dir.glob('sim_cell_*.log'):
        assert 'tiny.yaml' in log.read_text()  # the world's cell, not the closed-form one

    # every weighed grasp is the world's at the executed depth (replayed here, one thread);
    # no E[w] in the world: the summary's oracle is null
    world = load_world(TINY)
    summary = json.loads((out_dir / 'demo.json').read_text())
    runs = summary['runs']
    assert [(r['environment'], r['method']) for r in runs] == [
        ('f1_green_onion_seed90000', 'trend'),
        ('f1_green_onion_seed90000', 'no_trend'),
    ]
    lo, hi = world.session.depth_min_mm, world.session.depth_max_mm
    for r in runs:
        g = {name: np.array(v, dtype=float) for name, v in r['grasps'].items()}
        assert len(g['weight_g']) == GRASPS
        assert np.all((g['depth_mm'] >= lo - 1e-6) & (g['depth_mm'] <= hi + 1e-6))
        env = Environment(r['factory'], r['material'], r['seed'], r['start_s'], r['condition'])
        cell = env.cell(DemoConfig().sim, world)
        replayed = []
        for depth in g['depth_mm']:
            cell.observe()
            replayed.append(cell.grasp(float(depth)))
        np.testing.assert_allclose(g['weight_g'], replayed, rtol=0, atol=1e-9)
        assert np.all(np.isnan(g['expected_g']))
    assert (out_dir / 'adaptation.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_demo_world_options_are_checked(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    world = load_world(TINY)
    # the tiny world has f1 green onion only: the demo's first and third environments
    assert world_envs(world) == (('f1', 'green_onion', -1), ('f1', 'green_onion', 0))
    with pytest.raises(DemoError, match='has 2 of the demo environments'):
        DemoConfig(environments=3, world=world).envs()
    out = tmp_path / 'demo'
    assert main(['demo', '--world', str(TINY), '--cells', '2', '--out', str(out)]) == 2
    assert '--world goes with the two-model demo only' in capsys.readouterr().err
    bad = tmp_path / 'bad.yaml'
    bad.write_text('patch: {sise_mm: [1, 2]}\n')
    assert main(['demo', '--world', str(bad), '--out', str(out)]) == 2
    assert 'bad.yaml.patch' in capsys.readouterr().err
    assert not out.exists()
