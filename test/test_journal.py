"""The node's journal: durable appends, exact read-back, torn-tail recovery, resets."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import zlib
from pathlib import Path

import numpy as np
import pytest

from trendid_ros.core.session import Grasp
from trendid_ros.nodes.journal import JOURNAL_NAME, Journal, LotMark


def _grasp(i: int, shape: tuple[int, int] = (6, 9)) -> Grasp:
    rng = np.random.default_rng(i)
    img = rng.uniform(300, 400, shape).astype(np.float32)
    img[rng.random(shape) < 0.2] = np.nan
    return Grasp(img, 10.0 + i, 5.0 + 0.1 * i, 100.0 + 15.0 * i)


def _same(a: Grasp, b: Grasp) -> None:
    np.testing.assert_array_equal(a.image_mm, b.image_mm)  # NaN positions included
    assert (a.depth_mm, a.weight_g, a.t_s) == (b.depth_mm, b.weight_g, b.t_s)


def test_reads_back_exactly_what_was_appended(tmp_path: Path) -> None:
    j = Journal(tmp_path)
    grasps = [_grasp(i, (4 + i, 7)) for i in range(5)]
    for g in grasps:
        j.append_grasp(g, decided_depth_mm=g.depth_mm + 1)
    j.close()
    back = Journal(tmp_path)
    assert back.report.grasps == 5 and back.report.torn_bytes == 0
    assert back.report.damaged_lines == 0
    for a, b in zip(grasps, back.since_reset, strict=True):
        _same(a, b)


def test_reset_marker_keeps_journal_but_restarts_the_fit(tmp_path: Path) -> None:
    j = Journal(tmp_path)
    for i in range(3):
        j.append_grasp(_grasp(i))
    j.append_reset()
    j.append_grasp(_grasp(7))
    j.close()
    back = Journal(tmp_path)
    assert (back.report.grasps, back.report.resets) == (4, 1)
    assert len(back.since_reset) == 1
    _same(back.since_reset[0], _grasp(7))


def test_a_detected_lot_keeps_its_onset_grasps_and_the_marks_read_back(tmp_path: Path) -> None:
    j = Journal(tmp_path)
    for i in range(6):
        j.append_grasp(_grasp(i))
    # fired on grasp 5; grasps 4 and 5 belong to the new lot (onset 2 from stamp of grasp 4)
    mark = LotMark('detected', _grasp(5).t_s, 7.5, 2, _grasp(4).t_s, 4, 'c:100.0', 'c:1.0')
    j.append_reset(mark)
    j.append_grasp(_grasp(6))
    j.close()
    back = Journal(tmp_path)
    r = back.report
    assert (r.grasps, r.resets, r.lots, r.unknown_records) == (7, 0, 1, 0)
    assert r.last_change == mark
    assert [g.t_s for g in back.since_reset] == [_grasp(i).t_s for i in (4, 5, 6)]
    # the onset's stamp wins over its count (a grasp before it that the tracker rolled back)
    j = Journal(tmp_path)
    j.append_reset(LotMark('detected', _grasp(8).t_s, 9.0, 3, _grasp(6).t_s + 1.0))
    j.append_reset(LotMark('announced', 500.0, grasps_in_lot=1, ended_lot='c:2'))
    j.append_reset()  # the old form: an announced change, details unknown
    j.close()
    back = Journal(tmp_path)
    assert (back.report.lots, back.report.resets) == (2, 2)
    last = back.report.last_change
    assert last is not None and last.reason == 'announced' and math.isnan(last.t_s)
    assert back.since_reset == []


def test_old_reset_records_read_as_announced_lot_changes(tmp_path: Path) -> None:
    (tmp_path / JOURNAL_NAME).write_bytes(b'')
    j = Journal(tmp_path)
    j.append_grasp(_grasp(0))
    j.close()
    body = b'{"kind":"reset","v":1}'  # exactly what the node wrote before issue 13
    with open(tmp_path / JOURNAL_NAME, 'ab') as f:
        f.write(b'%08x %s\n' % (zlib.crc32(body), body))
    back = Journal(tmp_path)
    assert (back.report.resets, back.report.lots, back.report.unknown_records) == (1, 0, 0)
    last = back.report.last_change
    assert last is not None and last.reason == 'announced' and math.isnan(last.t_s)
    assert (last.score, last.onset, last.ended_lot, last.component) == (0.0, 0, '', '')
    assert back.since_reset == []


@pytest.mark.parametrize('cut', [1, 9, 100, -1])
def test_torn_last_record_is_cut_and_journal_stays_appendable(tmp_path: Path, cut: int) -> None:
    j = Journal(tmp_path)
    for i in range(4):
        j.append_grasp(_grasp(i))
    j.close()
    path = tmp_path / JOURNAL_NAME
    data = path.read_bytes()
    last = data.rstrip(b'\n').rfind(b'\n') + 1
    keep = last + cut if cut >= 0 else len(data) - 1  # -1: only the newline missing
    path.write_bytes(data[:keep])
    back = Journal(tmp_path)
    assert back.report.grasps == 3
    assert back.report.torn_bytes == keep - last
    assert path.stat().st_size == last
    back.append_grasp(_grasp(9))
    back.close()
    again = Journal(tmp_path)
    assert again.report.grasps == 4 and again.report.torn_bytes == 0
    _same(again.since_reset[-1], _grasp(9))


def test_damaged_middle_record_is_skipped_and_counted(tmp_path: Path) -> None:
    j = Journal(tmp_path)
    for i in range(3):
        j.append_grasp(_grasp(i))
    j.close()
    path = tmp_path / JOURNAL_NAME
    lines = path.read_bytes().split(b'\n')
    mid = bytearray(lines[1])
    mid[40] ^= 0x01
    lines[1] = bytes(mid)
    path.write_bytes(b'\n'.join(lines))
    back = Journal(tmp_path)
    assert back.report.grasps == 2 and back.report.damaged_lines == 1
    assert back.report.torn_bytes == 0
    _same(back.since_reset[0], _grasp(0))
    _same(back.since_reset[1], _grasp(2))


def test_nothing_acknowledged_is_lost_by_kill_9(tmp_path: Path) -> None:
    """A writer prints after each append returns; SIGKILL it; every printed grasp is there."""
    code = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from test_journal import _grasp
        from trendid_ros.nodes.journal import Journal
        j = Journal({str(tmp_path)!r})
        i = 0
        while True:
            j.append_grasp(_grasp(i, (48, 64)))
            print(i, flush=True)
            i += 1
    """)
    p = subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE, text=True)
    assert p.stdout is not None
    acked = -1
    for line in p.stdout:
        acked = int(line)
        if acked >= 30:
            break
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    back = Journal(tmp_path)
    assert back.report.grasps >= acked + 1
    for i, g in enumerate(back.since_reset):
        _same(g, _grasp(i, (48, 64)))


