"""Shared lot knowledge on /fleet/lots: three real nodes over DDS on loopback, and the codec."""

from __future__ import annotations

import json
import math
import os
import signal
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from fleet_harness import fleet_client
from node_harness import WAIT_S, log_on_failure, sim_images, start_node, tiny_model, wait_until
from rclpy.node import Node
from trendid_interfaces.msg import LotRecord as LotRecordMsg

from trendid_ros.core.lots import LIBRARY_NAME, LotRecord, model_fingerprint
from trendid_ros.core.model import GraspModel
from trendid_ros.nodes import ros_messages
from trendid_ros.nodes.fleet_link import (
    FLEET_QOS,
    FLEET_TOPIC,
    MALFORMED,
    UNKNOWN_VERSION,
    FleetRefusedError,
    record_from_msg,
    record_to_msg,
)
from trendid_ros.nodes.spinner import background_spinner

pytestmark = pytest.mark.ros


def _cell(log_dir: Path, name: str) -> object:
    state = log_dir / name
    return start_node(
        log_dir,
        {'state_dir': str(state), 'diagnostics_period_s': 0.2, 'fleet_min_grasps': 3},
        ['-r', f'__ns:=/{name}'],
    )


def _record(fingerprint: str, d: int = 2, lot_id: str = 'cellX:1.000000') -> LotRecord:
    rng = np.random.default_rng(3)
    a = rng.normal(size=(2 * d, 2 * d))
    return LotRecord(
        lot_id=lot_id,
        material='rice',
        batch='R-7',
        cell='/cellX/grasp_weight_predictor',
        t_start_s=1.0,
        t_end_s=9.5,
        grasps=12,
        start_state=rng.normal(size=2 * d),
        final_state=rng.normal(size=2 * d),
        final_cov=a @ a.T + np.eye(2 * d),
        model_fingerprint=fingerprint,
        source='fleet',
    )


def test_record_round_trips_through_the_message_exactly() -> None:
    r = _record('ab' * 32)
    msg = record_to_msg(r, ros_messages.s_to_stamp(5.0))
    assert msg.format_version == LotRecordMsg.FORMAT_VERSION
    back = record_from_msg(msg, 4)
    assert back.to_json() == r.to_json()


@pytest.mark.parametrize(
    ('change', 'reason', 'why'),
    [
        ({'format_version': 1}, UNKNOWN_VERSION, 'format_version 1'),
        ({'lot_id': ''}, MALFORMED, 'empty lot_id'),
        ({'model_fingerprint': ''}, MALFORMED, 'empty model_fingerprint'),
        ({'cell': 'x' * 300}, MALFORMED, 'longer than'),
        ({'batch': 'x' * 300}, MALFORMED, 'batch longer than'),
        ({'start_state': [0.0, 1.0, 2.0]}, MALFORMED, 'state lengths'),
        ({'final_covariance': [1.0] * 4}, MALFORMED, 'state lengths'),
        ({'grasps': 0}, MALFORMED, 'no grasps'),
        ({'t_start_s': math.nan}, MALFORMED, 'stamps not finite'),
        ({'t_end_s': 0.5}, MALFORMED, 'before it starts'),
        ({'final_state': [0.0, math.inf, 0.0, 0.0]}, MALFORMED, 'not finite'),
        ({'start_state': [0.0, 1e9, 0.0, 0.0]}, MALFORMED, 'beyond'),
        ({'final_covariance': (-np.eye(4)).ravel().tolist()}, MALFORMED, 'PSD'),
    ],
)
def test_malformed_or_unknown_records_are_refused_with_the_reason(
    change: dict, reason: str, why: str
) -> None:
    msg = record_to_msg(_record('ab' * 32), ros_messages.s_to_stamp(5.0))
    for k, v in change.items():
        setattr(msg, k, v)
    with pytest.raises(FleetRefusedError, match=why) as e:
        record_from_msg(msg, 4)
    assert e.value.reason == reason


def test_a_state_of_another_dimension_is_refused() -> None:
    msg = record_to_msg(_record('ab' * 32, d=3), ros_messages.s_to_stamp(5.0))
    with pytest.raises(FleetRefusedError, match='6 state values, the model has 4'):
        record_from_msg(msg, 4)


