"""`trendid evaluate-lots --quick` runs end to end and writes a report with every key."""

from __future__ import annotations

import json
import math

import pytest
from quick_runs import GROUP, QuickRuns

from trendid_ros.core.sim import SimConfig
from trendid_ros.evaluation.lot_changes import DETECTORS, MODES, POLICIES
from trendid_ros.evaluation.lot_envs import novel_condition


@pytest.mark.xdist_group(GROUP)
def test_quick_run_writes_the_report_and_tables(quick_runs: QuickRuns) -> None:
    ran = quick_runs.quick('evaluate-lots', '--quick')  # the README's line (test/quick_runs.py)
    result, out = ran.result, ran.out
    assert result.returncode == 0 and out is not None, result.stderr
    report = json.loads(out.read_text())
    assert report['smoke'] is True and report['command'] == 'trendid evaluate-lots'
    rows = report['lot_change']
    assert set(rows) == set(MODES)
    for row in rows.values():
        assert row['pairs'] == 2 and math.isfinite(row['mae_after_g'])
    assert rows['announced']['mae_ratio_to_announced'] == 1.0
    assert rows['announced']['detected'] == 0 and rows['no_reset']['detected'] == 0
    fa = report['false_alarms']
    assert fa['grasps'] == 4 * 20 and all(m in fa for m in DETECTORS)
    for kind in ('recurring', 'unseen'):
        for p in POLICIES:
            assert 0.0 <= report['recurrence'][kind][p]['success_first'] <= 1.0
    assert report['recurrence']['unseen']['population']['library_picked'] == 0
    assert report['sensitivity'][0]['threshold'] == report['config']['lots']['threshold']
    assert all(isinstance(t['met'], bool) for t in report['targets'].values())
    text = out.with_suffix('.txt').read_text()
    assert 'SMOKE RUN' in text and 'detect_library' in text and 'targets' in text


def test_novel_conditions_are_away_from_the_prototypes() -> None:
    import numpy as np

    cfg = SimConfig()
    rng = np.random.default_rng(3)
    for material in cfg.materials:
        starts = np.array([c.start for c in cfg.material(material).conditions])
        side = starts.max(0) - starts.min(0)
        for _ in range(20):
            x = np.array(novel_condition(cfg, material, rng).start)
            assert np.min(np.max(np.abs(starts - x) / side, axis=1)) >= 0.3
