"""The shared CLI options: one ``--threads`` rule, defaults equal to the configs', a light parser.

The parser is built without torch, numpy, rclpy or the evaluation (``trendid --help`` answers at
once), so a default a config holds is a literal in the CLI; these tests hold every such literal
to the config it mirrors, and the parser to the standard library.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import pytest
import torch

from trendid_ros.cli import options
from trendid_ros.cli.main import build_parser, main

THREADED = {
    'evaluate': ['--out', '/nonexistent/r.json'],
    'evaluate-lots': ['--out', '/nonexistent/r.json'],
    'evaluate-fleet': ['--out', '/nonexistent/r.json'],
    'evaluate-generalisation': ['--out', '/nonexistent/r.json'],
    'spread': ['--out', '/nonexistent/r.json'],
    'train': ['--sim', '--out', '/nonexistent/m.pt'],
    'validate': ['/nonexistent', '--candidate', '/nonexistent/a.pt', '--current', '/no/b.pt'],
}
"""Every subcommand that runs torch, with the fewest arguments it parses."""


def test_every_torch_subcommand_has_threads() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    have = {n for n, p in sub.choices.items() if any(a.dest == 'threads' for a in p._actions)}
    assert have == set(THREADED)


@pytest.mark.parametrize('name', sorted(THREADED))
def test_threads_below_one_is_refused_before_any_work(
    name: str, capsys: pytest.CaptureFixture[str]
) -> None:
    for bad in ('0', '-2'):
        assert main([name, *THREADED[name], '--threads', bad]) == 2
        err = capsys.readouterr().err
        assert err == f'trendid {name}: --threads must be >= 1, got {bad}\n', err


@pytest.mark.parametrize('name', sorted(THREADED))
def test_threads_defaults_to_one(name: str) -> None:
    assert build_parser().parse_args([name, *THREADED[name]]).threads == 1


def test_apply_threads_sets_torch() -> None:
    before = torch.get_num_threads()
    try:
        options.apply_threads(argparse.Namespace(threads=2))
        assert torch.get_num_threads() == 2
        options.apply_threads(argparse.Namespace(threads=1))
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


HEAVY = ('torch', 'numpy', 'matplotlib', 'rclpy', 'rosbags', 'mujoco', 'tqdm')
"""Packages the parser must not load (nor trendid_ros.evaluation, .nodes, .demo, .bench)."""


def test_building_the_parser_imports_no_heavy_module() -> None:
    code = (
        'import json, sys\n'
        'from trendid_ros.cli.main import build_parser\n'
        'build_parser()\n'
        'print(json.dumps(sorted(sys.modules)))\n'
    )
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=True)
    loaded = json.loads(done.stdout)
    tops = {m.split('.')[0] for m in loaded}
    assert not tops & set(HEAVY), sorted(tops & set(HEAVY))
    ours = [m for m in loaded if m.startswith('trendid_ros.')]
    layers = {m.split('.')[1] for m in ours}
    assert layers <= {'cli', 'core'}, sorted(layers)
    assert [m for m in ours if m.startswith('trendid_ros.core')] <= [
        'trendid_ros.core',
        'trendid_ros.core.scale',
    ]


def _args(argv: list[str]) -> argparse.Namespace:
    return build_parser().parse_args(argv)


def test_sim_and_train_defaults_are_the_configs() -> None:
    from trendid_ros.cli import evaluate, simulate, train
    from trendid_ros.core.model import TrainConfig
    from trendid_ros.core.model.config import INPUT_CHOICES
    from trendid_ros.core.sim import MATERIALS, PHYSICS_VARIANTS, SimConfig

    sim = SimConfig()
    assert evaluate.PHYSICS_VARIANTS == PHYSICS_VARIANTS
    assert PHYSICS_VARIANTS[0] == sim.physics_variant
    assert tuple(sorted(MATERIALS)) == simulate.MATERIALS
    a = _args(['simulate', '--out', 'x'])
    assert (a.sessions, a.grasps, a.seed) == (None, None, None)  # DEFAULTS, or a world file's
    d = simulate.DEFAULTS
    assert (d['sessions'], d['grasps'], d['seed'], a.factories, a.image_size) == (
        sim.sessions_per_material,
        sim.grasps_per_session,
        sim.seed,
        sim.n_factories,
        sim.image_px,
    )
    assert (tuple(a.materials), a.physics_variant) == (sim.materials, sim.physics_variant)
    assert train.INPUT_CHOICES == INPUT_CHOICES
    a = _args(['train', '--sim', '--out', 'm.pt'])
    assert train.train_config(a) == TrainConfig()
    assert (a.seed, a.sessions, a.grasps) == (
        sim.seed,
        sim.sessions_per_material,
        sim.grasps_per_session,
    )


def test_evaluation_defaults_are_the_configs() -> None:
    from trendid_ros.cli import (
        evaluate,
        evaluate_fleet,
        evaluate_generalisation,
        evaluate_lots,
        spread,
    )
    from trendid_ros.evaluation.config import EvalConfig
    from trendid_ros.evaluation.fleet_cold_start import FleetEvalConfig
    from trendid_ros.evaluation.generalisation import GeneralisationConfig
    from trendid_ros.evaluation.lot_changes import LotEvalConfig
    from trendid_ros.evaluation.spread import SpreadConfig

    out = ['--out', 'r.json']
    assert evaluate.config_from(_args(['evaluate', *out])) == EvalConfig()
    e = EvalConfig()
    assert {
        'splits': e.splits,
        'shots': e.shots,
        'ablation_splits': e.ablation_splits,
        'seed': e.seed,
        'sim_seed': e.sim.seed,
    } == evaluate.DEFAULTS
    assert evaluate_lots.config_from(_args(['evaluate-lots', *out])) == LotEvalConfig()
    assert evaluate_lots.DEFAULTS['splits'] == LotEvalConfig().eval.splits
    assert evaluate_fleet.config_from(_args(['evaluate-fleet', *out])) == FleetEvalConfig()
    assert evaluate_fleet.DEFAULTS['splits'] == FleetEvalConfig().lots.eval.splits
    g = _args(['evaluate-generalisation', *out])
    assert evaluate_generalisation.config_from(g) == GeneralisationConfig()
    s = SpreadConfig()
    assert {'train_seeds': s.train_seeds, 'seed_splits': s.seed_splits} == spread.DEFAULTS


def test_node_side_defaults_are_the_configs() -> None:
    from trendid_ros.bagio import TopicConfig
    from trendid_ros.cli import bag_topics, record_inputs, replay, report, train, validate
    from trendid_ros.core.roi import Roi
    from trendid_ros.evaluation.promotion import ValidateConfig
    from trendid_ros.nodes.bag_replayer import ReplayConfig
    from trendid_ros.nodes.params import NodeParams
    from trendid_ros.shift_report import DEFAULT_WINDOW

    t = TopicConfig()
    assert {
        'image': t.image,
        'executed_depth': t.executed_depth,
        'weight': t.weight,
        'scale_msg_type': t.scale_msg_type,
        'roi': t.roi,
    } == bag_topics.DEFAULTS
    n = NodeParams()
    assert {
        'last': ValidateConfig().last,
        'target_g': n.target_weight_g,
        'tol_g': n.tolerance_g,
        'candidates': n.num_candidates,
        'min_grasps': record_inputs.ReadOptions.min_grasps,
    } == validate.DEFAULTS
    assert train.DEFAULTS['min_grasps'] == record_inputs.ReadOptions.min_grasps
    assert {
        'wait': ReplayConfig.discovery_timeout_s,
        'max_rejected': ReplayConfig.max_rejected_in_a_row,
    } == replay.DEFAULTS
    assert report.DEFAULT_WINDOW == DEFAULT_WINDOW
    a = _args(['train', '--sim', '--out', 'm.pt'])
    assert a.roi == Roi()


def test_demo_defaults_are_the_configs() -> None:
    from trendid_ros.cli import demo
    from trendid_ros.demo.config import ENVIRONMENTS, DemoConfig
    from trendid_ros.demo.fleet_show import FLEET_LOTS, MIN_GRASPS, FleetDemoConfig
    from trendid_ros.demo.plant_show import PlantDemoConfig

    d, f, p = DemoConfig(), FleetDemoConfig(), PlantDemoConfig()
    assert {
        'demo': {
            'environments': d.environments,
            'of': len(ENVIRONMENTS),
            'grasps': d.grasps,
            'period_s': d.period_s,
            'seed': d.seed,
        },
        'fleet': {
            'lots': len(FLEET_LOTS),
            'grasps': f.grasps,
            'min_grasps': MIN_GRASPS,
            'seed': f.seed,
        },
        'plant': {
            'cells': p.cells,
            'lots': p.lots,
            'after': p.after,
            'grasps': p.grasps,
            'seed': p.seed,
        },
    } == demo.DEFAULTS
    assert f.lots == len(FLEET_LOTS)
