"""Lot changes in the node over DDS: detected, announced, journaled, resumed, the library.

The test plays the cell in closed loop (the node's depth grasped in the simulator, its weight
published) with the shipped model: one simulated lot (f1 green onion), then, unannounced,
another (f2 chili, a new factory and material). Ground truth is where the cell switched. The
kill -9 cases run the node as a real process, the damaged library in the test process
(test/node_in_process.py).
"""

from __future__ import annotations

import json
import signal
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from node_harness import (
    WAIT_S,
    CellClient,
    cell_client,
    log_on_failure,
    node_in_process,
    start_node,
    wait_until,
)
from trendid_interfaces.msg import LotChange, LotStart

from trendid_ros.core.lots import (
    LIBRARY_NAME,
    LotConfig,
    LotLibrary,
    LotTracker,
    library_from_model,
    model_fingerprint,
)
from trendid_ros.core.model import GraspModel
from trendid_ros.core.sim import SimCell, SimConfig
from trendid_ros.demo.models import SHIPPED_TREND
from trendid_ros.nodes import ros_messages
from trendid_ros.nodes.cell_calibration import as_params
from trendid_ros.nodes.journal import Journal
from trendid_ros.nodes.lot_store import DAMAGED_SUFFIX

pytestmark = [pytest.mark.ros, pytest.mark.slow]

F1 = as_params(SimConfig().calibration('f1'))
"""The node parameters of factory f1's cell calibration (the shipped model sees volumes)."""
FIRST, SECOND = 12, 8
"""Grasps of the first lot, then at most this many of the second before a detection."""
FEW = 6
"""The detection must come within this many grasps of the second lot."""
SENSITIVE = 4.0
"""``lot_change_threshold`` of the detection test: the shipped model (32 px, trained briefly)
at the default threshold 6 does not see this change within 10 grasps when the lots follow a
minute apart (at 4 it fires on the chili lot's 3rd grasp, none in the onion lot); how often
the default detects, on the evaluation's models, is `trendid evaluate-lots`' to say."""


def _cell(factory: str, material: str, seed: int, date: str) -> SimCell:
    return SimCell(SimConfig(), factory, material, seed, date=date)


def _grasp(c: CellClient, cell: SimCell) -> float:
    """One closed-loop cycle; returns the image stamp (as on the wire) once the node updated."""
    image_mm, t_s = cell.observe()
    n = len(c.trends)
    _, depth = c.decide(c.image(image_mm, t_s))
    c.weigh(cell.grasp(depth))
    wait_until(lambda: len(c.trends) > n, WAIT_S, 'the Trend update')
    return ros_messages.stamp_to_s(ros_messages.s_to_stamp(t_s))


def _stamp(m: LotChange) -> float:
    return ros_messages.stamp_to_s(m.header.stamp)


