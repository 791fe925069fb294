"""Parameters: declared with descriptors, refused with a reason at start and at run time."""

from __future__ import annotations

import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml
from node_harness import (
    BIN,
    REPO,
    cell_client,
    node_in_process,
    sim_images,
    start_node,
    tiny_model,
)

from trendid_ros.core.average_quantity import tolerable_negative_error
from trendid_ros.core.packs import PackConfig
from trendid_ros.nodes.params import FIELDS, NodeParams, pack_config, problems

MODEL_RANGE = (10.0, 50.0)


def test_problems_checks_ranges_choices_and_depth_order() -> None:
    ok = NodeParams()
    assert problems(ok, MODEL_RANGE) == {}
    assert 'tolerance_g' in problems(ok.replace(tolerance_g=-1.0))
    assert 'tolerance_g' in problems(ok.replace(tolerance_g=math.nan))
    assert 'num_candidates' in problems(ok.replace(num_candidates=1))
    assert 'policy' in problems(ok.replace(policy='greedy'))
    bad = problems(ok.replace(depth_min_mm=30.0, depth_max_mm=20.0), MODEL_RANGE)
    assert 'must be <' in bad['depth_max_mm']
    far = problems(ok.replace(depth_max_mm=80.0), MODEL_RANGE)
    assert 'trained depth range' in far['depth_max_mm']
    assert problems(ok.replace(depth_max_mm=51.0), MODEL_RANGE) == {}  # within the 5% margin
    assert 'lot_change_threshold' in problems(ok.replace(lot_change_threshold=0.0))
    assert 'lot_change_threshold' in problems(ok.replace(lot_change_threshold=math.inf))
    assert problems(ok.replace(lot_change_threshold=3.0, lot_detection=False)) == {}


def test_problems_refuses_pack_parameters_with_reasons() -> None:
    ok = NodeParams(policy='average_quantity', pack_max_topups=2, tolerable_negative_error_g=0.5)
    assert problems(ok) == {}
    bad = problems(NodeParams(tolerable_negative_error_g=6.0))
    assert (
        'must be < target_weight_g (6.0), or 0 for the Annex I table'
        in bad['tolerable_negative_error_g']
    )
    assert (
        'outside [1e-06, 0.02]'
        in problems(NodeParams(quantity_tail_bound=0.025))['quantity_tail_bound']
    )
    assert 'pack_max_topups' in problems(NodeParams(pack_max_topups=11))
    assert 'pack_topup_t1_fraction' in problems(NodeParams(pack_topup_t1_fraction=1.5))
    assert 'pack_timeout_s' in problems(NodeParams(pack_timeout_s=0.0))
    assert 'pack_topup_probability' in problems(NodeParams(pack_topup_probability=0.0))
    assert 'pack_mean_buffer_t1' in problems(NodeParams(pack_mean_buffer_t1=-0.1))


def test_the_pack_rule_is_the_pack_parameters() -> None:
    """Every pack parameter reaches the rule; the defaults are the rule's own."""
    assert pack_config(NodeParams()) == PackConfig(tolerable_negative_error(6.0, 0.0))
    p = NodeParams(
        quantity_tail_bound=0.01,
        pack_max_topups=2,
        pack_topup_t1_fraction=0.5,
        pack_topup_probability=0.1,
        pack_mean_buffer_t1=0.0,
        pack_timeout_s=12.0,
    )
    c = pack_config(p)
    assert (c.tail_bound, c.max_topups, c.topup_t1_fraction) == (0.01, 2, 0.5)
    assert (c.topup_probability, c.mean_buffer_t1, c.timeout_s) == (0.1, 0.0, 12.0)


def test_params_yaml_matches_the_declared_parameters() -> None:
    raw = yaml.safe_load((REPO / 'config' / 'params.yaml').read_text())
    node = raw['/**/grasp_weight_predictor']['ros__parameters']
    assert set(node) <= set(FIELDS)
    for name, value in node.items():
        if name not in ('model_path', 'depth_min_mm', 'depth_max_mm'):
            assert value == getattr(NodeParams(), name), name
    assert '/**/sim_cell' in raw


