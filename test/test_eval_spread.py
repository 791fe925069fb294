"""`trendid spread`: the new gripper is inside the training span, and a smoke run's report."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from helpers import run, script
from trendid_ros.core.sim import GRIPPERS
from trendid_ros.evaluation.harness import Harness
from trendid_ros.evaluation.spread import (
    SEED_METHODS,
    SHAPE_METHODS,
    SpreadConfig,
    _shape_unseen,
    shape_gripper,
)


def test_new_gripper_is_the_midpoint_of_the_training_span() -> None:
    g = shape_gripper()
    for field in ('length_mm', 'width_mm', 'efficiency', 'capacity_mm3'):
        values = [getattr(x, field) for x in GRIPPERS]
        assert getattr(g, field) == pytest.approx(0.5 * (min(values) + max(values)))
        assert min(values) <= getattr(g, field) <= max(values)
    assert g not in GRIPPERS
    assert g.capacity_mm3 == pytest.approx(112500.0)  # 75000..150000 mm^3


def test_shape_sessions_deal_the_new_gripper_a_round_share() -> None:
    cfg = SpreadConfig().quick()
    sessions = _shape_unseen(cfg, Harness(), shape_gripper())
    names = [s.name.split('_')[0] for s in sessions]
    assert len(sessions) == 2 * cfg.shape_sessions_per_material
    assert names.count('f4') == 2  # one round of f1..f4 per material
    assert set(names) == {'f1', 'f2', 'f3', 'f4'}


def test_bad_options_are_refused() -> None:
    with pytest.raises(ValueError, match='train_seeds'):
        SpreadConfig(train_seeds=0)
    with pytest.raises(ValueError, match='seed_splits'):
        SpreadConfig(seed_splits=6)


@pytest.mark.slow
def test_quick_spread_writes_every_interface_key(tmp_path: Path) -> None:
    out = tmp_path / 'spread.json'
    result = run([script('trendid'), 'spread', '--quick', '--out', str(out)], timeout=400)
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads(out.read_text())
    assert report['smoke_run'].startswith('SMOKE RUN')
    seeds = report['seeds']
    assert seeds['train_seeds'] == 2 and seeds['seed_offsets'] == [0, 100]
    for name in SEED_METHODS:
        m = seeds['methods'][name]
        assert len(m['nll_seeds']) == 2
        assert m['nll'] == pytest.approx(sum(m['nll_seeds']) / 2)
        assert m['mae_g_seed_std'] >= 0 and math.isfinite(m['nll_split_std'])
    shape = report['shape']
    assert shape['sessions'] == {'f4': 2, 'known': 6}
    for group in ('f4', 'known'):
        for name in SHAPE_METHODS:
            assert math.isfinite(shape[group][name]['mae_g']) and shape[group][name]['nll'] > 0
    assert len(shape['by_depth']['f4']['trend']) == 3
    draws = shape['draws']
    assert list(draws) == ['11', '12'] and draws['12']['f4_sessions'] == 2
    assert draws['11']['f4'] == shape['f4']  # the first draw is the main one
