"""`trendid train` on what cells recorded (state_dirs and bags, mixed) and `trendid validate`.

The plant: one simulated factory's lots journaled by the real :class:`Journal` (a calibration
record, then one lot per session, announced): ``old`` (2 lots) trains the current model,
``old`` + ``more`` (2 + 9 lots) the candidate, and ``new`` (9 later lots) neither. Trained on
more lots of the same cell, the candidate is the better model: over seeds 5-8 of this setup
(volume inputs, --quick) its MAE gain on the fresh lots was 2.2-3.3 x the spread between lots
and its MAE on the current model's training lots 0.75-0.89 x the current's, so the rule
promotes it; seed 5 is used here.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from helpers import REPO
from trendid_ros.cli.main import main
from trendid_ros.core.metrics import Scores
from trendid_ros.core.model import GraspModel
from trendid_ros.core.session import Session
from trendid_ros.core.sim import SimConfig, generate_dataset
from trendid_ros.evaluation.promotion import LotResult, ModelScores, decide
from trendid_ros.nodes.journal import Journal, LotMark

pytestmark = pytest.mark.slow

SIM = SimConfig(
    seed=5,
    n_factories=1,
    materials=('green_onion',),
    sessions_per_material=20,
    grasps_per_session=12,
)
QUICK = ['--quick', '--no-progress', '--inputs', 'volume']
BAG = REPO / 'bags' / 'f1_chili_2026-03-06'


def _journal(state_dir: Path, sessions: list[Session]) -> None:
    """The node's journal of these sessions: one lot each, announced after the first."""
    j = Journal(state_dir)
    for k, s in enumerate(sessions):
        j.note_calibration(s.calibration, math.nan)
        if k:
            j.append_reset(LotMark('announced', float(s.times_s[0]) - 1.0, material='onion'))
        for i in range(len(s)):
            j.append_grasp(s.grasp(i))
    j.close()


