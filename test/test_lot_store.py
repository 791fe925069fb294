"""The node's lot library file: seeded when absent, set aside when damaged, the resumed lot
left out, saved crash-safely and read back."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

from trendid_ros.core.lots import LIBRARY_NAME, LotLibrary, library_from_model
from trendid_ros.core.model import GraspModel
from trendid_ros.demo.models import SHIPPED_TREND
from trendid_ros.nodes.lot_store import DAMAGED_SUFFIX, LotStore

CELL = '/cell1/grasp_weight_predictor'


def test_absent_damaged_and_resumed(tmp_path: Path) -> None:
    model = GraspModel.load(SHIPPED_TREND)
    seed = library_from_model(model)
    assert len(seed.records) > 0
    memory = LotStore.open('', model, CELL)
    assert (memory.source, memory.path) == ('in memory', None)
    memory.save()  # nothing to write
    assert list(tmp_path.iterdir()) == []

    store = LotStore.open(str(tmp_path), model, CELL)
    assert (store.source, store.problem) == ('seeded', '')
    assert [r.lot_id for r in store.library.records] == [r.lot_id for r in seed.records]
    mine = replace(seed.records[0], lot_id=f'{CELL}:100.000000', cell=CELL, source='local')
    mine = replace(mine, t_start_s=100.0)
    assert store.library.add(mine)
    store.save()
    back = LotStore.open(str(tmp_path), model, CELL)
    assert back.source == 'file' and len(back.library.records) == len(seed.records) + 1
    # resuming that lot (its first grasp at 100 s): its own copy is left out, the file kept
    resumed = LotStore.open(str(tmp_path), model, CELL, lot_start_s=100.0)
    assert resumed.dropped == 1 and len(resumed.library.records) == len(seed.records)
    other = LotStore.open(str(tmp_path), model, '/cell2/grasp_weight_predictor', 100.0)
    assert other.dropped == 0  # another cell's lot stays
    assert LotStore.open(str(tmp_path), model, CELL, math.nan).dropped == 0

    text = (tmp_path / LIBRARY_NAME).read_text()
    (tmp_path / LIBRARY_NAME).write_text(text[: len(text) // 2])  # torn
    damaged = LotStore.open(str(tmp_path), model, CELL)
    assert damaged.source == 'damaged' and str(tmp_path / LIBRARY_NAME) in damaged.problem
    assert 'started from the seed library' in damaged.problem
    assert len(damaged.library.records) == len(seed.records)
    aside = tmp_path / (LIBRARY_NAME + DAMAGED_SUFFIX)
    assert aside.read_text() == text[: len(text) // 2]  # kept for a look
    assert not (tmp_path / LIBRARY_NAME).exists()
    damaged.save()  # a fresh, loadable file
    again = LotLibrary.load(tmp_path / LIBRARY_NAME, seed.fingerprint)
    assert len(again.records) == len(seed.records)