@pytest.mark.ros
@pytest.mark.slow
def test_runtime_changes_are_checked_and_refusals_keep_the_old_value(tmp_path: Path) -> None:
    images, times = sim_images(6)
    with node_in_process(tmp_path) as node, cell_client(beside=node) as c:
        c.wait_ready()
        (r,) = c.set_params(target_weight_g=9.5)
        assert r.successful
        assert c.get_params('target_weight_g') == {'target_weight_g': 9.5}
        refusals = {
            'tolerance_g': -1.0,
            'target_weight_g': math.nan,
            'num_candidates': 1,
            'policy': 'greedy',
            'depth_max_mm': 5.0,  # below depth_min_mm
            'depth_min_mm': 200.0,  # beyond the model's range
            'model_path': '/elsewhere.pt',  # configured: ~/load_model's job
            'scale_msg_type': 'wrench',  # read-only
        }
        before = c.get_params(*refusals)
        for name, value in refusals.items():
            (r,) = c.set_params(**{name: value})
            assert not r.successful, name
            assert r.reason, name
        (r,) = c.set_params(num_candidates='many')  # wrong type
        assert not r.successful and 'type' in r.reason.lower()
        assert c.get_params(*refusals) == before
        # Both depth bounds at once: checked together.
        results = c.set_params(depth_min_mm=20.0, depth_max_mm=30.0, num_candidates=11)
        assert all(r.successful for r in results)
        rows, _ = c.decide(c.image(images[0], times[0]))
        assert rows.shape == (11, 3)
        np.testing.assert_allclose(rows[:, 0], np.linspace(20.0, 30.0, 11))
        # explore: random depths in range
        (r,) = c.set_params(policy='explore')
        assert r.successful
        depths = [c.decide(c.image(images[i], times[i]))[1] for i in range(1, 6)]
        assert all(20.0 <= d <= 30.0 for d in depths) and len(set(depths)) > 1
        assert node.poll() is None
        assert 'parameter change refused' in node.log_text()


@pytest.mark.ros
@pytest.mark.slow
def test_bad_start_values_stop_the_node_with_a_reason_and_exit_1() -> None:
    model = f'model_path:={tiny_model()}'
    cases = {  # parameter: (its bad start values, words the message must hold)
        'tolerance_g': (['tolerance_g:=-3.0'], 'tolerance_g = -3.0 is outside [0.01, 1000.0]'),
        'num_candidates': (['num_candidates:=1'], 'num_candidates = 1 is outside [2, 1024]'),
        'policy': (['policy:=greedy'], "policy = 'greedy' is not one of max_in_tolerance"),
        'target_weight_g': (['target_weight_g:=abc'], "'abc' is a string, expected a double"),
        'depth_max_mm': (
            ['depth_min_mm:=40.0', 'depth_max_mm:=20.0'],
            'depth_min_mm (40.0) must be < depth_max_mm (20.0)',
        ),
    }
    runs = {  # all at once: each is mostly interpreter start-up
        name: subprocess.Popen(
            [
                str(BIN / 'grasp_weight_node'),
                '--ros-args',
                '-p',
                model,
                *(a for v in values for a in ('-p', v)),
            ],
            text=True,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        for name, (values, _) in cases.items()
    }
    for name, p in runs.items():
        _, err = p.communicate(timeout=120)
        assert p.returncode == 1, (name, err)
        assert f'cannot start: parameter {name} refused: ' in err, (name, err)
        assert cases[name][1] in err, (name, err)
        assert 'Traceback' not in err, (name, err)


@pytest.mark.ros
def test_params_file_starts_the_node(tmp_path: Path) -> None:
    extra = ['--params-file', str(REPO / 'config' / 'params.yaml')]
    with start_node(tmp_path, {}, extra) as node, cell_client() as c:
        c.wait_ready()
        assert c.get_params('policy') == {'policy': 'max_in_tolerance'}
        assert node.poll() is None


@pytest.mark.ros
def test_unusable_model_file_exits_non_zero_with_a_clear_error(tmp_path: Path) -> None:
    data = tiny_model().read_bytes()
    (tmp_path / 'damaged.pt').write_bytes(data[: len(data) // 2])
    cases = {
        'unset': ([], 'model_path is empty'),
        **{
            kind: (['--ros-args', '-p', f'model_path:={tmp_path / kind}.pt'], f'{kind}.pt')
            for kind in ('missing', 'damaged')
        },
    }
    runs = {  # all at once: each is mostly interpreter start-up
        kind: subprocess.Popen(
            [str(BIN / 'grasp_weight_node'), *args],
            text=True,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        for kind, (args, _) in cases.items()
    }
    for kind, p in runs.items():
        _, err = p.communicate(timeout=60)
        assert p.returncode == 1, (kind, err)
        assert 'cannot start' in err and cases[kind][1] in err, (kind, err)
        assert 'Traceback' not in err, (kind, err)