def test_an_unannounced_lot_change_is_detected_published_and_survives_kill_9(
    tmp_path: Path,
) -> None:
    state = tmp_path / 'state'
    params = {'model_path': str(SHIPPED_TREND), 'state_dir': str(state), **F1}
    params |= {'image_reliability': 'reliable', 'diagnostics_period_s': 0.2}
    params |= {'lot_change_threshold': SENSITIVE}
    a = _cell('f1', 'green_onion', 90000, '2026-03-01')
    b = _cell('f1', 'chili', 90001, '2026-04-01')  # the same cell (calibration), another lot
    with start_node(tmp_path, params) as node, cell_client() as c, log_on_failure(node):
        c.wait_ready()
        for _ in range(FIRST):
            _grasp(c, a)
        assert c.lot_changes == [], 'a lot change inside one simulated lot (a false alarm)'
        b.t_s = a.t_s + 60.0  # the next lot a minute later in the same stream
        stamps = []
        while not c.lot_changes and len(stamps) < SECOND:
            stamps.append(_grasp(c, b))
        wait_until(lambda: bool(c.lot_changes), 5.0, 'a LotChange')  # published with it
        (m,) = c.lot_changes
        assert m.reason == LotChange.REASON_DETECTED and m.score > 0
        assert _stamp(m) in stamps, 'stamped with the image of the grasp that fired it'
        k = stamps.index(_stamp(m))
        assert k < FEW, f'detected after {k + 1} grasps of the new lot'
        assert 1 <= m.onset <= LotConfig().max_onset  # it may reach back into the old lot
        assert m.grasps_in_lot == FIRST + k + 1 - m.onset
        assert m.lot_changes == 1 and m.ended_lot and m.component
        for _ in range(3):  # a few grasps into the new lot, then die
            stamps.append(_grasp(c, b))
        in_lot = m.onset + len(stamps) - k - 1
        wait_until(lambda: c.counter('grasps_in_lot') == in_lot, WAIT_S, 'diagnostics')
        assert c.counter('lot_changes_detected') == 1
        component = c.diag['lot_component']  # chosen again over the new lot's first grasps
        before = c.trends[-1].copy()
        c.leave()  # before the kill (CellClient.leave says why)
        node.popen.send_signal(signal.SIGKILL)
        assert node.wait(10.0) == -signal.SIGKILL

    model = GraspModel.load(SHIPPED_TREND)
    library = LotLibrary.load(state / LIBRARY_NAME, model_fingerprint(model))
    ended = [r for r in library.records if r.lot_id == m.ended_lot]
    assert len(ended) == 1 and ended[0].grasps == m.grasps_in_lot and ended[0].source == 'local'
    assert Journal(state).report.lots == 1

    with start_node(tmp_path, params) as node, cell_client() as c, log_on_failure(node):
        c.wait_ready()  # trend/state is transient local: the resumed state arrives at once
        np.testing.assert_allclose(c.trends[-1], before, rtol=0, atol=1e-9)
        wait_until(lambda: c.counter('grasps_in_lot') == in_lot, WAIT_S, 'diagnostics')
        assert c.counter('labelled_grasps_resumed') == in_lot
        assert c.counter('lot_changes_detected') == 1 and c.diag['lot_component'] == component
        assert c.lot_changes == []  # the change of the previous life is not published again
        r = c.reset()  # an announced change: published too, and the lot joins the library
        assert r.success
        wait_until(lambda: bool(c.lot_changes), WAIT_S, 'the announced LotChange')
        (m2,) = c.lot_changes
        assert m2.reason == LotChange.REASON_ANNOUNCED and m2.score == 0.0
        assert (m2.grasps_in_lot, m2.onset, m2.lot_changes) == (in_lot, 0, 2)
        assert m2.component == 'population' and m2.ended_lot
        wait_until(lambda: c.counter('lot_changes_announced') == 1, WAIT_S, 'diagnostics')
        assert node.stop() == 0
    library = LotLibrary.load(state / LIBRARY_NAME, model_fingerprint(model))
    assert {m.ended_lot, m2.ended_lot} <= {r.lot_id for r in library.records}


def test_a_damaged_library_file_is_set_aside_and_the_node_runs_on_the_seed(
    tmp_path: Path,
) -> None:
    state = tmp_path / 'state'
    state.mkdir()
    (state / LIBRARY_NAME).write_text('{"lots": [{"lot_id": 3')  # torn by hand
    params = {'model_path': str(SHIPPED_TREND), 'state_dir': str(state), **F1}
    params |= {'image_reliability': 'reliable', 'diagnostics_period_s': 0.2}
    params |= {'lot_change_threshold': SENSITIVE}
    a = _cell('f1', 'green_onion', 90000, '2026-03-01')
    with (
        node_in_process(tmp_path, params) as node,
        cell_client(beside=node) as c,
        log_on_failure(node),
    ):
        c.wait_ready()
        wait_until(lambda: c.diag.get('lot_library') == 'damaged', WAIT_S, 'diagnostics')
        assert c.diag_level == DiagnosticStatus.WARN
        model = GraspModel.load(SHIPPED_TREND)
        assert c.counter('lot_library_lots') == len(model.sessions)  # the seed library
        assert (state / (LIBRARY_NAME + DAMAGED_SUFFIX)).read_text().startswith('{"lots"')
        for _ in range(2):
            _grasp(c, a)
        assert c.reset().success
        wait_until(lambda: bool(c.lot_changes), WAIT_S, 'the announced LotChange')
        assert node.stop() == 0
    assert 'lot library' in node.log_text() and 'unusable' in node.log_text()
    saved = json.loads((state / LIBRARY_NAME).read_text())  # written afresh, loadable
    assert saved
    library = LotLibrary.load(state / LIBRARY_NAME, model_fingerprint(model))
    assert len(library.records) == len(model.sessions) + 1


