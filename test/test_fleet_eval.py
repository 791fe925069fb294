"""The fleet evaluation and `trendid demo --cells N` (smoke size: it runs, its parts agree)."""

from __future__ import annotations

from pathlib import Path

import pytest

from helpers import run, script
from trendid_ros.core.evaluation.fleet import KINDS, POLICIES
from trendid_ros.demo.fleet import run_fleet_demo


@pytest.mark.slow
def test_fleet_demo_runs_three_cells_and_writes_its_figure(tmp_path: Path) -> None:
    lines: list[str] = []
    result = run_fleet_demo(3, tmp_path, lines.append, quick=True)
    report = result.report
    assert report['config']['senders'] == 2 and report['smoke'] is True
    lots = sum(report['rows'][k]['fleet']['lots'] for k in KINDS)
    assert report['records_closed'] == lots  # every lot a sender met was closed and shared
    for k in KINDS:
        for p in POLICIES:
            r = report['rows'][k][p]
            assert 0.0 <= r['success_first'] <= 1.0 and r['mae_first_g'] >= 0.0
            assert r['lots'] == report['rows'][k]['fleet']['lots']
        assert report['rows'][k]['alone']['fleet_picked'] == 0  # heard nothing, picks none
    assert result.files['figure'].read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert 'novel      fleet' in result.table and 'MAE 1-5 ratio' in result.table
    assert any('closed by 2 senders' in line for line in lines)


def test_demo_refuses_fewer_than_two_cells(tmp_path: Path) -> None:
    r = run([script('trendid'), 'demo', '--cells', '1', '--out', str(tmp_path)], timeout=60)
    assert r.returncode == 2 and '--cells needs at least 2' in r.stderr
