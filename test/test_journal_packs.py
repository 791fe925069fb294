"""The journal's ``pack`` records: in the lot they were journaled in, a bad one skipped."""

from __future__ import annotations

import json
import zlib
from pathlib import Path

import numpy as np

from trendid_ros.core.packs import PackDone
from trendid_ros.core.session import Grasp
from trendid_ros.nodes.journal import JOURNAL_NAME, Journal, JournalScan, LotMark, read_lots


def _grasp(t: float, w: float) -> Grasp:
    return Grasp(np.full((4, 4), 100.0, dtype=np.float32), 30.0, w, t)


def test_packs_stay_in_their_lot_and_a_bad_one_is_skipped(tmp_path: Path) -> None:
    j = Journal(tmp_path)
    j.append_grasp(_grasp(1.0, 4.0))
    j.append_grasp(_grasp(2.0, 2.1))
    j.append_pack(PackDone(7, 6.1, 2, 'filled', 2.0, 6.0, 0.6))
    j.append_grasp(_grasp(3.0, 6.3))
    j.append_pack(PackDone(8, 6.3, 1, 'filled', 3.0, 6.0, 0.6))
    # a detected change whose onset takes the last grasp: the pack stays in the old lot
    j.append_reset(LotMark('detected', t_s=3.0, onset=1, start_s=3.0, grasps_in_lot=3))
    j.append_grasp(_grasp(4.0, 5.0))
    j.append_pack(PackDone(9, 5.0, 1, 'timeout', 4.0, 6.0, 0.6))
    j.close()
    body = {'v': 1, 'kind': 'pack', 'pack_id': 10, 'weight_g': 'heavy'}
    raw = json.dumps(body).encode()
    with open(tmp_path / JOURNAL_NAME, 'ab') as f:
        f.write(b'%08x ' % zlib.crc32(raw) + raw + b'\n')
    scan = JournalScan()
    with open(tmp_path / JOURNAL_NAME, 'rb') as f:
        lots = list(read_lots(f, lambda b: float(b['weight_g']), scan))
    assert [[p.pack_id for p in lot.packs] for lot in lots] == [[7, 8], [9]]
    assert [[g.value for g in lot.grasps] for lot in lots] == [[4.0, 2.1], [6.3, 5.0]]
    assert scan.packs == 3 and scan.last_pack_id == 9
    assert [b.kind for b in scan.bad] == ['pack']
    reopened = Journal(tmp_path)
    assert reopened.report.packs == 3 and reopened.report.last_pack_id == 9
    assert reopened.report.unknown_records == 1  # the bad pack record, counted
    reopened.close()