def _library(state_dir: Path) -> dict:
    return json.loads((state_dir / LIBRARY_NAME).read_text())


@pytest.mark.slow
def test_a_lot_shorter_than_fleet_min_grasps_is_neither_sent_nor_added(tmp_path: Path) -> None:
    """cell1 closes a 2-grasp lot (min 3): cell2 hears nothing; a short record sent by hand
    is counted as short and not added."""
    images, times = sim_images(2)
    fp = model_fingerprint(GraspModel.load(tiny_model()))
    with fleet_client(['cell1', 'cell2']) as client, background_spinner() as spinner:
        a, b = _cell(tmp_path, 'cell1'), _cell(tmp_path, 'cell2')
        with a, b, log_on_failure(a, b):
            client.wait_ready()
            for i in range(2):
                depth = client.decide('cell1', images[i], times[i])
                client.grasp('cell1', depth, 6.0)
            wait_until(lambda: client.counter('cell1', 'grasps_in_lot') == 2, WAIT_S, 'grasps')
            assert client.reset('cell1').success
            wait_until(
                lambda: client.counter('cell1', 'lot_changes_announced') == 1, WAIT_S, 'change'
            )
            sender = Node('short_sender', context=spinner.context)
            spinner.add(sender)
            spinner.start()
            pub = sender.create_publisher(LotRecordMsg, FLEET_TOPIC, FLEET_QOS)
            wait_until(lambda: pub.get_subscription_count() >= 2, WAIT_S, 'the cells')
            short = replace(_record(fp, lot_id='short:1'), grasps=2)
            pub.publish(record_to_msg(short, ros_messages.s_to_stamp(1.0)))
            for c in ('cell1', 'cell2'):
                wait_until(lambda c=c: client.counter(c, 'fleet_lots_short') == 1, WAIT_S, c)
                assert client.counter(c, 'fleet_lots_added') == 0
            assert client.counter('cell1', 'fleet_lots_published') == 0
            assert client.counter('cell2', 'fleet_lots_heard') == 1  # only the hand-sent one


@pytest.mark.slow
def test_a_closed_lot_reaches_a_late_joiner_after_its_sender_was_killed(tmp_path: Path) -> None:
    """cell1 closes a lot announced with batch B1; cell2 hears it; cell1 dies by SIGKILL;
    cell3 starts later and gets the lot anyway (cell2's transient-local relay), adds it to its
    library on disk, and a lot it is told is B1 starts from it before any grasp."""
    images, times = sim_images(3)
    with fleet_client(['cell1', 'cell2', 'cell3']) as client:
        a, b = _cell(tmp_path, 'cell1'), _cell(tmp_path, 'cell2')
        with a, b, log_on_failure(a, b):
            client.cells = ['cell1', 'cell2']
            client.wait_ready()
            seeds = client.counter('cell2', 'lot_library_lots')
            assert seeds > 0  # the training sessions
            client.lot_start('cell1', 'B1')
            wait_until(lambda: client.counter('cell1', 'lot_changes_announced') == 1, WAIT_S, 'B1')
            for i in range(3):
                depth = client.decide('cell1', images[i], times[i])
                client.grasp('cell1', depth, 6.0 + 0.2 * i)
            wait_until(lambda: client.counter('cell1', 'grasps_in_lot') == 3, WAIT_S, 'grasps')
            assert client.reset('cell1').success  # an announced lot change: the lot closes
            wait_until(lambda: client.counter('cell2', 'fleet_lots_added') == 1, WAIT_S, 'heard')
            assert client.counter('cell2', 'lot_library_lots') == seeds + 1
            # cell1 also hears cell2's relay of its own lot: known, not added twice
            wait_until(lambda: client.counter('cell1', 'fleet_lots_known') >= 1, WAIT_S, 'echo')
            assert client.counter('cell1', 'fleet_lots_added') == 0
            os.kill(a.pid, signal.SIGKILL)
            assert a.wait(WAIT_S) == -signal.SIGKILL
            c = _cell(tmp_path, 'cell3')
            with c, log_on_failure(c):
                client.cells = ['cell3']
                client.wait_ready()
                wait_until(
                    lambda: client.counter('cell3', 'fleet_lots_added') == 1, WAIT_S, 'late join'
                )
                assert client.counter('cell3', 'lot_library_lots') == seeds + 1
                wait_until(
                    lambda: len(_library(tmp_path / 'cell3')['records']) == seeds + 1,
                    WAIT_S,
                    "cell3's library on disk",
                )
                lot_id = _library(tmp_path / 'cell3')['records'][-1]['lot_id']
                client.lot_start('cell3', 'B1')
                wait_until(
                    lambda: client.status('cell3', 'lot_component') == lot_id, WAIT_S, 'B1 start'
                )
                start = _library(tmp_path / 'cell3')['records'][-1]['start_state']
                wait_until(
                    lambda: np.allclose(client.trends['cell3'][-1].ravel(), start, atol=1e-9),
                    WAIT_S,
                    "cell3's Trend at the B1 lot's start",
                )
    got = _library(tmp_path / 'cell3')['records'][-1]
    sent = _library(tmp_path / 'cell2')['records'][-1]
    assert got['source'] == sent['source'] == 'fleet'
    assert got['cell'] == '/cell1/grasp_weight_predictor'
    assert got['grasps'] == 3 and got['lot_id'] == sent['lot_id'] and got['batch'] == 'B1'
    assert got['final_state'] == sent['final_state']  # exact: float64 on the wire


