"""`trendid evaluate-generalisation`: every documented key, folds and perturbations as stated.

The quick run is a smoke run (its figures are not results): it must write every key of the
contract (docs/INTERFACE.md, "Reports") with finite numbers. The folds and the perturbed
calibration are checked against the simulator's session facts and the config.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from trendid_ros.cli.main import main
from trendid_ros.core.sim import PHYSICS_VARIANTS, SimConfig, generate_dataset
from trendid_ros.evaluation.generalisation import (
    METHODS,
    GeneralisationConfig,
    GeneralisationConfigError,
    folds_of,
    layer_mm,
    perturbed,
)

QUICK = GeneralisationConfig().quick()
ROW = ('mae_g', 'nll', 'coverage90')
"""Keys of every method of a row."""
TINY = SimConfig(sessions_per_material=3, grasps_per_session=4)
"""Six short sessions over 3 factories and 3 conditions per material."""


def _finite(tree: object, where: str = '') -> None:
    """Every number in the report tree is finite (a NaN is written as null)."""
    assert tree is not None, f'{where} is null'
    if isinstance(tree, dict):
        for k, v in tree.items():
            _finite(v, f'{where}.{k}')
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            _finite(v, f'{where}[{i}]')
    elif isinstance(tree, float):
        assert math.isfinite(tree), where


def _row(row: dict[str, object], methods: tuple[str, ...] = METHODS) -> None:
    for m in methods:
        got = row[m]
        assert isinstance(got, dict), m
        assert set(ROW) <= set(got), m


@pytest.mark.slow
def test_quick_run_writes_every_documented_key(tmp_path: Path) -> None:
    out = tmp_path / 'gen.json'
    assert main(['evaluate-generalisation', '--quick', '--out', str(out)]) == 0
    report = json.loads(out.read_text())
    assert out.with_suffix('.txt').read_text().startswith('SMOKE RUN')
    assert report['smoke_run'] is True and report['shots'] == QUICK.shots
    phys = report['physics_variants']
    assert set(phys) == set(PHYSICS_VARIANTS)
    for row in phys.values():
        _row(row)
        for k in ('trend_over_cnn_mae', 'train_sessions', 'unseen_sessions', 'seconds'):
            assert k in row
        assert row['inputs'] == 'both'
    for key, names in (('factory', ('f1', 'f2', 'f3')), ('condition', ('0', '1', '2', '3'))):
        held = report['held_out'][key]
        assert set(held['folds']) == {f'{key}_{n}' for n in names}
        for fold in held['folds'].values():
            _row(fold)
            assert fold['train_sessions'] + fold['unseen_sessions'] == 8
        _row(held['pooled'])
        _row(held['in_distribution'])
        assert held['in_distribution']['unseen_sessions'] >= 1
        assert held['trend_over_in_distribution_mae'] > 0
    cal = report['calibration']
    _row(cal['reference'], ('trend', 'volume_density_sat'))
    assert set(cal['perturbed']) == set(QUICK.perturbations)
    assert set(QUICK.perturbations) == {
        'footprint_x0.8',
        'footprint_x1.2',
        'floor_-20pct',
        'floor_+20pct',
    }
    for row in cal['perturbed'].values():
        _row(row, ('trend', 'volume_density_sat'))
        assert {'trend_mae_change', 'volume_density_sat_mae_change'} <= set(row)
    assert cal['max_abs_trend_mae_change'] >= 0 and cal['mean_layer_mm'] > 0
    scaling = report['data_scaling']
    assert set(scaling['rows']) == {str(k) for k in QUICK.scaling_sessions}
    for row in scaling['rows'].values():
        _row(row)
    targets = report['targets']
    assert {f'trend_over_cnn_mae.{v}' for v in PHYSICS_VARIANTS} | {
        'lofo_over_in_distribution_mae',
        'calibration_max_abs_mae_change',
    } == set(targets)
    for t in targets.values():
        assert set(t) == {'value', 'at_most', 'met'}
    for k in ('physics_variants_s', 'held_out_s', 'calibration_s', 'data_scaling_s', 'total_s'):
        assert report['timings'][k] > 0
    assert 'machine' in report and 'config' in report
    _finite(report)


def test_leave_one_out_trains_on_no_session_of_the_held_out_value() -> None:
    data = generate_dataset(TINY)
    for key in ('factory', 'condition'):
        folds = folds_of(data, key)
        assert set(folds) == {s.facts[key] for s in data}
        for value, (train, held) in folds.items():
            assert held and train
            assert all(data[i].facts[key] == value for i in held)
            assert all(data[i].facts[key] != value for i in train)
            assert sorted(train + held) == list(range(len(data)))


def test_perturbed_calibration_is_what_the_config_says() -> None:
    session = generate_dataset(TINY)[0]
    cal = session.calibration
    assert cal is not None
    layer = layer_mm(session)
    spread = 3 * TINY.relief_std_mm
    assert TINY.layer_mm[0] - spread < layer < TINY.layer_mm[1] + spread
    moved = {}
    for name, (footprint, floor) in QUICK.perturbations.items():
        bad = perturbed(session, footprint, floor).calibration
        assert bad is not None
        moved[name] = bad
        assert bad.footprint_length_mm == pytest.approx(cal.footprint_length_mm * footprint)
        assert bad.footprint_width_mm == pytest.approx(cal.footprint_width_mm * footprint)
        assert bad.floor_mm == pytest.approx(cal.floor_mm + floor * layer)
        assert bad.mm_per_px == cal.mm_per_px and bad.surface_ref == cal.surface_ref
    assert moved['footprint_x0.8'].footprint_length_mm == pytest.approx(
        0.8 * cal.footprint_length_mm
    )
    assert moved['footprint_x1.2'].footprint_width_mm == pytest.approx(
        1.2 * cal.footprint_width_mm
    )
    assert moved['floor_-20pct'].floor_mm == pytest.approx(cal.floor_mm - 0.2 * layer)
    assert moved['floor_+20pct'].floor_mm == pytest.approx(cal.floor_mm + 0.2 * layer)
    assert session.calibration is cal  # the original session is left as it was


def test_config_refuses_what_it_cannot_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(GeneralisationConfigError, match='physics variants'):
        GeneralisationConfig(variants=('flat',))
    with pytest.raises(GeneralisationConfigError, match='calibration_error'):
        GeneralisationConfig(calibration_error=1.5)
    args = ['evaluate-generalisation', '--out', str(tmp_path / 'x.json'), '--threads', '0']
    assert main(args) == 2
    assert '--threads must be >= 1' in capsys.readouterr().err
