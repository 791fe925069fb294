"""A node's journal read back as training sessions: lots, calibrations, bad records.

Journals are written by the real :class:`Journal`; the sessions read back must hold exactly
the grasps written (images bit for bit, NaN positions included), cut where the node's
restart rule cuts its lots.
"""

from __future__ import annotations

import json
import math
import zlib
from pathlib import Path

import numpy as np
import pytest

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.session import Grasp, Session
from trendid_ros.nodes.journal import JOURNAL_NAME, Journal, LotMark
from trendid_ros.nodes.journal_sessions import JournalLots, JournalReadError
from trendid_ros.shift_report.data import TargetOptions
from trendid_ros.shift_report.journal_data import load_journal

CAL = CellCalibration(mm_per_px=0.5, floor_mm=612.0, footprint_angle_deg=90.0)
CAL2 = CellCalibration(mm_per_px=0.55, floor_mm=612.0, footprint_angle_deg=90.0)


def _grasp(i: int, shape: tuple[int, int] = (6, 9)) -> Grasp:
    rng = np.random.default_rng(i)
    img = rng.uniform(300, 400, shape).astype(np.float32)
    img[rng.random(shape) < 0.2] = np.nan
    return Grasp(img, 10.0 + i, 5.0 + 0.1 * i, 100.0 + 15.0 * i)


def _same(session: Session, grasps: list[Grasp]) -> None:
    assert len(session) == len(grasps), session.name
    for i, g in enumerate(grasps):
        back = session.grasp(i)
        np.testing.assert_array_equal(back.image_mm, g.image_mm)
        assert (back.depth_mm, back.weight_g, back.t_s) == (g.depth_mm, g.weight_g, g.t_s)


def _line(body: dict[str, object]) -> bytes:
    """A record in the journal's documented line format (CRC32 hex, space, JSON)."""
    data = json.dumps(body).encode()
    return b'%08x %s\n' % (zlib.crc32(data), data)


def test_lots_read_back_as_the_sessions_written(tmp_path: Path) -> None:
    state = tmp_path / 'cell1_state'
    g = [_grasp(i) for i in range(12)]
    j = Journal(state)
    assert j.note_calibration(CAL, math.nan)
    assert not j.note_calibration(CAL, math.nan)  # unchanged: nothing written
    for x in g[:3]:
        j.append_grasp(x)
    j.append_reset(LotMark('announced', 140.0, material='chili', batch='B7'))
    for x in g[3:8]:
        j.append_grasp(x)
    # detected on grasp 7; grasps 6 and 7 (from the stamp of 6) belong to the new lot
    j.append_reset(LotMark('detected', g[7].t_s, 8.0, 2, g[6].t_s, 4))
    for x in g[8:10]:
        j.append_grasp(x)
    j.append_reset(LotMark('detected', g[9].t_s, 8.0, 1))  # no start_s: the last onset grasp
    j.append_reset()
    j.append_reset()  # an empty lot: counted, no session
    j.append_grasp(g[10])
    j.append_grasp(g[11])
    j.close()
    lots = JournalLots(state)
    sessions = list(lots)
    groups = [g[:3], g[3:6], g[6:9], g[9:10], g[10:]]
    assert [s.facts['journal_lot'] for s in sessions] == ['0', '1', '2', '3', '5']
    for s, want in zip(sessions, groups, strict=True):
        _same(s, want)
        assert s.calibration == CAL and s.facts['mm_per_px'] == '0.5'
        assert s.name == f'cell1_state-lot{s.facts["journal_lot"]}-t{want[0].t_s:.3f}'
        assert s.facts['source'] == 'journal' and s.facts['state_dir'] == str(state)
    assert [s.facts['lot_start'] for s in sessions] == [
        'first',
        'announced',
        'detected',
        'detected',
        'announced',
    ]
    assert 'material' not in sessions[0].facts
    assert [s.facts.get('material') for s in sessions[1:]] == ['chili'] * 4  # carried
    assert [s.facts.get('batch') for s in sessions] == [None, 'B7', None, None, None]
    r = lots.report
    assert (r.lots, r.sessions, r.grasps, r.bad, r.small) == (6, 5, 12, [], [])
    assert r.summary().startswith(f'{state / JOURNAL_NAME}: 5 sessions of 6 lots used (12')
    assert [s.name for s in JournalLots(state)] == [s.name for s in sessions]  # a second pass
    small = JournalLots(state, min_grasps=2)
    assert len(list(small)) == 4
    assert small.report.small == [
        f'{state / JOURNAL_NAME}:13-13: lot 3: 1 labelled grasps, fewer than 2'
    ]


def test_a_calibration_change_inside_a_lot_splits_it_at_the_images_it_applies_to(
    tmp_path: Path,
) -> None:
    """Grasps stamped at or before ``after_s`` were decided under the calibration before."""
    g = [_grasp(i) for i in range(6)]
    j = Journal(tmp_path)
    for x in g[:2]:
        j.append_grasp(x)  # no calibration record yet: under none
    j.note_calibration(CAL, g[1].t_s)
    j.append_grasp(g[2])
    j.note_calibration(CAL2, g[3].t_s)  # grasp 3 decided before, weighed after the change
    j.append_grasp(g[3])
    j.append_grasp(g[4])
    j.append_grasp(Grasp(g[5].image_mm[:4], g[5].depth_mm, g[5].weight_g, g[5].t_s))  # new ROI
    j.close()
    assert Journal(tmp_path).report.calibration == CAL2
    sessions = list(JournalLots(tmp_path))
    assert [s.calibration for s in sessions] == [None, CAL, CAL2, CAL2]
    assert [len(s) for s in sessions] == [2, 2, 1, 1]
    assert [s.facts['journal_part'] for s in sessions] == ['1/4', '2/4', '3/4', '4/4']
    assert sessions[1].name == f'{tmp_path.name}-lot0p2-t{g[2].t_s:.3f}'
    assert 'mm_per_px' not in sessions[0].facts and sessions[2].facts['mm_per_px'] == '0.55'
    assert sessions[3].images_mm.shape[1:] == (4, 9)


