"""`trendid evaluate --quick` end to end: a report with every interface key, and figures."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from quick_runs import GROUP, QuickRuns

from trendid_ros.cli.main import main

OURS = ('trend', 'trend_tuned', 'trend_ekf', 'trend_ekf_gain', 'trend_gain')
COMPETITORS = (
    'no_trend',
    'finetune',
    'autotune',
    'trend_autotune',
    'rls_affine',
    'context_only',
    'volume_density',
    'volume_density_sat',
)
METHODS = (*OURS, 'static_trend', *COMPETITORS, 'hindsight_trend', 'physics_oracle')
POLICIES = (*OURS, *COMPETITORS, 'fixed_depth', 'physics_oracle')
TUNED = (*OURS[1:], *COMPETITORS[1:])


def _finite(x: object) -> bool:
    return isinstance(x, float) and math.isfinite(x)


@pytest.mark.slow
@pytest.mark.xdist_group(GROUP)
def test_quick_evaluation_writes_every_interface_key(quick_runs: QuickRuns) -> None:
    ran = quick_runs.quick('evaluate', '--quick')  # the README's line (test/quick_runs.py)
    result, out = ran.result, ran.out
    assert result.returncode == 0 and out is not None, result.stderr[-3000:]
    assert 'summary over 1 split(s), M = 5' in result.stdout
    report = json.loads(out.read_text())
    for name in METHODS:
        for key in ('mae_g', 'nll', 'coverage90'):
            assert _finite(report['methods'][name][key]), (name, key)
        assert 0.0 <= report['methods'][name]['coverage90'] <= 1.0
    forgetting = report['forgetting']
    assert forgetting['trend_max_abs_change_g'] == 0.0
    assert _finite(forgetting['finetune_train_mae_change_g'])
    for policy in POLICIES:
        closed = report['closed_loop'][policy]
        rate = closed['success_rate']
        assert _finite(rate) and 0.0 <= rate <= 1.0, policy
        assert _finite(closed['cv']) and closed['cv'] > 0, policy
        assert _finite(closed['giveaway_g']) and closed['giveaway_g'] >= 0, policy
        assert 0.0 <= closed['underfill_rate'] <= 1.0, policy
    for name in TUNED:  # every tuned method says what was picked on the training sessions
        assert _finite(report['tuning']['0'][name]['inner_nll']), name
    for name in ('volume_density', 'volume_density_sat'):  # and its population density
        assert report['tuning']['0'][name]['prior_rho_g_cm3'] > 0, name
    assert _finite(report['tuning']['0']['volume_density_sat']['capacity_cm3'])
    for row in (
        *(report['methods'][m] for m in ('trend', 'context_only', 'hindsight_trend')),
        *report['ablation'].values(),
    ):  # refused Trend fits are counted and flagged, never hidden
        assert row['diverged'] == (row['rejected_updates'] > 0)
        assert 0.0 <= row['refused_fraction'] <= 1.0
    assert 'diverged' in result.stdout  # the tables' column
    assert report['smoke_run'].startswith('SMOKE RUN') and 'SMOKE RUN' in result.stdout
    for name in OURS:
        assert f'{name}_vs_competitors.mae_over_best' in report['targets'], name
    assert len(report['by_depth']['edges_mm']) == 4
    assert all(len(report['by_depth'][m]) == 3 for m in METHODS[:-2])
    assert report['splits'] == 1 and report['shots'] == 5
    assert set(report['sweep']) == {'1', '3', '5', '10'}
    assert set(report['few_shot']) == {'1', '3', '5', '10', 'scored_from_grasp'}
    assert set(report['train_fit']) == {'trend', 'no_trend'}
    assert 'targets (M = shots)' in result.stdout
    assert set(report['ablation']) == {
        'per_sample_ids',
        'no_beta',
        'no_gamma',
        'no_zeta',
        'no_z_noise',
        'law_no_residual',
        'law_no_trend_in_c',
    }
    assert set(report['inputs']) == {'auto', 'cnn', 'volume', 'both', 'law'}
    for name, row in report['inputs'].items():
        for key in ('mae_g', 'nll', 'coverage90', 'hindsight_mae_g', 'hindsight_nll'):
            assert _finite(row[key]) and _finite(row[f'{key}_std']), (name, key)
        assert row['splits'] == 1 and row['train_s'] > 0, name
    assert report['inputs']['auto']['mae_g'] == report['methods']['trend']['mae_g']  # the same
    assert 'model inputs' in result.stdout and 'in:volume' in result.stdout
    # the main model's inputs were picked on the split's training sessions, and said so
    selection = report['selection']['0']
    pick = selection['candidates'][selection['chosen']]
    nll = [c['held_out_nll'] for c in selection['candidates']]
    assert pick['held_out_nll'] == min(nll) and len(nll) == 3  # quick: volume, both, law
    assert selection['inner_sessions'] + len(selection['held_out']) == 6  # 8 less 2 unseen
    assert 'model inputs: selected inputs' in result.stdout
    if pick['cnn_noise_std'] == 0.0:  # the pick is that fixed row, trained again: the same
        assert report['inputs'][pick['inputs']]['mae_g'] == report['inputs']['auto']['mae_g']
    assert set(report['latent_r2']['train']) == {'moisture', 'packing', 'particle_mm'}
    assert report['machine']['cores'] >= 1 and report['timings']['total_s'] > 0
    # the oracle knows the truth: it must beat every learnt method; volume x density computes
    # the base cell's own volume, so over the smoke run's 40 grasps it is within their noise
    # the same holds for the law head (inputs law) fitted in hindsight to the scored grasps
    oracle = report['methods']['physics_oracle']['mae_g']
    volume = ('volume_density', 'volume_density_sat')
    if pick['inputs'] == 'law':
        volume = (*volume, 'hindsight_trend')
    assert all(oracle < report['methods'][m]['mae_g'] for m in METHODS[:-1] if m not in volume)
    assert all(oracle < 1.2 * report['methods'][m]['mae_g'] for m in volume)
    for figure in report['figures'].values():  # as given on the command line: from its cwd
        assert (quick_runs.root / figure).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert set(report['figures']) == {'trend_space', 'adaptation'}


def test_bad_options_are_usage_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = str(tmp_path / 'r.json')
    assert main(['evaluate', '--out', out, '--shots', '50']) == 2
    assert 'shots must be 1..44' in capsys.readouterr().err
    assert main(['evaluate', '--out', out, '--splits', '0']) == 2
    assert 'splits' in capsys.readouterr().err
    assert main(['evaluate', '--out', out, '--threads', '0']) == 2
    assert '--threads must be >= 1' in capsys.readouterr().err


def test_unwritable_report_fails_before_the_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    blocker = tmp_path / 'file'
    blocker.write_text('')
    assert main(['evaluate', '--quick', '--out', str(blocker / 'r.json')]) == 1
    captured = capsys.readouterr()
    assert f'cannot write the evaluation report {blocker / "r.json"}' in captured.err
    assert 'split 0' not in captured.out
