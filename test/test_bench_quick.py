"""`trendid bench --quick` end to end: every INTERFACE.md key, sane values, the table.

Figures are not asserted against their targets here (timings are not unit tests); only that
each benchmark ran, measured something positive and finite, and kept its own invariants.
"""

from __future__ import annotations

import json
import math

import pytest
from quick_runs import GROUP, QuickRuns

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.xdist_group(GROUP)]

KEYS = {
    'decision': ('p50_ms', 'p99_ms', 'naive_p99_ms', 'batched_p99_ms', 'batched_large_p99_ms'),
    'update': ('p50_ms', 'p99_ms', 'finetune_p99_ms', 'gain_p99_ms', 'warm_finetune_p99_ms'),
    'train': ('seconds', 'samples', 'epochs'),
    'replay': ('realtime_factor', 'labelled_grasps_sent', 'labelled_grasps_seen'),
    'node': ('rss_mb',),
    'fleet': ('rss_ratio', 'p99_ratio'),
    'cli': ('help_s', 'help_cpu_s'),
    'machine': ('cores', 'threads'),
    'world': ('grasp_wall_s', 'grasp_cpu_s', 'sim_grasp_cpu_ms', 'dataset_min_2_cores'),
}


@pytest.fixture(scope='module')
def quick(quick_runs: QuickRuns) -> tuple[dict, str]:
    ran = quick_runs.quick('bench', '--quick')  # the README's line (test/quick_runs.py)
    assert ran.result.returncode == 0 and ran.out is not None, ran.result.stderr[-3000:]
    return json.loads(ran.out.read_text()), ran.result.stdout


def test_report_has_every_interface_key_with_a_positive_finite_value(
    quick: tuple[dict, str],
) -> None:
    report, _ = quick
    for section, keys in KEYS.items():
        for key in keys:
            value = report[section][key]
            assert isinstance(value, float), (section, key, value)
            assert math.isfinite(value) and value > 0, (section, key, value)
    assert isinstance(report['machine']['torch_version'], str)


def test_every_number_is_finite(quick: tuple[dict, str]) -> None:
    report, _ = quick
    for section, values in report.items():
        if isinstance(values, dict):
            for key, value in values.items():
                if isinstance(value, float):
                    assert math.isfinite(value), (section, key)


def test_benchmarks_keep_their_invariants(quick: tuple[dict, str]) -> None:
    report, _ = quick
    d, u, r = report['decision'], report['update'], report['replay']
    assert d['candidates'] == 64
    assert (d['image_width'], d['image_height']) == (64, 64)
    assert (d['large_image_width'], d['large_image_height']) == (640, 480)
    assert d['volume'] == 1  # the decision rows compute footprint volumes ...
    assert d['large_mm_per_px'] == pytest.approx(d['mm_per_px'] * 64 / 480)  # at each scale
    assert d['naive_max_abs_diff_g'] < 1e-3  # the naive paths compute the same prediction
    assert d['p50_ms'] <= d['p99_ms'] and u['p50_ms'] <= u['p99_ms']
    assert u['updates'] == 2 * 45 and u['finetune_updates'] == 45
    assert u['warm_finetune_updates'] == 2 * (45 - 5)  # every grasp after the M = 5 shots
    assert d['batched_ratio_p99'] == pytest.approx(d['p99_ms'] / d['batched_p99_ms'])
    assert d['large_ratio_p99'] == pytest.approx(d['large_p99_ms'] / d['p99_ms'])
    assert 0 <= u['finetune_reached'] <= 1
    assert r['labelled_grasps_sent'] == 45  # one pass over a 45-grasp session
    assert r['labelled_grasps_seen'] == r['labelled_grasps_sent']
    assert report['train']['samples'] == 4 * 45
    assert report['node']['peak_rss_mb'] >= report['node']['rss_mb']
    assert report['quick'] is True
    f = report['fleet']
    assert (f['one']['cells'], f['many']['cells'], f['many_multi']['cells']) == (1, 3, 3)
    assert f['many']['pooled_answered'] >= 3 * f['many']['answered'] * 0.8  # every cell answers


def test_table_shows_each_target_with_pass_or_miss(quick: tuple[dict, str]) -> None:
    report, stdout = quick
    names = [c['name'] for c in report['checks']]
    assert len(names) == 15 and 'trendid --help (slowest command)' in names  # 12, --help,
    # and the MuJoCo world's grasp and data set (bench/world.py)
    for c in report['checks']:
        line = next(ln for ln in stdout.splitlines() if ln.startswith(c['name']))
        assert line.rstrip().endswith('pass' if c['passed'] else 'MISS'), line
    assert 'QUICK run' in stdout and 'torch' in stdout
