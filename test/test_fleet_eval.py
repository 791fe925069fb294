"""The fleet evaluation (`trendid evaluate-fleet`) at smoke size: it runs, its parts agree."""

from __future__ import annotations

import io
from dataclasses import replace

import pytest

from trendid_ros.evaluation.fleet_cold_start import (
    KINDS,
    POLICIES,
    FleetEvalConfig,
    run_fleet_evaluation,
    table,
)


@pytest.mark.slow
def test_fleet_evaluation_closes_every_lot_and_scores_each_policy() -> None:
    cfg = FleetEvalConfig().quick()
    cfg = replace(cfg, lots=replace(cfg.lots, eval=replace(cfg.lots.eval, splits=1)))
    printed = io.StringIO()
    report = run_fleet_evaluation(cfg, printed)
    assert report['config']['senders'] == 2 and report['smoke'] is True
    lots = sum(report['rows'][k]['fleet']['lots'] for k in KINDS)
    assert report['records_closed'] == lots  # every lot a sender met was closed and shared
    for k in KINDS:
        for p in POLICIES:
            r = report['rows'][k][p]
            assert 0.0 <= r['success_first'] <= 1.0 and r['mae_first_g'] >= 0.0
            assert r['lots'] == report['rows'][k]['fleet']['lots']
        assert report['rows'][k]['alone']['fleet_picked'] == 0  # heard nothing, picks none
    text = table(report)
    assert 'novel      fleet' in text and 'MAE 1-5 ratio' in text
    assert 'closed by 2 senders' in printed.getvalue() and text in printed.getvalue()