def test_bad_records_are_named_by_line_and_skipped_or_fail_when_strict(tmp_path: Path) -> None:
    g = [_grasp(i) for i in range(5)]
    j = Journal(tmp_path)
    for x in g[:3]:
        j.append_grasp(x)
    j.close()
    path = tmp_path / JOURNAL_NAME
    lines = path.read_bytes().splitlines(keepends=True)
    good = json.loads(lines[0][9:])
    nan_weight = _line({**good, 'weight_g': math.nan, 't_s': 200.0})
    bad_image = _line({**good, 'image': 'AAAA', 't_s': 201.0})
    backwards = _line({**good, 't_s': 50.0})
    damaged = lines[1][:20] + b'X' + lines[1][21:]
    odd = _line({'v': 9, 'kind': 'from_the_future'})
    bad_cal = _line({'v': 1, 'kind': 'calibration', 'calibration': {'mm_per_px': -1}})
    path.write_bytes(
        lines[0]
        + damaged
        + nan_weight
        + bad_image
        + lines[2]
        + backwards
        + odd
        + bad_cal
        + lines[0][:30]  # torn: no newline
    )
    lots = JournalLots(tmp_path)
    (session,) = list(lots)
    _same(session, [g[0], g[2]])
    where = f'{path}:'
    assert lots.report.bad == [
        f'{where}2: damaged record (bad CRC or JSON)',
        f'{where}3: bad grasp record: weight_g is nan',
        f'{where}4: bad grasp record: image does not decompress (Error -3 while decompressing '
        'data: unknown compression method)',
        f'{where}6: grasp stamped 50.000 s, before the grasp of line 5 (130.000 s): time goes '
        'backwards',
        f'{where}8: bad calibration record: calibration: calibration mm_per_px must be > 0, '
        'got -1',
        f'{where}9: torn last record (no newline: an interrupted write)',
    ], lots.report.bad
    assert lots.report.unknown == 1
    assert '6 bad records skipped, 1 records of an unknown kind' in lots.report.summary()
    with pytest.raises(JournalReadError, match=rf'^{path}:2: damaged record'):
        list(JournalLots(tmp_path, strict=True))


def test_calibration_records_are_known_to_the_journal_and_the_shift_report(
    tmp_path: Path,
) -> None:
    j = Journal(tmp_path)
    j.note_calibration(None, math.nan)  # a node without a known calibration says so
    j.append_grasp(_grasp(0))
    j.note_calibration(CAL, _grasp(0).t_s)
    j.append_grasp(_grasp(1))
    j.close()
    back = Journal(tmp_path)
    r = back.report
    assert (r.grasps, r.calibrations, r.unknown_records, r.calibration) == (2, 2, 0, CAL)
    assert not back.note_calibration(CAL, math.nan)  # the file's is in force after a restart
    back.close()
    shift = load_journal(tmp_path, TargetOptions(target_g=6.0, tolerance_g=0.5))
    assert len(shift.t_s) == 2 and not [n for n in shift.notes if 'journal record' in n]


def test_every_view_cuts_the_lots_where_the_reader_does(tmp_path: Path) -> None:
    """Sessions, the shift report (journal and bag rule), the restart's current lot: one cut."""
    from trendid_ros.nodes.journal import read_lots
    from trendid_ros.shift_report.data import LotStart, next_lot_start

    g = [_grasp(i) for i in range(11)]
    marks = {
        2: LotMark('announced', 150.0),
        6: LotMark('detected', g[5].t_s, 9.0, 2, g[4].t_s),  # grasps 4, 5 start the new lot
        9: LotMark('detected', g[8].t_s, 9.0, 1),  # no start_s: the last grasp
    }
    j = Journal(tmp_path)
    for i, x in enumerate(g):
        if i in marks:
            j.append_reset(marks[i])
        j.append_grasp(x)
    j.close()
    firsts = [0, 2, 4, 8]  # each lot's first grasp
    with open(tmp_path / JOURNAL_NAME, 'rb') as f:
        lots = list(read_lots(f, lambda body: None))
    assert [len(lot.grasps) for lot in lots] == [2, 2, 4, 3]
    assert [lot.onset for lot in lots] == [0, 0, 2, 1]
    sessions = list(JournalLots(tmp_path))
    assert [s.times_s[0] for s in sessions] == [g[i].t_s for i in firsts]
    shift = load_journal(tmp_path, TargetOptions(target_g=6.0, tolerance_g=0.5))
    assert [s.index for s in shift.lot_starts] == firsts[1:]
    bag: list[LotStart] = []  # a bag's trend/lot_change carries no start_s: onset only
    for i, m in sorted(marks.items()):
        bag.append(next_lot_start(bag, [x.t_s for x in g[:i]], m.reason, m.score, m.onset))
    assert [s.index for s in bag] == firsts[1:]
    back = Journal(tmp_path)
    assert [x.t_s for x in back.since_reset] == [x.t_s for x in g[8:]]
    assert back.current.onset == 1 and back.current.start_s == g[8].t_s
    back.close()
