"""A restarted node's current lot equals the live one: `TrendWorker.resume` (the node's refit,
through `LotTracker.resume`) against a LotTracker that lived through the change (shipped
model, simulated lots, the library through its file)."""

from __future__ import annotations

import dataclasses
from functools import cache
from pathlib import Path

import numpy as np
import pytest
import torch
from worker_reports_log import ReportsLog

from trendid_ros.core.lots import LotConfig, LotLibrary, LotTracker, library_from_model
from trendid_ros.core.model import GraspModel, TrackerConfig
from trendid_ros.core.policy import choose_depth
from trendid_ros.core.session import Grasp
from trendid_ros.core.sim import SimCell, SimConfig
from trendid_ros.demo.models import SHIPPED_TREND
from trendid_ros.nodes import ros_messages
from trendid_ros.nodes.engine import LabelledItem, LotChanged, TrendWorker
from trendid_ros.nodes.journal import Journal, LotMark

CELL = '/grasp_weight_predictor'

GraspTuple = tuple[np.ndarray, float, float, float]
"""(features, depth_mm, weight_g, t_s) of one labelled grasp."""

pytestmark = pytest.mark.slow  # closed loops on the shipped model, a few seconds


@cache
def _model() -> GraspModel:
    torch.set_num_threads(1)
    return GraspModel.load(SHIPPED_TREND)


def _tracker(library: LotLibrary, cfg: LotConfig | None = None) -> LotTracker:
    return LotTracker(_model(), TrackerConfig(), cfg or LotConfig(), library, CELL)


def _play(t: LotTracker, cell: SimCell, n: int, out: list[GraspTuple]) -> list[int]:
    """n closed-loop grasps into t (appended to out); indices into out that fired."""
    model = _model()
    depths = np.linspace(model.config.depth_min_mm, model.config.depth_max_mm, 64)
    fired = []
    calibration = cell.cfg.calibration(cell.factory)  # the shipped model sees volumes
    for _ in range(n):
        image, t_s = cell.observe()
        mm = ros_messages.image_to_mm(ros_messages.mm_to_image(image))
        feat = model.features(mm[None], calibration)[0]
        mu, sd = t.posterior.predict(model, feat, depths, t_s)
        k = choose_depth(depths, mu, sd, 6.0, 0.75, 'max_in_tolerance', np.random.default_rng(0))
        g = (feat, float(depths[k]), cell.grasp(float(depths[k])), t_s)
        out.append(g)
        if t.add(*g).change is not None:
            fired.append(len(out) - 1)
    return fired


def _same(a: LotTracker, b: LotTracker) -> None:
    np.testing.assert_allclose(a.posterior.Z, b.posterior.Z, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.posterior.cov, b.posterior.cov, rtol=0, atol=1e-9)
    assert (a.component, a.grasps_in_lot, a.lot_id) == (b.component, b.grasps_in_lot, b.lot_id)
    assert a.cusum == pytest.approx(b.cusum, abs=1e-9)


def _resume(t: LotTracker, lot: list[GraspTuple], mark: LotMark) -> list[LotChanged]:
    """The node's refit of the current lot into t; the changes it detected on the way."""
    reports = ReportsLog(strict=True)
    worker = TrendWorker(t, reports)
    items = [LabelledItem(np.asarray(f, dtype=np.float32), d, w, ts) for f, d, w, ts in lot]
    worker.resume(items, mark, mark.onset)  # the lot's first onset grasps precede the record
    return reports.changes


def _restarted(live: LotTracker, path: Path) -> LotTracker:
    assert live.library is not None
    live.library.save(path)  # what the node saved at the change
    return _tracker(LotLibrary.load(path, live.library.fingerprint), live.cfg)


@pytest.mark.parametrize('max_components', [LotConfig().max_components, 2])
def test_resume_after_a_detection_equals_the_live_tracker(
    tmp_path: Path, max_components: int
) -> None:
    """Also with a mixture of the newest 2 lots only: the component chosen at the change may
    leave the mixture when the ended lot joins it."""
    cfg = LotConfig(max_components=max_components)
    live = _tracker(library_from_model(_model()), cfg)
    grasps: list[GraspTuple] = []
    assert _play(live, SimCell(SimConfig(), 'f1', 'green_onion', 90000), 12, grasps) == []
    fired = _play(live, SimCell(SimConfig(), 'f2', 'chili', 90001, date='2026-04-01'), 8, grasps)
    assert fired, 'no lot change detected: the scenario needs one'
    live2 = _tracker(library_from_model(_model()), cfg)  # again, to read the change's step
    steps = [live2.add(*g) for g in grasps[: fired[0] + 1]]
    change = steps[-1].change
    assert change is not None and change.ended is not None
    component = live2.component
    restarted = _restarted(live, tmp_path / 'lots.json')
    lot = grasps[fired[0] + 1 - change.onset :]
    mark = LotMark('detected', onset=change.onset, ended_lot=change.ended.lot_id)
    assert _resume(restarted, lot, dataclasses.replace(mark, component=component)) == []
    _same(restarted, live)
    more: list[GraspTuple] = []  # and they go on alike
    cell = SimCell(SimConfig(), 'f2', 'chili', 90001, date='2026-04-01')
    for g in grasps[12:]:
        cell.observe()
        cell.grasp(g[1])
    _play(live, cell, 4, more)
    for g in more:
        restarted.add(*g)
    _same(restarted, live)


