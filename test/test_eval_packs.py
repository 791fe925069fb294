"""`trendid evaluate --quick`'s ``average_quantity`` section: every key, sane and consistent."""

from __future__ import annotations

import json
import math

import pytest
from quick_runs import GROUP, QuickRuns

PACK_METHODS = (
    'trend',
    'volume_density_sat',
    'volume_density',
    'autotune',
    'finetune',
    'physics_oracle',
)
TARGETS = (
    'topup_lots_comply',
    'topup_giveaway_pct',
    'topup_grasps_per_pack',
    'no_topup_giveaway_over_physics_oracle',
    'no_topup_giveaway_over_volume_density_sat',
    'topup_giveaway_over_volume_density_sat',
)


@pytest.mark.slow
@pytest.mark.xdist_group(GROUP)
def test_quick_evaluation_reports_the_packs_of_every_method(quick_runs: QuickRuns) -> None:
    ran = quick_runs.quick('evaluate', '--quick')
    result, out = ran.result, ran.out
    assert result.returncode == 0 and out is not None, result.stderr[-3000:]
    report = json.loads(out.read_text())
    section = report['average_quantity']
    rule = section['rule']
    assert (rule['nominal_g'], rule['t1_g'], rule['t1_source']) == (6.0, 0.6, 'annex_i')
    assert rule['topup_below_g'] == pytest.approx(5.4) and rule['topups'] == 2
    lots = rule['lots_per_method']
    assert lots == 2  # the smoke run's one split of two unseen environments
    for mode in ('no_topup', 'topup'):
        assert f'average quantity, {mode}' in result.stdout
        for name in PACK_METHODS:
            row = section[mode][name]
            assert row['lots'] == lots and row['packs'] == lots * rule['lot_packs'], (mode, name)
            assert 0 <= row['lots_comply'] <= lots
            failing = sum(v > 0 for v in row['failed'].values())
            assert (row['lots_comply'] == lots) <= (failing == 0), (mode, name)
            assert row['giveaway_g'] == pytest.approx(row['mean_g'] - 6.0, abs=1e-9)
            assert row['giveaway_pct'] == pytest.approx(100 * row['giveaway_g'] / 6.0)
            assert row['giveaway_pct_min'] <= row['giveaway_pct'] <= row['giveaway_pct_max']
            assert 0.0 <= row['below_t1_fraction'] <= 1.0 and row['rejects'] >= 0
            assert 0.0 <= row['lower_tail_coverage'] <= 1.0 and math.isfinite(row['mean_g'])
            grasps = row['grasps_per_pack']
            assert grasps == 1.0 if mode == 'no_topup' else 1.0 <= grasps <= 3.0, (mode, name)
    for name in TARGETS:
        target = report['targets'][f'average_quantity.{name}']
        assert math.isfinite(target['value']) and isinstance(target['met'], bool), name
    assert 'average_quantity.topup_giveaway_pct' in result.stdout
