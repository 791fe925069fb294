"""Packs over real DDS: the pack contract (``grasp/pack``), top-ups, a timeout, compliance keys.

The first test plays the cell itself with chosen weights, so each pack's path is known; the
second runs the node and ``sim_cell`` in closed loop under ``average_quantity`` with top-ups.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from node_harness import (
    WAIT_S,
    CellClient,
    cell_client,
    log_on_failure,
    sim_images,
    start_node,
    start_sim_cell,
    wait_until,
)
from trendid_interfaces.msg import PackStatus

from trendid_ros.core.average_quantity import compliance
from trendid_ros.nodes.journal import JOURNAL_NAME, read_lots

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _done(c: CellClient) -> list[PackStatus]:
    return [m for m in list(c.packs) if m.event == PackStatus.EVENT_DONE]


def _grasp_events(c: CellClient) -> list[PackStatus]:
    return [m for m in list(c.packs) if m.event == PackStatus.EVENT_GRASP]


def test_packs_top_up_time_out_and_report_compliance(tmp_path: Path) -> None:
    state = tmp_path / 'state'
    params = {
        'policy': 'average_quantity',
        'target_weight_g': 6.0,
        'pack_max_topups': 1,
        'pack_timeout_s': 3600.0,  # until the pack meant to time out (not a slow machine's)
        'diagnostics_period_s': 0.2,
        'lot_detection': False,
        'state_dir': str(state),
    }
    images, times = sim_images(5)
    weights = [6.5, 4.0, 1.0, 3.0, 6.1]  # filled; top-up then max_topups; timeout; filled
    with start_node(tmp_path, params) as node, cell_client() as c, log_on_failure(node):
        c.wait_ready()
        for i, (img, t, w) in enumerate(zip(images, times, weights, strict=True)):
            done_before = len(_done(c))
            c.decide(c.image(img, t))
            wait_until(lambda i=i: len(_grasp_events(c)) > i, WAIT_S, 'the pack of a decision')
            if i == 3:
                assert all(r.successful for r in c.set_params(pack_timeout_s=0.5))
            c.weigh(w)
            if i in (0, 2, 4):
                wait_until(lambda n=done_before: len(_done(c)) > n, WAIT_S, 'a pack done')
            if i == 3:
                wait_until(lambda: len(_done(c)) == 3, WAIT_S, 'the timeout')
        wait_until(lambda: c.counter('trend_updates') == 5, WAIT_S, 'every grasp labelled')
        wait_until(lambda: c.counter('lot_packs') == 4, WAIT_S, 'the lot packs')
        grasp = _grasp_events(c)
        assert [(m.pack_id, m.grasp) for m in grasp] == [(1, 1), (2, 1), (2, 2), (3, 1), (4, 1)]
        assert grasp[2].weight == pytest.approx(0.004)  # the pack holds 4 g before its top-up
        assert grasp[2].aim == pytest.approx(0.002)  # and the top-up aims at the deficit
        assert c.grasp_predictions[2].target_kg == pytest.approx(0.002)
        assert grasp[0].nominal == pytest.approx(0.006)
        assert grasp[0].tolerable_negative_error == pytest.approx(0.0006)  # Annex I, 6 g
        done = _done(c)
        assert [(m.pack_id, m.reason, m.grasp) for m in done] == [
            (1, 'filled', 1),
            (2, 'max_topups', 2),
            (3, 'timeout', 1),
            (4, 'filled', 1),
        ]
        assert [m.weight for m in done] == pytest.approx([0.0065, 0.005, 0.003, 0.0061])
        expected = compliance([6.5, 5.0, 3.0, 6.1], 6.0, 0.6, [1, 2, 1, 1])
        d = c.diag
        assert d['quantity_t1_g'] == '0.6' and d['quantity_t1_source'] == 'annex_i'
        assert d['packs_total'] == '4' and d['packs_timed_out'] == '1'
        assert d['lot_packs_below_t1'] == str(expected.below_t1) == '2'
        assert d['lot_pack_rejects'] == str(expected.rejects) == '1'
        assert float(d['lot_pack_mean_g']) == pytest.approx(expected.mean_g)
        assert float(d['lot_giveaway_pct']) == pytest.approx(expected.giveaway_pct, abs=0.01)
        assert float(d['lot_pack_grasps_per_pack']) == pytest.approx(1.25)
        assert d['lot_compliance'] == expected.verdict == 'does not comply: mean, tail, reject'
        assert d['pack_open_id'] == ''
        assert c.reset().success
        wait_until(lambda: c.diag.get('lot_compliance') == 'no packs', WAIT_S, 'a new lot')
    with open(state / JOURNAL_NAME, 'rb') as f:
        lots = list(read_lots(f, lambda body: float(body['weight_g'])))
    assert [p.pack_id for p in lots[0].packs] == [1, 2, 3, 4]
    assert [p.weight_g for p in lots[0].packs] == pytest.approx([6.5, 5.0, 3.0, 6.1])
    assert [g.value for g in lots[0].grasps] == pytest.approx(weights)  # top-ups labelled too
    assert lots[1].packs == []


def test_closed_loop_under_average_quantity_with_top_ups(tmp_path: Path) -> None:
    grasps = 30
    params = {
        'policy': 'average_quantity',
        'target_weight_g': 6.0,
        'tolerance_g': 0.75,
        'pack_max_topups': 2,
        'lot_detection': False,
    }
    with start_node(tmp_path, params) as node, cell_client() as c, log_on_failure(node):
        c.wait_ready()
        cell = start_sim_cell(
            tmp_path, {'seed': 4343, 'grasps': grasps, 'material': 'green_onion', 'factory': 'f1'}
        )
        assert cell.wait(120.0) == 0, cell.log_text()
        wait_until(lambda: c.counter('trend_updates') == grasps, WAIT_S, 'every update')
        done = _done(c)
        wait_until(lambda: c.counter('lot_packs') == len(_done(c)), WAIT_S, 'the pack keys')
        done = _done(c)
        grasp = _grasp_events(c)
        assert len(grasp) == grasps == c.counter('labelled_grasps_total')
        ids = [m.pack_id for m in grasp]
        assert ids == sorted(ids) and ids[0] == 1
        for m in done:  # a done pack holds exactly the grasps published under its id
            assert m.grasp == ids.count(m.pack_id) <= 3, m
            assert m.reason in ('filled', 'max_topups')
        open_grasps = grasps - sum(m.grasp for m in done)
        assert open_grasps == int(c.diag['pack_open_grasps'])
        weights = [1000 * m.weight for m in done]
        expected = compliance(weights, 6.0, 0.6, [m.grasp for m in done])
        assert c.diag['lot_compliance'] == expected.verdict
        assert int(c.diag['lot_pack_rejects']) == expected.rejects
