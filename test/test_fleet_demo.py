"""`trendid demo --cells 3` end to end over DDS, small: the receiver's lots start from the
records the senders closed (heard on /fleet/lots), deaf's do not; files; no process left."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from node_harness import WAIT_S

from helpers import alive, as_from_a_shell, note_children, run_watching, script
from trendid_ros.cli.main import main
from trendid_ros.core.lots import LIBRARY_NAME
from trendid_ros.nodes.topics import NODE_NAME

LOTS, GRASPS, FIRST = 2, 12, 5
TARGET, TOL = 6.0, 0.75
LINE = re.compile(
    r'^    (cell[123]|deaf) +(B[12]) +grasp +(\d+)/\d+  depth +[\d.]+ mm  predicted +[\d.]+ '
    r'\+- +[\d.]+ g  weighed +([\d.]+) g  (in|OUT of) tolerance$'
)


def _library(path: Path) -> list[dict]:
    return list(json.loads((path / LIBRARY_NAME).read_text())['records'])


@pytest.mark.ros
@pytest.mark.slow
def test_fleet_demo_receiver_starts_from_the_lots_the_senders_closed(tmp_path: Path) -> None:
    cmd = [script('trendid'), 'demo', '--cells', '3', '--environments', str(LOTS)]
    cmd += ['--grasps', str(GRASPS), '--out', str(tmp_path)]
    code, out, err, children = run_watching(cmd)
    logs = '\n'.join(f'--- {f.name}:\n{f.read_text()[-3000:]}' for f in tmp_path.glob('*.log'))
    assert code == 0, out + err + logs

    # one host for every cell, a sim_cell per lot and cell; none is left
    hosts = [c for c in children.values() if 'trendid_ros.nodes.fleet_host' in c]
    cells = [c for c in children.values() if 'trendid_ros.nodes.sim_cell' in c]
    assert len(hosts) == 1 and len(cells) == 3 * LOTS, children
    assert 'cells:=[cell1,cell2,cell3,deaf]' in hosts[0]
    assert {pid: c for pid, c in children.items() if alive(pid)} == {}

    # a live line per grasp: the senders' lots, then the receiver's and deaf's
    lines = [m for m in map(LINE.match, out.splitlines()) if m]
    assert len(lines) == 3 * LOTS * GRASPS, out
    met = {(m.group(1), m.group(2)) for m in lines}
    assert met == {('cell1', 'B1'), ('cell2', 'B2')} | {
        (c, b) for c in ('cell3', 'deaf') for b in ('B1', 'B2')
    }

    # the files, at the paths printed
    for role in ('summary', 'figure'):
        found = re.search(rf'^{role}: (.+)$', out, re.M)
        assert found is not None, out
        assert Path(found.group(1)).parent == tmp_path
    report = json.loads((tmp_path / 'demo_fleet.json').read_text())
    assert (tmp_path / 'fleet_cold_start.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert 'evaluate-fleet' in report['note'] and 'evaluate-fleet' in out

    # the senders' records went over DDS (heard on /fleet/lots) and into the receiver's library
    records = {r['lot_id']: r for r in report['records']}
    assert sorted(r['batch'] for r in records.values()) == ['B1', 'B2']
    assert all(r['grasps'] == GRASPS for r in records.values())
    heard = {r['lot_id']: r for r in _library(tmp_path / 'fleet_state' / 'cell3')}
    assert {i for i, r in heard.items() if r['source'] == 'fleet'} >= set(records)
    assert all(r['source'] != 'fleet' for r in _library(tmp_path / 'fleet_state' / 'deaf'))

    # each lot: the receiver starts from its sender's record of that batch, deaf does not
    assert [lot['batch'] for lot in report['lots']] == ['B1', 'B2']
    for lot, sender in zip(report['lots'], ('cell1', 'cell2'), strict=True):
        recv, deaf = lot['cells']['receiver'], lot['cells']['deaf']
        assert lot['sender'] == sender and recv['component'] == lot['sender_record']
        record = records[recv['component']]
        assert record['cell'] == f'/{sender}/{NODE_NAME}' and record['batch'] == lot['batch']
        assert recv['from_fleet'] and not deaf['from_fleet']
        assert deaf['component'] not in records and sender not in deaf['component']
        for c in (recv, deaf):  # the scores are those of the grasps
            w = np.array(c['weight_g'])
            assert len(w) == GRASPS
            err_first = np.abs(w - np.array(c['mean_g']))[:FIRST].mean()
            assert c['mae_first_g'] == pytest.approx(err_first)
            assert c['success_first'] == pytest.approx(np.mean(np.abs(w[:FIRST] - TARGET) <= TOL))
    assert report['rows']['receiver']['fleet_started'] == LOTS
    assert report['rows']['deaf']['fleet_started'] == 0
    assert re.search(r'^B1 +f1 +green_onion +cell1 B1 \(fleet\) +population', out, re.M), out


def test_fleet_demo_refuses_fewer_than_two_cells(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # main() is what the script exits with (test_foundation_cli runs the script itself)
    assert main(['demo', '--cells', '1', '--out', str(tmp_path)]) == 2
    assert '--cells needs at least 2' in capsys.readouterr().err


def test_fleet_demo_refuses_lots_too_short_to_share(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(['demo', '--cells', '3', '--grasps', '5', '--out', str(tmp_path)]) == 1
    assert 'grasps must be >= 10' in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []  # refused before anything started


@pytest.mark.ros
@pytest.mark.slow
def test_ctrl_c_mid_lot_stops_every_child(tmp_path: Path) -> None:
    cmd = [script('trendid'), 'demo', '--cells', '3', '--out', str(tmp_path)]
    p = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        preexec_fn=as_from_a_shell,
    )
    children: dict[int, str] = {}
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(p.stdout or ()), daemon=True)
    reader.start()
    deadline = time.monotonic() + WAIT_S
    while not any(' grasp  3/' in line for line in lines):  # the senders, mid-lot
        assert p.poll() is None and time.monotonic() < deadline, ''.join(lines)
        note_children(p.pid, children)
        time.sleep(0.05)
    note_children(p.pid, children)
    p.send_signal(signal.SIGINT)
    assert p.wait(WAIT_S) == 130
    reader.join(5.0)
    assert len(children) == 3, children  # the host and the first two senders' cells
    assert {pid: c for pid, c in children.items() if alive(pid)} == {}