def test_resume_after_an_announced_change_equals_the_live_tracker(tmp_path: Path) -> None:
    live = _tracker(library_from_model(_model()))
    grasps: list[GraspTuple] = []
    _play(live, SimCell(SimConfig(), 'f1', 'green_onion', 90000), 6, grasps)
    ended = live.lot_id
    event = live.new_lot('announced', 1e10)
    assert event.ended is not None and event.ended.lot_id == ended
    lot: list[GraspTuple] = []
    _play(live, SimCell(SimConfig(), 'f3', 'chili', 90002, date='2026-04-01'), 5, lot)
    restarted = _restarted(live, tmp_path / 'lots.json')
    assert _resume(restarted, lot, LotMark('announced', ended_lot=ended)) == []
    _same(restarted, live)


def test_a_change_the_dead_node_did_not_journal_is_detected_and_journaled_by_the_refit(
    tmp_path: Path,
) -> None:
    """Killed between the firing grasp's record and its ``lot`` record: the refit (the same
    calls) fires on that grasp again, journals the change and reports it once."""
    live = _tracker(library_from_model(_model()))
    grasps: list[GraspTuple] = []
    _play(live, SimCell(SimConfig(), 'f1', 'green_onion', 90000), 12, grasps)
    fired = _play(live, SimCell(SimConfig(), 'f2', 'chili', 90001, date='2026-04-01'), 8, grasps)
    assert fired
    journal = Journal(tmp_path)
    cell = SimCell(SimConfig(), 'f1', 'green_onion', 90000)  # the images, for the records
    for k, (_, depth, weight, t_s) in enumerate(grasps[: fired[0] + 1]):
        if k == 12:
            cell = SimCell(SimConfig(), 'f2', 'chili', 90001, date='2026-04-01')
        image, _ = cell.observe()
        cell.grasp(depth)
        journal.append_grasp(
            Grasp(ros_messages.image_to_mm(ros_messages.mm_to_image(image)), depth, weight, t_s)
        )
    journal.close()

    journal = Journal(tmp_path)
    assert journal.report.lots == 0 and journal.count_since_reset == fired[0] + 1
    reports = ReportsLog(strict=True)
    worker = TrendWorker(_tracker(library_from_model(_model())), reports, journal)
    changes = reports.changes
    items = [LabelledItem(np.asarray(f, dtype=np.float32), d, w, t) for f, d, w, t in grasps]
    worker.resume(items[: fired[0] + 1], journal.report.last_change)
    journal.close()
    assert [c.event.reason for c in changes] == ['detected'] and changes[0].changes == 1
    back = Journal(tmp_path)
    mark = back.report.last_change
    assert back.report.lots == 1 and mark is not None and mark.onset == changes[0].event.onset
    assert mark.t_s == grasps[fired[0]][3]
    assert back.count_since_reset == mark.onset  # the next restart resumes the new lot
    np.testing.assert_allclose(worker.posterior.Z, live_at(grasps[: fired[0] + 1]), atol=1e-9)


def live_at(grasps: list[GraspTuple]) -> np.ndarray:
    """Z of a live tracker fed these grasps."""
    t = _tracker(library_from_model(_model()))
    for g in grasps:
        t.add(*g)
    return t.posterior.Z


def test_a_component_that_left_the_mixture_is_rebuilt_from_the_library() -> None:
    """The component a detection chose, no longer among the mixture's newest lots, starts
    the resumed lot from the library as it did from the mixture."""
    library = library_from_model(_model())
    old = library.records[0].lot_id
    full = _tracker(library)  # the mixture that had it
    cut = _tracker(library, LotConfig(max_components=1))  # the newest training lot only
    assert full._components is not None and cut._components is not None
    assert old not in cut._components.names and old in full._components.names
    lot: list[GraspTuple] = []
    _play(_tracker(library), SimCell(SimConfig(), 'f2', 'chili', 90001), 3, lot)
    full.resume(lot[:2], 2, old)
    cut.resume(lot[:2], 2, old)
    assert full.component == cut.component == old
    np.testing.assert_allclose(cut.posterior.Z, full.posterior.Z, rtol=0, atol=1e-9)
    cut.resume(lot[:2], 2, 'gone')
    assert cut.component == 'population'