def test_opening_and_refitting_hold_one_record_at_a_time(tmp_path: Path) -> None:
    import tracemalloc

    j = Journal(tmp_path)
    for i in range(40):
        j.append_grasp(_grasp(i, (240, 320)))  # ~300 kB of pixels each, 12 MB in all
    j.close()
    tracemalloc.start()
    try:
        back = Journal(tmp_path)
        assert back.count_since_reset == 40
        peak_open = tracemalloc.get_traced_memory()[1]
        tracemalloc.reset_peak()
        for i, g in enumerate(back.iter_since_reset()):
            _same(g, _grasp(i, (240, 320)))
        peak_iter = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak_open < 4e6 and peak_iter < 6e6, (peak_open, peak_iter)


def test_16uc1_images_are_stored_as_uint16_and_read_back_exactly(tmp_path: Path) -> None:
    whole = np.rint(_grasp(3, (48, 64)).image_mm)  # NaN stays NaN
    frac = whole + np.float32(0.25)
    j = Journal(tmp_path)
    j.append_grasp(Grasp(whole, 20.0, 5.0, 1.0))
    j.append_grasp(Grasp(frac, 21.0, 5.5, 2.0))
    j.close()
    lines = (tmp_path / JOURNAL_NAME).read_bytes().splitlines()
    assert b'"dtype":"u2"' in lines[0] and b'"dtype":"f4"' in lines[1]
    assert len(lines[0]) < 0.85 * len(lines[1])  # half the raw bytes (noise compresses badly)
    back = Journal(tmp_path).since_reset
    np.testing.assert_array_equal(back[0].image_mm, whole)
    np.testing.assert_array_equal(back[1].image_mm, frac)


def test_intact_records_of_an_unknown_kind_at_the_end_are_kept(tmp_path: Path) -> None:
    from trendid_ros.nodes.journal import _encode

    j = Journal(tmp_path)
    for i in range(3):
        j.append_grasp(_grasp(i))
    j.close()
    path = tmp_path / JOURNAL_NAME
    future = _encode({'v': 2, 'kind': 'snapshot', 'z': [0.1, 0.2]})
    with open(path, 'ab') as f:
        f.write(future + future)
    size = path.stat().st_size
    back = Journal(tmp_path)
    assert back.report.torn_bytes == 0
    assert back.report.unknown_records == 2
    assert back.report.grasps == 3 and len(back.since_reset) == 3
    back.close()
    assert path.stat().st_size == size
