"""Lots core: detection on simulated lot changes, the library file, the mixture's choice.

Ground truth from the simulator (the shipped models/default.pt, trained on the default
simulated data set; the lots here use other seeds, i.e. held-out environments).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers import REPO
from trendid_ros.core.lots import (
    LIBRARY_NAME,
    POPULATION,
    LotConfig,
    LotLibrary,
    LotLibraryError,
    LotRecord,
    LotTracker,
    library_from_model,
    model_fingerprint,
)
from trendid_ros.core.model import GraspModel
from trendid_ros.core.model.errors import TrendDivergedError
from trendid_ros.core.sim import SimCell, SimConfig

SIM = SimConfig()


@lru_cache(maxsize=1)
def model() -> GraspModel:
    torch.set_num_threads(1)
    return GraspModel.load(REPO / 'models' / 'default.pt')


@dataclass(frozen=True)
class Lot:
    feats: np.ndarray
    depths: np.ndarray
    weights: np.ndarray
    times: np.ndarray

    def after(self, t_s: float, gap_s: float = 60.0) -> Lot:
        """The same lot with stamps moved to start gap_s after t_s."""
        return Lot(self.feats, self.depths, self.weights, self.times - self.times[0] + t_s + gap_s)


@lru_cache(maxsize=32)
def lot(factory: str, material: str, condition: int, seed: int, n: int = 45) -> Lot:
    """n grasps of a simulated environment at uniform random depths."""
    cell = SimCell(SIM, factory, material, seed, condition, '2026-05-04')
    rng = np.random.default_rng([seed, 5])
    images, depths, weights, times = [], [], [], []
    for _ in range(n):
        image, t = cell.observe()
        d = float(rng.uniform(SIM.depth_min_mm, SIM.depth_max_mm))
        images.append(image)
        times.append(t)
        depths.append(d)
        weights.append(cell.grasp(d))
    feats = model().features(np.stack(images), SIM.calibration(factory)).astype(np.float64)
    return Lot(feats, np.array(depths), np.array(weights), np.array(times))


def play(tracker: LotTracker, lots: list[Lot]) -> list[tuple[int, int]]:
    """Feed lots back to back (60 s apart); (grasp index, lot index) of every detection."""
    fired, t_end = [], -math.inf
    offset = 0
    for k, lt in enumerate(lots):
        if k:
            lt = lt.after(t_end)
        for i in range(len(lt.times)):
            step = tracker.add(lt.feats[i], lt.depths[i], lt.weights[i], lt.times[i])
            if step.change is not None:
                fired.append((offset + i, k))
        t_end, offset = float(lt.times[-1]), offset + len(lt.times)
    return fired


def test_detects_a_lot_change_within_3_grasps_and_not_on_drift() -> None:
    """Chili of f1 then green onion of f3 (stamps continuing): fires on grasps 45..47 only."""
    for lib in (None, library_from_model(model())):
        tracker = LotTracker(model(), library=lib, cell='c1')
        fired = play(tracker, [lot('f1', 'chili', 1, 91001), lot('f3', 'green_onion', 2, 91002)])
        assert len(fired) == 1 and 45 <= fired[0][0] <= 47, fired


def test_at_most_one_false_alarm_in_180_grasps_of_ordinary_drift() -> None:
    """Four held-out lots of ordinary drift (180 grasps), each alone: at most one detection.

    The volume-aware shipped model's CUSUM reaches 8.00 in the f3 chili lot (its grasp 37), at
    the threshold 8 itself: whether it fires there is float rounding, so one alarm is allowed.
    `trendid evaluate-lots` measures 0.74 and 1.11 false alarms per 1000 drift grasps
    (docs/RESULTS.md, Lot changes). The CNN-only model fired on none of these lots at 6.
    """
    alarms = {}
    for key in (
        ('f2', 'chili', 0, 91003),
        ('f1', 'green_onion', 3, 91004),
        ('f3', 'chili', 2, 91005),
        ('f2', 'green_onion', 1, 91006),
    ):
        tracker = LotTracker(model(), library=library_from_model(model()))
        alarms[key] = play(tracker, [lot(*key)])
    assert sum(len(a) for a in alarms.values()) <= 1, alarms


def test_detection_moves_the_onset_into_the_new_lot_and_records_the_old() -> None:
    lib = LotLibrary(model_fingerprint(model()))
    tracker = LotTracker(model(), library=lib, cell='c7', material='chili')
    a, b = lot('f1', 'chili', 1, 91001), lot('f3', 'green_onion', 2, 91002)
    events = []
    for lt in (a, b.after(float(a.times[-1]))):
        for i in range(len(lt.times)):
            step = tracker.add(lt.feats[i], lt.depths[i], lt.weights[i], lt.times[i])
            if step.change:
                events.append(step.change)
    (ev,) = events
    assert ev.reason == 'detected' and ev.score > tracker.cfg.threshold and ev.onset >= 1
    # the old lot ends at most 2 grasps off the true change (45 grasps of chili)
    assert ev.ended is not None and ev.ended.grasps == ev.grasps_in_lot
    assert abs(ev.grasps_in_lot - 45) <= 2, ev
    assert ev.ended.t_start_s == float(a.times[0]) and ev.ended.t_end_s < ev.t_s
    assert ev.ended.material == 'chili' and ev.ended.cell == 'c7' and ev.ended.source == 'local'
    assert lib.records == (ev.ended,)
    assert tracker.grasps_in_lot == 90 - ev.grasps_in_lot  # the onset grasps moved over
    record = tracker.close()
    assert record is not None and record.grasps == 90 - ev.grasps_in_lot
    assert len(lib) == 2 and tracker.grasps_in_lot == 0


def test_announced_new_lot_and_rollback_on_divergence() -> None:
    a = lot('f1', 'chili', 1, 91001)
    tracker = LotTracker(model(), library=library_from_model(model()))
    for i in range(10):
        tracker.add(a.feats[i], a.depths[i], a.weights[i], a.times[i])
    before = tracker.posterior
    with pytest.raises(TrendDivergedError):
        tracker.add(a.feats[10], a.depths[10], 1e6, a.times[10])
    assert tracker.posterior is before and tracker.grasps_in_lot == 10
    ev = tracker.new_lot('announced', float(a.times[10]))
    assert ev.reason == 'announced' and ev.onset == 0 and ev.grasps_in_lot == 10
    assert ev.ended is not None and ev.ended.grasps == 10
    assert tracker.grasps_in_lot == 0 and tracker.component == POPULATION
    assert tracker.posterior.n_grasps == 0


def test_same_calls_same_states() -> None:
    a, b = lot('f1', 'chili', 1, 91001), lot('f3', 'green_onion', 2, 91002)
    states = []
    for _ in range(2):
        tracker = LotTracker(model(), library=library_from_model(model()))
        play(tracker, [a, b])
        states.append(np.array(tracker.posterior.states))
    np.testing.assert_array_equal(states[0], states[1])


def test_mixture_picks_the_recurring_lot() -> None:
    """Three local lots in the library; a new lot of one of their environments (new seed)
    selects that lot within 3 grasps (the environments differ in factory and condition)."""
    fp = model_fingerprint(model())
    lib = LotLibrary(fp)
    keys = [('f1', 'chili', 0), ('f2', 'green_onion', 1), ('f3', 'chili', 3)]
    ids = []
    for k, key in enumerate(keys):
        tracker = LotTracker(model(), cfg=LotConfig(detect=False), library=lib, cell='c1')
        play(tracker, [lot(*key, 92000 + k)])
        rec = tracker.close()
        assert rec is not None
        ids.append(rec.lot_id)
    assert len(lib) == 3
    for k, key in enumerate(keys):
        tracker = LotTracker(model(), cfg=LotConfig(detect=False), library=lib)
        new = lot(*key, 92100 + k, n=3)
        for i in range(3):
            step = tracker.add(new.feats[i], new.depths[i], new.weights[i], new.times[i])
        assert step.component == ids[k], (key, step.component, ids)


def test_library_round_trip_and_crash_safety(tmp_path: Path) -> None:
    m = model()
    lib = library_from_model(m)
    assert len(lib) == len(m.sessions) and lib.records[0].source == 'training'
    assert lib.records[0].material in ('chili', 'green_onion')
    path = tmp_path / LIBRARY_NAME
    lib.save(path)
    back = LotLibrary.load(path, lib.fingerprint)
    assert [r.to_json() for r in back.records] == [r.to_json() for r in lib.records]
    np.testing.assert_array_equal(back.records[3].final_cov, lib.records[3].final_cov)
    # a torn temp file of an interrupted save is never read
    (tmp_path / (LIBRARY_NAME + '.tmp')).write_text('{"format": "trendid_lo')
    assert len(LotLibrary.load(path, lib.fingerprint)) == len(lib)
    # another model's records are dropped; a missing file is an empty library
    assert len(LotLibrary.load(path, 'other')) == 0
    assert len(LotLibrary.load(tmp_path / 'missing.json', lib.fingerprint)) == 0
    # a known lot_id or another fingerprint is not added
    assert not lib.add(lib.records[0])
    rec = LotRecord.from_json(
        {**lib.records[0].to_json(), 'lot_id': 'x', 'model_fingerprint': 'y'}
    )
    assert not lib.add(rec)


@pytest.mark.parametrize(
    'text, what',
    [
        ('{"format": "trendid_lots", "version": 1, "recor', 'not JSON'),
        ('[1, 2]', 'not a lot library'),
        ('{"format": "trendid_lots", "version": 9, "records": []}', 'version'),
        ('{"format": "trendid_lots", "version": 1, "records": [{"lot_id": "a"}]}', 'record 0'),
    ],
)
def test_damaged_library_names_the_path(tmp_path: Path, text: str, what: str) -> None:
    path = tmp_path / LIBRARY_NAME
    path.write_text(text)
    with pytest.raises(LotLibraryError) as e:
        LotLibrary.load(path, 'fp')
    assert str(path) in str(e.value) and what in str(e.value)


def test_damaged_record_field_is_named() -> None:
    good = library_from_model(model()).records[0].to_json()
    bad = {**good, 'final_cov': [[1.0]]}
    with pytest.raises(LotLibraryError, match='final_cov'):
        LotRecord.from_json(bad, 'lots.json record 3')
    with pytest.raises(LotLibraryError, match='grasps'):
        LotRecord.from_json({**good, 'grasps': 'many'})
    assert json.loads(json.dumps(good)) == good


def test_fingerprint_names_the_checkpoint() -> None:
    a = model_fingerprint(GraspModel.load(REPO / 'models' / 'default.pt'))
    b = model_fingerprint(GraspModel.load(REPO / 'models' / 'default.pt'))
    c = model_fingerprint(GraspModel.load(REPO / 'models' / 'no_trend.pt'))
    assert a == b != c and len(a) == 64


def test_mixture_holds_the_newest_lots_only() -> None:
    """max_components bounds the mixture; lots joining it at the cap push the oldest out."""
    lib = library_from_model(model())
    cfg = LotConfig(max_components=4)
    tracker = LotTracker(model(), cfg=cfg, library=lib, cell='c2')
    chosen = set()
    for k, key in enumerate([('f1', 'chili', 1), ('f3', 'green_onion', 2), ('f2', 'chili', 0)]):
        allowed = {POPULATION, *(r.lot_id for r in lib.records[-4:])}
        new = lot(*key, 91001 + k)
        for i in range(len(new.times)):
            step = tracker.add(new.feats[i], new.depths[i], new.weights[i], new.times[i])
            if tracker.grasps_in_lot <= cfg.select_grasps and step.change is None:
                assert step.component in allowed, (step.component, allowed)
                chosen.add(step.component)
        tracker.new_lot('announced', float(new.times[-1]) + 1.0)
    assert len(lib) == len(model().sessions) + 3 and chosen


def _stream(lots: list[Lot]) -> list[tuple[np.ndarray, float, float, float]]:
    out: list[tuple[np.ndarray, float, float, float]] = []
    for k, lt in enumerate(lots):
        if k:
            lt = lt.after(out[-1][3])
        out += [(lt.feats[i], lt.depths[i], lt.weights[i], lt.times[i]) for i in range(45)]
    return out


def test_resume_after_a_detection_equals_the_live_tracker() -> None:
    """A restart rebuilds the lot from its journaled grasps, onset and component."""
    grasps = _stream([lot('f1', 'chili', 1, 91001), lot('f3', 'green_onion', 2, 91002)])
    live = LotTracker(model(), library=library_from_model(model()), cell='c3')
    start = event = None
    for k, g in enumerate(grasps):
        step = live.add(*g)
        if step.change is not None:
            event, start = step, k - step.change.onset + 1
            assert live.library is not None
            saved = LotLibrary(live.library.fingerprint, live.library.records)
        if start is not None and k == start + 9:
            break
    assert event is not None and event.change is not None and start is not None
    ended = event.change.ended
    assert ended is not None
    again = LotTracker(model(), library=saved, cell='c3')
    step2 = again.resume(
        grasps[start : start + 10], event.change.onset, event.component, ended.lot_id
    )
    assert step2 is not None
    np.testing.assert_allclose(again.posterior.Z, live.posterior.Z, rtol=0, atol=1e-9)
    np.testing.assert_allclose(again.posterior.cov, live.posterior.cov, rtol=0, atol=1e-9)
    assert again.component == live.component and again.lot_id == live.lot_id != ''
    assert again.cusum == pytest.approx(live.cusum, abs=1e-9)
    assert again.grasps_in_lot == live.grasps_in_lot == 10


def test_a_fleet_record_can_start_the_current_lot() -> None:
    """add_record: a lot closed elsewhere joins and can be chosen by a fresh lot."""
    fp = model_fingerprint(model())
    other = LotTracker(model(), cfg=LotConfig(detect=False), library=LotLibrary(fp), cell='c9')
    play(other, [lot('f3', 'chili', 3, 92002)])
    rec = other.close()
    assert rec is not None
    fleet = LotRecord.from_json({**rec.to_json(), 'source': 'fleet'})
    tracker = LotTracker(model(), cfg=LotConfig(detect=False), library=LotLibrary(fp))
    new = lot('f3', 'chili', 3, 92102, n=3)
    tracker.add(new.feats[0], new.depths[0], new.weights[0], new.times[0])
    assert tracker.add_record(fleet) and not tracker.add_record(fleet)
    for i in (1, 2):
        step = tracker.add(new.feats[i], new.depths[i], new.weights[i], new.times[i])
    assert step.component == rec.lot_id


def test_a_lot_after_a_night_starts_anew_on_its_first_grasp() -> None:
    """A grasp more than max_gap_s after the last one: new lot at once (no extrapolation)."""
    a, b = lot('f1', 'chili', 1, 91001), lot('f3', 'green_onion', 2, 91002)
    tracker = LotTracker(model(), library=library_from_model(model()), cell='c4')
    fired = []
    for k, lt in enumerate((a, b.after(float(a.times[-1]), gap_s=86400.0))):
        for i in range(len(lt.times)):
            step = tracker.add(lt.feats[i], lt.depths[i], lt.weights[i], lt.times[i])
            if step.change is not None:
                fired.append((k, i, step.change.onset, step.change.grasps_in_lot))
    assert fired == [(1, 0, 1, 45)]


@pytest.mark.parametrize(
    'field, value',
    [
        ('threshold', 0.0),
        ('step_cap', -1.0),
        ('min_grasps', 0),
        ('max_gap_s', 0.0),
        ('population_weight', 1.5),
        ('max_components', -1),
        ('component_scale', 0.0),
    ],
)
def test_bad_lot_options_are_refused_by_name(field: str, value: float) -> None:
    from trendid_ros.core.lots import LotConfigError

    with pytest.raises(LotConfigError, match=field.split('_')[0]):
        LotConfig(**{field: value})  # type: ignore[arg-type]