def test_a_lot_announced_with_a_known_batch_starts_from_its_record_and_resumes(
    tmp_path: Path,
) -> None:
    """``lot/start`` with the batch of a library lot: the Trend starts at that lot's start
    state before any grasp (trend/state), also after a kill -9; an unknown batch starts from
    the population. The library lot was closed offline by a cell told batch B9."""
    model = GraspModel.load(SHIPPED_TREND)
    library = library_from_model(model)
    sender = LotTracker(model, cfg=LotConfig(detect=False), library=library, cell='cell1')
    sender.new_lot(material='chili', batch='B9')
    cell = _cell('f3', 'chili', 90002, '2026-05-01')
    for _ in range(12):
        image_mm, t_s = cell.observe()
        depth = 0.5 * (SimConfig().depth_min_mm + SimConfig().depth_max_mm)
        feat = model.features(image_mm[None], SimConfig().calibration('f3'))[0]
        sender.add(feat, depth, cell.grasp(depth), t_s)
    record = sender.close()
    assert record is not None and record.batch == 'B9' and record.material == 'chili'
    state = tmp_path / 'state'
    state.mkdir()
    library.save(state / LIBRARY_NAME)
    params = {'model_path': str(SHIPPED_TREND), 'state_dir': str(state)}
    params |= {'image_reliability': 'reliable', 'diagnostics_period_s': 0.2}
    params |= as_params(SimConfig().calibration('f3'))
    start = np.asarray(record.start_state).reshape(2, -1)
    with start_node(tmp_path, params) as node, cell_client() as c, log_on_failure(node):
        c.wait_ready()
        m = c.lot_start('B9', 'chili')
        assert m.reason == LotChange.REASON_ANNOUNCED and m.component == record.lot_id
        wait_until(lambda: c.diag.get('lot_component') == record.lot_id, WAIT_S, 'diagnostics')
        np.testing.assert_allclose(c.trends[-1], start, rtol=0, atol=1e-9)
        c.leave()  # before the kill (CellClient.leave says why)
        node.popen.send_signal(signal.SIGKILL)
        assert node.wait(10.0) == -signal.SIGKILL
    with start_node(tmp_path, params) as node, cell_client() as c, log_on_failure(node):
        c.wait_ready()  # the journaled announcement puts the batch's start back
        np.testing.assert_allclose(c.trends[-1], start, rtol=0, atol=1e-9)
        wait_until(lambda: c.diag.get('lot_component') == record.lot_id, WAIT_S, 'diagnostics')
        c.pub_lot_start.publish(LotStart(batch='x' * 300))  # refused, counted, nothing changes
        key = 'rejected.lot_start_malformed'
        wait_until(lambda: c.counter(key) == 1, WAIT_S, 'the refusal')
        assert c.lot_changes == [] and c.diag.get('lot_component') == record.lot_id
        m = c.lot_start('B10')
        assert m.component == 'population' and len(c.lot_changes) == 1
        prior = np.asarray(model.prior.mean).reshape(2, -1)
        wait_until(lambda: np.allclose(c.trends[-1], prior, atol=1e-9), WAIT_S, 'the prior')
        assert node.stop() == 0
