"""The demo's scores and table on runs whose numbers are worked out by hand."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from trendid_ros.core.sim import SimCell, SimConfig
from trendid_ros.demo.config import METHODS, Environment
from trendid_ros.demo.results import (
    LotNote,
    Run,
    Scores,
    lot_table,
    pack_table,
    run_compliance,
    summary,
    table,
)
from trendid_ros.demo.sim_check import first_mismatch, oracle_success, replay

ENV_A = Environment('f1', 'green_onion', 1)
ENV_B = Environment('f2', 'chili', 2)


def _run(env: Environment, method: str, weights: list[float], means: list[float]) -> Run:
    w = np.array(weights)
    return Run(
        env=env,
        method=method,
        chosen_mm=np.full(len(w), 30.0),
        depth_mm=np.full(len(w), 30.0),
        mean_g=np.array(means),
        std_g=np.full(len(w), 0.5),
        weight_g=w,
        expected_g=w - 0.1,
        trend_z=np.zeros((len(w), 2)) if method == 'trend' else np.zeros((0, 0)),
    )


def test_scores_pool_the_first_grasps_and_the_rest() -> None:
    # target 6 +- 0.75: in tolerance are 6.5, 5.5 (first two of A) and 6.0 (B's third)
    a = _run(ENV_A, 'trend', [6.5, 5.5, 8.0, 4.0], [6.0, 6.0, 6.0, 6.0])
    b = _run(ENV_B, 'trend', [3.0, 9.0, 6.0], [4.0, 8.0, 5.0])
    s = Scores.of([a, b], 6.0, 0.75, shots=2)
    assert s.grasps == 7
    assert s.success_first == pytest.approx(2 / 4)  # 6.5, 5.5 | 3, 9
    assert s.success_after == pytest.approx(1 / 3)  # 8, 4 | 6
    assert s.success == pytest.approx(3 / 7)
    assert s.mae_first_g == pytest.approx((0.5 + 0.5 + 1.0 + 1.0) / 4)
    assert s.mae_after_g == pytest.approx((2.0 + 2.0 + 1.0) / 3)
    assert s.oracle_mae_g == pytest.approx(0.1)
    short = Scores.of([b], 6.0, 0.75, shots=5)
    assert math.isnan(short.success_after) and math.isnan(short.mae_after_g)


def test_table_rows_per_environment_and_pooled() -> None:
    runs = [
        _run(ENV_A, 'trend', [6.0, 6.0, 6.0], [6.0, 6.5, 6.0]),
        _run(ENV_A, 'no_trend', [4.0, 4.0, 6.0], [6.0, 6.0, 6.0]),
        _run(ENV_B, 'trend', [6.0, 9.0, 6.0], [6.0, 6.0, 6.0]),
        _run(ENV_B, 'no_trend', [4.0, 4.0, 4.0], [6.0, 6.0, 6.0]),
    ]
    lines = table(runs, 6.0, 0.75, shots=2).splitlines()
    head = ['environment', 'model', '1-2', '3-3', 'all', '1-2', '3-3', 'oracle']
    assert lines[1].split() == head
    width = lines[1].index('model')
    names = [line[:width].strip() for line in lines[2:8]]
    assert names == [ENV_A.name, '', ENV_B.name, '', 'all 2 environments', '']
    values = [line[width:].split() for line in lines[2:8]]
    #            model       success 1-2, 3-3, all  MAE 1-2, 3-3  oracle
    assert values == [
        ['Trend', '1.00', '1.00', '1.00', '0.25', '0.00', '0.10'],
        ['no', 'Trend', '0.00', '1.00', '0.33', '2.00', '0.00', '0.10'],
        ['Trend', '0.50', '1.00', '0.67', '1.50', '0.00', '0.10'],
        ['no', 'Trend', '0.00', '0.00', '0.00', '2.00', '2.00', '0.10'],
        ['Trend', '0.75', '1.00', '0.83', f'{(0.5 + 3.0) / 4:.2f}', '0.00', '0.10'],
        ['no', 'Trend', '0.00', '0.50', '0.17', '2.00', '1.00', '0.10'],
    ]


def test_the_oracle_row_sits_under_each_environments_models() -> None:
    runs = [_run(e, m, [6.0, 6.0, 6.0], [6.0, 6.0, 6.0]) for e in (ENV_A, ENV_B) for m in METHODS]
    oracle = {ENV_A.name: np.array([True, False, True]), ENV_B.name: np.array([True, True, False])}
    lines = table(runs, 6.0, 0.75, shots=2, oracle=oracle).splitlines()
    rows = [line.split() for line in lines[2:11]]
    #             success 1-2, 3-3, all (no MAE: the oracle predicts E[w] itself)
    assert rows[2] == ['oracle', '0.50', '1.00', '0.67']
    assert rows[5] == ['oracle', '1.00', '0.00', '0.67']
    assert rows[8] == ['oracle', '0.75', '0.50', '0.67']  # pooled over both environments
    plain = table(runs, 6.0, 0.75, shots=2).splitlines()  # none given (a MuJoCo world)
    assert [line.split()[:1] for line in plain].count(['oracle']) == 0
    got = summary(runs, 6.0, 0.75, 2, oracle)['oracle_success']
    assert got[ENV_A.name] == pytest.approx({'first': 0.5, 'after': 1.0, 'all': 2 / 3})


def test_the_oracles_closed_loop_is_the_cells_own_and_repeatable() -> None:
    """The oracle's loop grasps the environment's cell from its start: the same grasps twice,
    and each depth the one the node's policy picks on the cell's true E[w] and noise."""
    sim = SimConfig()
    ok = oracle_success(ENV_A, sim, 12, 64)
    assert ok.dtype == np.bool_ and ok.shape == (12,)
    assert np.array_equal(ok, oracle_success(ENV_A, sim, 12, 64))
    cell, depths = ENV_A.cell(sim), np.linspace(sim.depth_min_mm, sim.depth_max_mm, 64)
    assert isinstance(cell, SimCell)
    for i in range(12):
        cell.observe()
        mu, sd = cell.expected_weight(depths), cell.noise_std(depths)
        cdf = np.vectorize(lambda x: 0.5 * (1.0 + math.erf(x / math.sqrt(2.0))))
        p_in = cdf((6.75 - mu) / sd) - cdf((5.25 - mu) / sd)
        assert ok[i] == (abs(cell.grasp(float(depths[np.argmax(p_in)])) - 6.0) <= 0.75)


def test_the_replayed_simulator_reproduces_a_cells_weights() -> None:
    sim = SimConfig()
    depths = np.array([12.0, 30.0, 48.0, 25.0])
    w1, e1 = replay(ENV_A, sim, depths)
    w2, e2 = replay(ENV_A, sim, depths)
    assert first_mismatch(w1, w2) is None and np.array_equal(e1, e2)
    assert np.all(np.abs(w1 - e1) < 5 * (sim.noise_floor_g + sim.noise_rel * e1))
    w3, _ = replay(ENV_A, sim, np.array([12.0, 31.0, 48.0, 25.0]))
    assert first_mismatch(w1, w3) == 1  # a different depth at grasp 2: a different weight


def test_lot_table_marks_detections_and_whether_a_recurring_lot_was_recognised() -> None:
    first = Environment('f1', 'green_onion', 1)
    new = Environment('f2', 'chili', 2)
    again = Environment('f1', 'green_onion', 3, condition=2, recurring=0)
    lot_a = LotNote(3, 'detected', 9.5, 2, 'cell:1.0', 'training:x')
    back = LotNote(4, 'detected', 8.25, 3, 'cell:2.0', 'cell:1.0')  # starts from env 1's lot
    runs = [
        _run(first, 'trend', [6.0] * 5, [6.0] * 5),
        replace(_run(new, 'trend', [6.0] * 5, [6.0] * 5), lots=(lot_a,)),
        replace(_run(again, 'trend', [6.0] * 5, [6.0] * 5), lots=(back,)),
        _run(new, 'no_trend', [6.0] * 5, [6.0] * 5),
    ]
    lines = lot_table(runs).splitlines()
    assert lines[2].split()[:8] == [
        new.name,
        'new',
        'detected',
        'at',
        'grasp',
        '3',
        '(score',
        '9.5,',
    ]
    assert 'started from training:x' in lines[2]
    assert lines[3].startswith(again.name) and 'recurring (env 1)' in lines[3]
    assert lines[3].endswith('started from cell:1.0: the lot of env 1, recognised')
    missed = replace(runs[2], lots=())
    assert (
        lot_table([runs[0], runs[1], missed]).splitlines()[3].endswith('not detected in 5 grasps')
    )
    other = replace(runs[2], lots=(replace(back, component='population'),))
    assert lot_table([runs[0], runs[1], other]).splitlines()[3].endswith(', not the lot of env 1')
    assert lot_table(runs[:1]) == ''  # one environment: no lot change to show


def test_pack_table_judges_each_run_by_the_average_quantity_rules() -> None:
    # Qn 6 g, T1 0.6 g, T2 1.2 g: [6.5, 6.5, 6.5] complies (give-away 8.3 %); [6.2, 5.3, 4.7]
    # has a mean of 5.4 g, two of three below 5.4 g, one below 4.8 g: fails every rule.
    runs = [
        _run(ENV_A, 'trend', [6.5, 6.5, 6.5], [6.0, 6.0, 6.0]),
        _run(ENV_A, 'no_trend', [6.2, 5.3, 4.7], [6.0, 6.0, 6.0]),
    ]
    lines = pack_table(runs, 6.0, 0.75).splitlines()
    assert 'T1 0.6 g, T2 1.2 g' in lines[0]
    width = lines[1].index('model')
    assert lines[2][width:].split() == ['Trend', '1.00', '3', '0', '0', '6.50', '8.3%', 'complies']
    assert lines[3][width:].split()[:8] == ['no', 'Trend', '0.67', '3', '2', '1', '5.40', '-10.0%']
    assert lines[3].endswith('does not comply: mean, tail, reject')
    c = run_compliance(runs[1], 6.0)
    assert (c.packs, c.below_t1, c.rejects, c.failed) == (3, 2, 1, ('mean', 'tail', 'reject'))
