"""One bad record never stops a run (issue 29, section 8).

A single image whose footprint volume cannot be computed under its cell calibration (here a
frame whose surface reads 40 mm below the calibrated floor: a hand, a mis-set floor) is one bad
record: `trendid train` and `trendid validate` skip it by place (``BAG: image N on TOPIC: why``,
``JOURNAL:LINE: why``), count it in their summary, and fail on it only under ``--strict``;
`trendid replay` plays it into the node, which refuses it (``image_volume``) and goes on; the
shift report never computes volumes, so the grasp (its weight was delivered) is reported.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from helpers import run, script
from trendid_ros.bagio import read_session, write_session
from trendid_ros.bagio.reader import ReadConfig
from trendid_ros.cli.main import main
from trendid_ros.core.session import Session
from trendid_ros.core.sim import SimConfig, generate_dataset
from trendid_ros.nodes.journal import Journal

pytestmark = pytest.mark.slow

SIM = SimConfig(
    seed=5,
    n_factories=1,
    materials=('green_onion',),
    sessions_per_material=6,
    grasps_per_session=12,
)
QUICK = ['--quick', '--no-progress', '--inputs', 'volume']
BAD = 3
"""Index of the bad frame in its session (its bag's image message BAD + 1)."""
BELOW_MM = 40.0
WHY = f'no footprint volume: the surface is {BELOW_MM:.1f} mm below the calibrated floor'


def _with_bad_frame(s: Session) -> Session:
    """The session with frame BAD reading BELOW_MM beyond the floor (every pixel)."""
    assert s.calibration is not None
    images = s.images_mm.copy()
    images[BAD] = s.calibration.floor_mm + BELOW_MM
    return replace(s, images_mm=images)


@pytest.fixture(scope='module')
def cell(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``train/`` (4 bags, the first with a bad frame), ``fresh/`` (2, the first bad), a
    ``state_dir`` journaling fresh's first session, and ``model.pt`` trained on ``train/``."""
    root = tmp_path_factory.mktemp('bad_records')
    sessions = sorted(generate_dataset(SIM), key=lambda s: float(s.times_s[0]))
    for k, s in enumerate(sessions):
        folder = root / ('train' if k < 4 else 'fresh')
        write_session(_with_bad_frame(s) if k in (0, 4) else s, folder)
    j = Journal(root / 'cell_state')
    bad = _with_bad_frame(sessions[4])
    j.note_calibration(bad.calibration, math.nan)
    for i in range(len(bad)):
        j.append_grasp(bad.grasp(i))
    j.close()
    return root


def _bag(cell: Path, folder: str, k: int = 0) -> Path:
    return sorted((cell / folder).iterdir())[k]


def test_the_reader_leaves_out_the_grasp_and_names_its_message(cell: Path) -> None:
    bag = _bag(cell, 'train')
    result = read_session(bag)
    assert len(result.session) == SIM.grasps_per_session - 1
    (why,) = result.bad
    assert why.startswith(f'{bag}: image {BAD + 1} on /depth/image_raw: {WHY}'), why
    assert f'{SIM.grasps_per_session - 1} labelled grasps, 1 bad images skipped' in (
        result.summary()
    )
    good = read_session(_bag(cell, 'train', 1))
    assert good.bad == [] and len(good.session) == SIM.grasps_per_session


def test_a_bag_without_calibration_is_checked_under_the_one_given(
    cell: Path, tmp_path: Path
) -> None:
    s = read_session(_bag(cell, 'train'), config=ReadConfig()).session
    cal = SimConfig().calibration('f1')
    plain = Session(s.name, np.stack([s.images_mm[0]] * 3), s.depths_mm[:3], s.weights_g[:3],
                    s.times_s[:3])  # fmt: skip
    plain.images_mm[1] = cal.floor_mm + BELOW_MM
    bag = write_session(plain, tmp_path)
    assert read_session(bag).bad == []  # no calibration: nothing to compute volumes with
    given = read_session(bag, config=ReadConfig(calibration=cal))
    assert len(given.session) == 2 and len(given.bad) == 1
    assert given.session.calibration is None  # the caller gives it (trendid train)


def test_train_skips_and_counts_it_and_fails_under_strict(
    cell: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = cell / 'model.pt'  # the model the other tests use (trained once)
    if out.exists():
        out = tmp_path / 'm.pt'
    assert main(['train', '--bags', str(cell / 'train'), '--out', str(out), *QUICK]) == 0
    err = capsys.readouterr().err
    bag = _bag(cell, 'train')
    assert f'skipped: {bag}: image {BAD + 1} on /depth/image_raw: {WHY}' in err
    assert '4 of 4 bags used (47 labelled grasps), 0 skipped, 1 bad records skipped' in err
    strict = ['train', '--bags', str(cell / 'train'), '--out', str(tmp_path / 's.pt'), '--strict']
    assert main([*strict, *QUICK]) == 1
    err = capsys.readouterr().err
    assert f'{bag}: image {BAD + 1} on /depth/image_raw: {WHY}' in err
    assert not (tmp_path / 's.pt').exists()


def _validate(cell: Path, *inputs: str) -> list[str]:
    model = str(cell / 'model.pt')
    if not (cell / 'model.pt').exists():
        assert main(['train', '--bags', str(cell / 'train'), '--out', model, *QUICK]) == 0
    return ['validate', '--candidate', model, '--current', model, *inputs]


def test_validate_skips_and_counts_it_and_fails_under_strict(
    cell: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = _validate(cell, str(cell / 'fresh'), str(cell / 'cell_state'))
    capsys.readouterr()
    assert main(args) in (0, 3)  # scored: promote or keep (one model twice: keep)
    err = capsys.readouterr().err
    bag = _bag(cell, 'fresh')
    assert f'skipped: {bag}: image {BAD + 1} on /depth/image_raw: {WHY}' in err
    assert '1 bad records skipped' in err
    journal = cell / 'cell_state' / 'journal.jsonl'
    # line 1: the calibration record, line 2 + BAD: the bad grasp
    assert f'{journal}:{BAD + 2}: grasp record: {WHY}' in err
    assert '1 bad records skipped' in err.split(str(journal) + ':', 1)[1]
    assert main([*args, '--strict']) == 1
    assert WHY in capsys.readouterr().err


@pytest.mark.ros
def test_replay_plays_on_and_counts_the_refused_frame(cell: Path, tmp_path: Path) -> None:
    args = _validate(cell)  # trains model.pt if no test did yet
    out = tmp_path / 'replay.json'
    done = run([script('trendid'), 'replay', str(_bag(cell, 'fresh')), '--model', args[2],
                '--rate', '0', '--no-progress', '--out', str(out)])  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads(out.read_text())
    assert report['rejected_reasons'] == {'image_volume': 1}, report['rejected_reasons']
    assert report['images_sent'] == SIM.grasps_per_session
    assert 'image_volume' in done.stdout + done.stderr  # printed with the node's reason


@pytest.mark.parametrize('source', ['bag', 'state_dir'])
def test_the_shift_report_reports_the_grasp(cell: Path, tmp_path: Path, source: str) -> None:
    path = _bag(cell, 'fresh') if source == 'bag' else cell / 'cell_state'
    out = tmp_path / 'shift.json'
    code = main(['report', str(path), '--target-g', '6', '--tol-g', '0.75',
                 '--out', str(tmp_path / 'shift.html'), '--json', str(out)])  # fmt: skip
    assert code == 0
    assert json.loads(out.read_text())['grasps'] == SIM.grasps_per_session
