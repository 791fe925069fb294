"""`trendid evaluate --world`: the experiment on the MuJoCo world (evaluation/world_backend).

A smoke run on the tiny world (4 sessions x 12 grasps, one split, no ablations, closed-loop
runs of 5 grasps, every policy but ``fixed_depth``):
every method and policy of the report is there, finite, except the physics oracle the world
does not have and the policy not asked for (null, and the report says why). The figures of the
world are the full run's (docs/WORLD.md "What is left"), never this test's.
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import replace
from pathlib import Path

import pytest

from helpers import REPO
from trendid_ros.cli.main import main
from trendid_ros.core.world import WORLD_LATENT_NAMES, load_world
from trendid_ros.evaluation.config import EvalConfig
from trendid_ros.evaluation.experiment import METHODS, POLICIES, runs_closed_loop
from trendid_ros.evaluation.harness import Harness
from trendid_ros.evaluation.report import plain
from trendid_ros.evaluation.run import run_evaluation
from trendid_ros.evaluation.world_backend import NO_ORACLE, mujoco_world, world_sim

TINY = REPO / 'config' / 'worlds' / 'tiny.yaml'


def _tiny_world_file(folder: Path, sessions: int, grasps: int) -> Path:
    text = TINY.read_text()
    text = text.replace('sessions_per_material: 1', f'sessions_per_material: {sessions}')
    text = text.replace('grasps_per_session: 3', f'grasps_per_session: {grasps}')
    path = folder / 'tiny_eval.yaml'
    path.write_text(text)
    return path


def test_the_experiment_runs_on_the_tiny_world(tmp_path: Path) -> None:
    world = load_world(_tiny_world_file(tmp_path, 4, 12))
    base = EvalConfig()
    cfg = replace(
        base.quick(),
        sim=world_sim(world, base.sim),
        unseen_per_split=1,
        tune_unseen=1,
        shots=3,
        shots_sweep=(1, 3),
        ablations=(),
        inputs_ablation=(),
        ablation_splits=0,
        num_candidates=5,
        closed_loop_grasps=5,
        closed_loop_splits=1,
        closed_loop_policies=tuple(p for p in POLICIES if p != 'fixed_depth'),
    )
    assert (cfg.sim.depth_min_mm, cfg.sim.depth_max_mm) == (3.0, 10.0)  # the world's range
    out = io.StringIO()
    harness = Harness(mujoco_world(world, cache_dir=tmp_path / 'cache', floor_grasps=2))
    report = plain(run_evaluation(cfg, out, harness=harness))
    json.dumps(report, allow_nan=False)  # writable as the CLI writes it
    assert isinstance(report, dict)
    assert report['world']['physics_oracle'] == f'absent: {NO_ORACLE}'  # type: ignore[index]
    assert 'tiny' in report['world']['name']  # type: ignore[index]
    assert (report['splits'], report['closed_loop_splits']) == (1, 1)
    floor = report['world']['noise_floor']  # type: ignore[index]
    assert (floor['sessions'], floor['grasps'], floor['repeats']) == (1, 2, 3)
    assert len(floor['mean_g']) == len(floor['spread_g']) == 2
    assert all(math.isfinite(v) and v >= 0 for v in [*floor['mean_g'], *floor['spread_g']])
    assert math.isfinite(floor['noise_floor_g']) and math.isfinite(floor['weight_to_mean_mae_g'])
    assert 'noise floor (in place of the physics oracle)' in out.getvalue()
    methods = report['methods']
    assert isinstance(methods, dict) and set(methods) >= set(METHODS)
    for name in METHODS:
        values = [methods[name][k] for k in ('mae_g', 'nll', 'coverage90')]
        if name == 'physics_oracle':
            assert values == [None, None, None]
        else:
            assert all(isinstance(v, float) and math.isfinite(v) for v in values), name
    closed = report['closed_loop']
    assert isinstance(closed, dict) and set(closed) >= set(POLICIES)
    for name in POLICIES:
        rate = closed[name]['success_rate']
        if name in ('physics_oracle', 'fixed_depth'):
            assert rate is None, name
        else:
            assert isinstance(rate, float) and 0.0 <= rate <= 1.0, name
            assert math.isfinite(closed[name]['mae_to_target_g']), name
    assert 'MuJoCo world tiny' in out.getvalue()
    for part in ('train', 'unseen', 'unseen_refit'):  # keyed by the world's own factors
        r2 = report['latent_r2'][part]  # type: ignore[index]
        assert tuple(r2) == WORLD_LATENT_NAMES, part
    # the sessions are cached per world digest: a second harness reads them back
    assert len(list((tmp_path / 'cache').rglob('*.npz'))) == 4


def test_evaluate_world_options_are_checked(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / 'r.json'
    # the tiny world's one session cannot be split into training and unseen sessions
    assert main(['evaluate', '--world', str(TINY), '--quick', '--out', str(out)]) == 2
    assert 'unseen sessions per split must be 1..0' in capsys.readouterr().err
    # nor its 3 grasps a session hold 5 shots: refused before any work
    few = _tiny_world_file(tmp_path, 4, 3)
    assert main(['evaluate', '--world', str(few), '--quick', '--out', str(out)]) == 2
    assert 'shots must be 1..2' in capsys.readouterr().err
    bad = tmp_path / 'bad.yaml'
    bad.write_text('patch: {sise_mm: [1, 2]}\n')
    assert main(['evaluate', '--world', str(bad), '--out', str(out)]) == 2
    assert 'bad.yaml.patch' in capsys.readouterr().err
    assert main(['evaluate', '--world', str(TINY), '--jobs', '0', '--out', str(out)]) == 2
    capsys.readouterr()
    # the closed loop's subset: unknown policies and no split refused
    (tmp_path / 'ok').mkdir()
    args = [
        'evaluate',
        '--world',
        str(_tiny_world_file(tmp_path / 'ok', 4, 12)),
        '--out',
        str(out),
    ]
    assert main([*args, '--closed-loop-policies', 'trend,nope']) == 2
    assert "--closed-loop-policies: unknown ['nope']" in capsys.readouterr().err
    assert main([*args, '--closed-loop-splits', '-1']) == 2
    assert 'closed-loop splits must be >= 0' in capsys.readouterr().err
    # the paths not wired to a world refuse it and say why
    for command in ('evaluate-lots', 'evaluate-generalisation'):
        assert main([command, '--world', str(TINY), '--out', str(out)]) == 2
        err = capsys.readouterr().err
        assert '--world: refused' in err and "closed-form simulator's" in err, err
    assert not out.exists()


def test_the_closed_loop_subset_reaches_the_config(tmp_path: Path) -> None:
    from trendid_ros.cli import evaluate
    from trendid_ros.cli.main import build_parser

    world = load_world(_tiny_world_file(tmp_path, 4, 12))
    flags = ['--closed-loop-splits', '2', '--closed-loop-policies', 'trend, fixed_depth']
    args = build_parser().parse_args(
        ['evaluate', '--world', str(TINY), '--out', str(tmp_path / 'r.json'), *flags]
    )
    cfg = evaluate.config_from(args, world)
    assert cfg.closed_loop_splits == 2
    assert cfg.closed_loop_policies == ('trend', 'fixed_depth')
    assert (runs_closed_loop(cfg, 1), runs_closed_loop(cfg, 2)) == (True, False)
    assert runs_closed_loop(replace(cfg, closed_loop_splits=None), 4)  # default: every split
    assert not runs_closed_loop(replace(cfg, closed_loop_splits=0), 0)  # prequential only
