"""Metric functions against hand-computed values; splits; report JSON."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from trendid_ros.core.metrics import (
    Scores,
    coverage,
    gaussian_nll,
    interval_halfwidth,
    linear_r2,
    mae,
    mean_std,
)
from trendid_ros.evaluation.harness import make_splits
from trendid_ros.evaluation.report import plain, write_report

Y = np.array([1.0, 2.0, 4.0])
MU = np.array([1.5, 2.0, 1.0])
SIGMA = np.array([1.0, 2.0, 1.0])


def test_mae_by_hand() -> None:
    # |1-1.5| + |2-2| + |4-1| = 0.5 + 0 + 3 = 3.5 over 3
    assert mae(Y, MU) == pytest.approx(3.5 / 3, abs=1e-15)


def test_nll_by_hand() -> None:
    c = 0.5 * math.log(2 * math.pi)
    per = [0.5 * 0.25 + c, 0.0 + math.log(2.0) + c, 0.5 * 9.0 + c]
    assert gaussian_nll(Y, MU, SIGMA) == pytest.approx(sum(per) / 3, abs=1e-12)


def test_nll_of_standard_normal_at_zero() -> None:
    # -log N(0 | 0, 1) = log(sqrt(2 pi)) = 0.918938533...
    assert gaussian_nll(np.zeros(1), np.zeros(1), np.ones(1)) == pytest.approx(
        0.9189385332046727, abs=1e-12
    )


def test_coverage_by_hand() -> None:
    # q = 1.6449: |r| = 0.5 (in), 0 (in), 3 (out)
    assert interval_halfwidth(0.9) == pytest.approx(1.6448536269514722, abs=1e-9)
    assert coverage(Y, MU, SIGMA) == pytest.approx(2 / 3, abs=1e-15)
    # the boundary counts as inside: |r| = q exactly
    q = interval_halfwidth(0.9)
    assert coverage(np.array([q]), np.zeros(1), np.ones(1)) == 1.0


def test_coverage_of_gaussian_samples_is_nominal() -> None:
    rng = np.random.default_rng(0)
    y = rng.standard_normal(200_000) * 3.0 + 5.0
    # binomial std of the estimate: sqrt(0.09 / 2e5) = 6.7e-4; 5 sigma
    assert coverage(y, np.full_like(y, 5.0), np.full_like(y, 3.0)) == pytest.approx(
        0.9, abs=0.0034
    )


def test_scores_and_bad_inputs() -> None:
    s = Scores.of(Y, MU, SIGMA)
    assert s.as_dict() == {
        'mae_g': mae(Y, MU),
        'nll': gaussian_nll(Y, MU, SIGMA),
        'coverage90': coverage(Y, MU, SIGMA),
    }
    with pytest.raises(ValueError, match='shape'):
        mae(Y, MU[:2])
    with pytest.raises(ValueError, match='positive'):
        gaussian_nll(Y, MU, np.zeros(3))
    with pytest.raises(ValueError, match='empty'):
        mae(np.zeros(0), np.zeros(0))


def test_mean_std_population() -> None:
    assert mean_std([1.0, 3.0]) == (2.0, 1.0)
    assert mean_std([4.0]) == (4.0, 0.0)


def test_linear_r2_exact_and_noise() -> None:
    rng = np.random.default_rng(1)
    x = rng.standard_normal((500, 2))
    y = np.column_stack([2 * x[:, 0] - x[:, 1] + 3, rng.standard_normal(500)])
    r2 = linear_r2(x, y)
    assert r2[0] == pytest.approx(1.0, abs=1e-12)
    # pure noise: in-sample R^2 of 3 parameters over 500 points is about 2/500
    assert 0.0 <= r2[1] < 0.03


def test_splits_disjoint_and_complete() -> None:
    splits = make_splits(20, 2, 10, seed=3)
    unseen = [i for s in splits for i in s.unseen]
    assert sorted(unseen) == list(range(20))
    for s in splits:
        assert len(s.unseen) == 2 and len(s.train) == 18
        assert set(s.train) | set(s.unseen) == set(range(20))
        assert not set(s.train) & set(s.unseen)
    assert len({s.seed for s in splits}) == 10
    assert make_splits(20, 2, 3, seed=3) == splits[:3]
    # more splits than disjoint sets: the permutation is redrawn, still valid
    assert len(make_splits(6, 2, 5, seed=0)) == 5
    with pytest.raises(ValueError, match='unseen'):
        make_splits(4, 4, 1, seed=0)


def test_report_is_strict_json_of_plain_floats(tmp_path: Path) -> None:
    report = {'a': np.float32(1.5), 'b': [np.int64(2), float('nan')], 'c': {'d': np.bool_(True)}}
    assert plain(report) == {'a': 1.5, 'b': [2, None], 'c': {'d': True}}
    out = tmp_path / 'sub' / 'r.json'
    write_report(out, report)
    assert json.loads(out.read_text()) == {'a': 1.5, 'b': [2, None], 'c': {'d': True}}
    with pytest.raises(TypeError, match='not JSON'):
        plain({'x': object()})


def test_refused_fits_are_counted_flagged_and_printed() -> None:
    """Two splits: 3 + 0 of 90 + 90 grasps refused for one ablation, none for trend."""
    import io

    from trendid_ros.evaluation.experiment import SplitResult, diverged_cell, print_split
    from trendid_ros.evaluation.harness import Split
    from trendid_ros.evaluation.run import refusals

    results = []
    for index, refused in enumerate((3, 0)):
        r = SplitResult(Split(index, (0,), (1, 2), index))
        r.rejected = {'trend': 0, 'ablation.no_beta': refused}
        r.labelled = {'trend': 90, 'ablation.no_beta': 90}
        r.scores = {5: {'trend': Scores(0.7, 1.2, 0.9)}}
        r.ablation = {'no_beta': Scores(1.0, 1.5, 0.9)}
        results.append(r)
    assert refusals(results, 'ablation.no_beta') == {
        'rejected_updates': 3,
        'refused_fraction': 3 / 180,
        'diverged': True,
    }
    assert refusals(results, 'trend')['diverged'] is False
    assert diverged_cell(results, 'abl:no_beta') == '3/180'
    assert diverged_cell(results, 'trend') == ''
    out = io.StringIO()
    print_split(results[0], 5, out)
    row = next(line for line in out.getvalue().splitlines() if line.startswith('abl:no_beta'))
    assert row.split()[-1] == '3/90' and 'diverged:' in out.getvalue()
