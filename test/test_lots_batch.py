"""A lot announced with a batch code starts from the library lot of that batch.

Ground truth from the simulator (the shipped models/default.pt; held-out seeds): a lot that
another cell closed, met again at a new cell (another seed) and announced with its batch code,
is predicted better before any of its grasps than from the population prior.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_lots_core import lot, model, play

from trendid_ros.core.lots import (
    POPULATION,
    LotConfig,
    LotLibrary,
    LotLibraryError,
    LotRecord,
    LotTracker,
    library_from_model,
)
from trendid_ros.core.lots.mixture import Components

KEYS = [('f1', 'chili', 0), ('f2', 'green_onion', 1), ('f3', 'chili', 3)]
"""Three environments a sender closes (batches B0, B1, B2)."""


def sender_library() -> tuple[LotLibrary, list[LotRecord]]:
    """The training seeds plus the three lots one sender closed, each with its batch code."""
    lib = library_from_model(model())
    records = []
    for k, key in enumerate(KEYS):
        tracker = LotTracker(model(), cfg=LotConfig(detect=False), library=lib, cell='c1')
        tracker.new_lot(batch=f'B{k}')
        play(tracker, [lot(*key, 93000 + k)])
        rec = tracker.close()
        assert rec is not None and rec.batch == f'B{k}'
        records.append(rec)
    return lib, records


def test_an_announced_batch_starts_from_its_record_before_the_first_grasp() -> None:
    lib, records = sender_library()
    for k, rec in enumerate(records):
        tracker = LotTracker(model(), library=LotLibrary(lib.fingerprint, lib.records))
        event = tracker.new_lot(batch=f'B{k}')
        assert event.ended is None and tracker.component == rec.lot_id
        assert tracker.batch == f'B{k}'
        np.testing.assert_allclose(tracker.posterior.Z, rec.start_state, rtol=0, atol=1e-12)
    for batch in ('', 'unknown'):
        tracker = LotTracker(model(), library=LotLibrary(lib.fingerprint, lib.records))
        tracker.new_lot(batch=batch)
        assert tracker.component == POPULATION
        np.testing.assert_allclose(tracker.posterior.Z, model().prior.mean, rtol=0, atol=1e-12)


def test_the_batch_start_predicts_the_first_grasps_better_than_the_population() -> None:
    """Mean |w - mu| over each lot's first 5 grasps at a new cell, predicted before any grasp
    updates the Trend: from the batch's record vs from the population prior (3 lots, 15
    grasps). Measured 0.86 vs 1.97 g on the development machine; the test asks for 0.8x."""
    lib, _ = sender_library()
    err = {'batch': [], 'population': []}
    for k, key in enumerate(KEYS):
        new = lot(*key, 93100 + k, n=5)
        for name, batch in (('batch', f'B{k}'), ('population', '')):
            tracker = LotTracker(model(), library=LotLibrary(lib.fingerprint, lib.records))
            tracker.new_lot(batch=batch)
            post = tracker.posterior
            for i in range(5):
                mu, _ = post.predict(model(), new.feats[i], [new.depths[i]], new.times[i])
                err[name].append(abs(new.weights[i] - float(mu[0])))
    batch, population = float(np.mean(err['batch'])), float(np.mean(err['population']))
    assert batch <= 0.8 * population, (batch, population)


def test_a_record_heard_after_the_announcement_starts_the_lot() -> None:
    _, records = sender_library()
    seeds = library_from_model(model())
    tracker = LotTracker(model(), library=LotLibrary(seeds.fingerprint, seeds.records))
    tracker.new_lot(batch='B1')
    assert tracker.component == POPULATION  # nobody closed B1 yet
    assert tracker.add_record(records[0]) and tracker.component == POPULATION
    assert tracker.add_record(records[1]) and tracker.component == records[1].lot_id
    np.testing.assert_allclose(tracker.posterior.Z, records[1].start_state, rtol=0, atol=1e-12)


def test_a_detected_lot_has_no_batch_and_the_weights_decide() -> None:
    """The batch belongs to the announced lot only: after a detection the new lot has none."""
    lib, _ = sender_library()
    tracker = LotTracker(model(), library=LotLibrary(lib.fingerprint, lib.records), cell='c2')
    tracker.new_lot(batch='B0')
    fired = play(tracker, [lot('f1', 'chili', 1, 91001), lot('f3', 'green_onion', 2, 91002)])
    assert len(fired) == 1 and tracker.batch == ''  # the pair of test_lots_core's detection


def test_announced_weights_give_the_batch_its_share() -> None:
    lib, records = sender_library()
    comps = Components.of(model(), lib.records, LotConfig())
    w = np.exp(comps.announced('B2', 0.5))
    assert w.sum() == pytest.approx(1.0, abs=1e-12)
    k = comps.names.index(records[2].lot_id)
    assert w[k] == pytest.approx(0.5, abs=1e-12)
    np.testing.assert_array_equal(comps.announced('', 0.5), comps.log_weights)
    np.testing.assert_array_equal(comps.announced('nope', 0.5), comps.log_weights)


def test_batch_in_the_library_file_and_records_before_it() -> None:
    _, records = sender_library()
    blob = records[0].to_json()
    assert LotRecord.from_json(blob).to_json() == blob and blob['batch'] == 'B0'
    old = {k: v for k, v in blob.items() if k != 'batch'}
    assert LotRecord.from_json(old).batch == ''
    with pytest.raises(LotLibraryError, match="field 'batch' has type int"):
        LotRecord.from_json({**blob, 'batch': 3})


def test_batch_weight_is_checked() -> None:
    with pytest.raises(ValueError, match='batch_weight'):
        LotConfig(batch_weight=1.0)
