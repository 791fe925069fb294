"""A lot library carried over to another model (core/lots/reseed.py) from a real journal.

Two quickly trained models of the same sessions (node_harness.tiny_model). The journal is
written as the node writes it (grasps, an announced and a detected lot change
with its onset); its lots (nodes/cell_session.py) are refitted under a second model. Ground
truth: the lots a `LotTracker` closed live, and a plain `TrendTracker` fit of each lot.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from model_data import small_sessions
from node_harness import tiny_model

from trendid_ros.core.lots import LotLibrary, LotRecord, library_from_model
from trendid_ros.core.lots.reseed import refit_record, reseed
from trendid_ros.core.model import GraspModel, TrackerConfig, TrendTracker
from trendid_ros.core.session import Grasp
from trendid_ros.nodes.cell_session import journal_lots
from trendid_ros.nodes.journal import Journal, LotMark

CELL = '/cell'


def _journal(tmp_path: Path) -> tuple[Journal, list[Grasp]]:
    """10 grasps, a reset, 8 grasps, a detected change with onset 3 (start_s), 4 grasps."""
    s = small_sessions()[0]
    grasps = [
        Grasp(s.images_mm[i], float(s.depths_mm[i]), float(s.weights_g[i]), float(s.times_s[i]))
        for i in range(22)
    ]
    j = Journal(tmp_path)
    for g in grasps[:10]:
        j.append_grasp(g)
    j.append_reset(LotMark('announced', grasps[9].t_s + 1))
    for g in grasps[10:18]:
        j.append_grasp(g)
    j.append_reset(LotMark('detected', grasps[17].t_s, 7.0, 3, grasps[15].t_s))
    for g in grasps[18:]:
        j.append_grasp(g)
    return j, grasps


def _record(lot_id: str, source: str, fingerprint: str, t: float = 0.0) -> LotRecord:
    z = np.zeros(4)
    return LotRecord(lot_id, '', CELL, t, t, 1, z, z, np.eye(4), fingerprint, source)


def test_journal_lots_split_at_its_changes_and_reseed_refits_drops_and_counts(
    tmp_path: Path,
) -> None:
    torch.set_num_threads(1)
    old, new = GraspModel.load(tiny_model()), GraspModel.load(tiny_model(1))
    journal, grasps = _journal(tmp_path)
    lots = journal_lots(journal, None, CELL, new, None)
    ids = [f'{CELL}:{grasps[i].t_s:.6f}' for i in (0, 10, 15)]
    assert list(lots.by_id) == ids
    assert [len(lots.by_id[i]) for i in ids] == [10, 5, 7]
    assert [x.t_s for x in lots.current] == [g.t_s for g in grasps[15:]]
    assert [x.t_s for x in lots.current] == [g.t_s for g in Journal(tmp_path).since_reset]
    assert lots.change is not None and lots.change.reason == 'detected'
    # A size limit reads only the records before it.
    assert len(journal_lots(journal, 0, CELL, new, None).by_id) == 0

    fp_old = library_from_model(old).fingerprint
    library = LotLibrary(
        fp_old,
        [
            *library_from_model(old).records,
            _record(ids[0], 'local', fp_old, grasps[0].t_s),
            _record('/other:1.000000', 'fleet', fp_old),
            _record(f'{CELL}:5.000000', 'local', fp_old),  # its grasps are gone
            _record(ids[1], 'local', fp_old, grasps[10].t_s),
        ],
    )
    r = reseed(new, library.records, lots.by_id)
    seeds = library_from_model(new)
    assert r.library.fingerprint == seeds.fingerprint != fp_old
    assert (r.seeded, r.refitted) == (len(seeds), 2)
    assert len(seeds) > 0  # the old seeds are of the same sessions: seeded, not dropped
    assert r.dropped == ('/other:1.000000', f'{CELL}:5.000000')
    assert [x.lot_id for x in r.library.records] == [
        *(x.lot_id for x in seeds.records),
        ids[0],
        ids[1],
    ]
    refit = r.library.records[-2]
    assert refit.grasps == 10 and refit.t_start_s == grasps[0].t_s
    assert refit.t_end_s == grasps[9].t_s and refit.model_fingerprint == seeds.fingerprint
    # Ground truth: a plain tracker over the lot's grasps under the new model.
    t = TrendTracker(new, TrackerConfig())
    for feat, depth, weight, t_s in lots.by_id[ids[0]]:
        post = t.add(feat, depth, weight, t_s)
    np.testing.assert_allclose(refit.final_state, post.states[-1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(refit.start_state, post.states[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(refit.final_cov, post.covs[-1], rtol=0, atol=1e-12)
    # Deterministic: the same inputs, the same records to the bit.
    again = reseed(new, library.records, lots.by_id)
    assert [x.to_json() for x in again.library.records] == [x.to_json() for x in r.library.records]
    assert refit_record(new, refit, [], seeds.fingerprint) is None
    assert math.isfinite(refit.final_state[0])