@pytest.mark.slow
def test_malformed_and_foreign_records_never_change_a_cell(tmp_path: Path) -> None:
    """Bad records are refused and counted; another model's are ignored; nothing changes:
    no library entry (in memory or on disk), no Trend message."""
    fp = model_fingerprint(GraspModel.load(tiny_model()))
    bad = []
    for change in (
        {'format_version': 7},
        {'final_state': [math.nan] * 4},
        {'final_covariance': (-np.eye(4)).ravel().tolist()},
        {'start_state': [1.0]},
    ):
        msg = record_to_msg(_record(fp, lot_id=f'bad:{len(bad)}'), ros_messages.s_to_stamp(1.0))
        for k, v in change.items():
            setattr(msg, k, v)
        bad.append(msg)
    foreign = record_to_msg(_record('cd' * 32, lot_id='other:1'), ros_messages.s_to_stamp(1.0))
    cells = ['cell1', 'cell2', 'cell3']
    nodes = [_cell(tmp_path, c) for c in cells]
    with (
        nodes[0],
        nodes[1],
        nodes[2],
        log_on_failure(*nodes),
        fleet_client(cells) as client,
        background_spinner() as spinner,
    ):
        client.wait_ready()
        sender = Node('bad_fleet_sender', context=spinner.context)
        spinner.add(sender)
        spinner.start()
        pub = sender.create_publisher(LotRecordMsg, FLEET_TOPIC, FLEET_QOS)
        wait_until(lambda: pub.get_subscription_count() >= 3, WAIT_S, 'the cells on the topic')
        lots = {c: client.counter(c, 'lot_library_lots') for c in cells}
        trends = {c: len(client.trends[c]) for c in cells}
        files = {c: (tmp_path / c / LIBRARY_NAME).exists() for c in cells}
        for msg in [*bad, foreign]:
            pub.publish(msg)
        for c in cells:
            wait_until(
                lambda c=c: client.counter(c, 'fleet_lots_heard') >= 5, WAIT_S, f'{c} heard'
            )
            wait_until(
                lambda c=c: (
                    client.counter(c, 'rejected.fleet_malformed') == 3
                    and client.counter(c, 'rejected.fleet_unknown_version') == 1
                    and client.counter(c, 'fleet_lots_other_model') == 1
                ),
                WAIT_S,
                f'{c} to count the refusals',
            )
            assert client.counter(c, 'lot_library_lots') == lots[c]
            assert client.counter(c, 'fleet_lots_added') == 0
            assert len(client.trends[c]) == trends[c]
            assert (tmp_path / c / LIBRARY_NAME).exists() == files[c]