@pytest.fixture(scope='module')
def plant(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp('plant')
    sessions = sorted(generate_dataset(SIM), key=lambda s: float(s.times_s[0]))
    _journal(root / 'old', sessions[:2])
    _journal(root / 'more', sessions[2:11])
    _journal(root / 'new', sessions[11:])
    assert main(['train', str(root / 'old'), '--out', str(root / 'current.pt'), *QUICK]) == 0
    assert main(['train', str(root / 'old'), str(root / 'more'), '--out',
                 str(root / 'candidate.pt'), *QUICK]) == 0  # fmt: skip
    return root


def _validate(plant: Path, candidate: str, *args: str) -> tuple[int, dict]:
    out = plant / f'v_{candidate}_{len(args)}.json'
    code = main([
        'validate', '--candidate', str(plant / f'{candidate}.pt'), '--current',
        str(plant / 'current.pt'), '--json', str(out), *args,
    ])  # fmt: skip
    return code, json.loads(out.read_text()) if out.exists() else {}


def test_train_takes_a_bag_and_a_state_dir_mixed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    state = tmp_path / 'cell7_state'
    lots = generate_dataset(SimConfig(seed=3, n_factories=1, sessions_per_material=1,
                                      grasps_per_session=8))  # fmt: skip
    _journal(state, lots)
    out = tmp_path / 'mixed.pt'
    assert main(['train', str(BAG), str(state), '--out', str(out), *QUICK]) == 0
    model = GraspModel.load(out)
    names = [s.name for s in model.sessions]
    starts = [f'{float(s.times_s[0]):.3f}' for s in lots]
    assert names == ['f1_chili_2026-03-06'] + [
        f'cell7_state-lot{k}-t{t}' for k, t in enumerate(starts)
    ]
    assert model.config.region_mm == 64.0  # the bag's and the journal calibration's scale
    err = capsys.readouterr().err
    assert f'{state}/journal.jsonl: 2 sessions of 2 lots used (16 labelled grasps)' in err
    assert f'{BAG}: 1 of 1 bags used' in err
    assert main(['train', str(BAG), str(BAG), '--out', str(out), *QUICK]) == 1
    assert 'the same data given twice?' in capsys.readouterr().err


def test_validate_promotes_a_candidate_trained_on_more_lots(
    plant: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ins = [str(plant / d) for d in ('old', 'more', 'new')]
    code, report = _validate(plant, 'candidate', *ins)
    rule = report['rule']
    assert (code, rule['decision'], rule['clause']) == (0, 'promote', 'both'), rule
    fresh, trained = report['fresh']['lots'], report['trained']['lots']
    assert [lot['name'].split('-')[0] for lot in fresh] == ['new'] * 9
    assert [lot['name'].split('-')[0] for lot in trained] == ['old'] * 2
    d = np.array([lot['current']['mae_g'] - lot['candidate']['mae_g'] for lot in fresh])
    assert rule['mae_gain_g'] == pytest.approx(d.mean(), abs=1e-12)
    assert rule['spread_g'] == pytest.approx(d.std(ddof=1) / 3.0, abs=1e-12)
    assert rule['better'] and rule['nothing_forgotten'] and rule['forgotten_checked']
    ratio = np.mean([lot['candidate']['mae_g'] for lot in trained]) / np.mean(
        [lot['current']['mae_g'] for lot in trained]
    )
    assert rule['forgotten_mae_ratio'] == pytest.approx(ratio, abs=1e-12)
    assert report['fresh']['all']['grasps'] == 9 * 12 and report['fresh_available'] == 9
    for lot in fresh:
        for m in ('candidate', 'current'):
            assert set(lot[m]) == {'mae_g', 'nll', 'coverage90', 'success_est'}
            assert 0.0 <= lot[m]['success_est'] <= 1.0
    out = capsys.readouterr().out
    assert 'PROMOTE (clause: both): MAE gain' in out and out.count('\nfresh ') == 10


def test_validate_keeps_the_current_model_against_itself(plant: Path) -> None:
    code, report = _validate(plant, 'current', str(plant / 'old'), str(plant / 'new'), '--last',
                             '3')  # fmt: skip
    rule = report['rule']
    assert (code, rule['decision'], rule['clause']) == (3, 'keep', 'better')
    assert (rule['mae_gain_g'], rule['spread_g'], rule['forgotten_mae_ratio']) == (0.0, 0.0, 1.0)
    assert len(report['fresh']['lots']) == 3 and report['fresh_available'] == 9
    for lot in report['fresh']['lots']:
        assert lot['candidate'] == lot['current']


def test_validate_refuses_when_no_lot_is_fresh(
    plant: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, report = _validate(plant, 'candidate', str(plant / 'old'), str(plant / 'more'))
    assert (code, report) == (4, {})
    assert 'no fresh lot: each of the 11 sessions given is among the training' in (
        capsys.readouterr().err
    )


def _lot(name: str, candidate: float, current: float) -> LotResult:
    def scores(mae: float) -> ModelScores:
        return ModelScores(Scores(mae, 1.0, 0.9), 0.5)

    return LotResult(name, 10, 0.0, 0.5, {'candidate': scores(candidate),
                                          'current': scores(current)}, {})  # fmt: skip


def test_the_rule_on_known_per_lot_maes() -> None:
    """d = (0.3, 0.1, 0.2): gain 0.2, spread sd(d) / sqrt 3 = 0.1 / sqrt 3 = 0.0577."""
    fresh = [_lot('a', 1.0, 1.3), _lot('b', 1.0, 1.1), _lot('c', 1.0, 1.2)]
    trained = [_lot('t1', 1.0, 1.0), _lot('t2', 1.04, 1.0)]  # candidate 1.02 x: the limit
    d = decide(fresh, trained, 1.02)
    assert d.mae_gain_g == pytest.approx(0.2, abs=1e-12)
    assert d.spread_g == pytest.approx(0.1 / math.sqrt(3), abs=1e-12)
    assert (d.promote, d.clause, d.forgotten_mae_ratio) == (True, 'both', pytest.approx(1.02))
    forgot = decide(fresh, [_lot('t', 1.03, 1.0)], 1.02)
    assert (forgot.promote, forgot.clause, forgot.better) == (False, 'forgotten', True)
    noisy = decide([_lot('a', 1.0, 1.6), _lot('b', 1.0, 0.7)], trained, 1.02)  # 0.05 <= 0.35
    assert (noisy.promote, noisy.clause) == (False, 'better')
    one = decide(fresh[:1], [], 1.02)
    assert (one.promote, one.clause, one.forgotten_checked) == (False, 'better', False)
    assert 'no spread between lots to beat' in one.reason and 'not checked' in one.reason
