"""`trendid report` on what a real replay leaves behind: the node's state_dir and the bag
`trendid replay --record` wrote, from one run of a shipped bag into the live node over DDS.

Both reports must give the figures of the bag's own grasps (read_session), and the same ones.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from node_harness import BAGS, BIN, tiny_model
from shift_data import assert_figures, direct_figures

from trendid_ros.bagio import read_session
from trendid_ros.cli.main import main

pytestmark = [pytest.mark.ros, pytest.mark.slow]

BAG = BAGS / 'f2_green_onion_2026-03-02'
TARGET_G, TOL_G = 8.0, 1.0


def test_reports_from_a_replayed_state_dir_and_its_recording_agree(tmp_path: Path) -> None:
    rec, state = tmp_path / 'rec', tmp_path / 'state'
    cmd = [str(BIN / 'trendid'), 'replay', str(BAG), '--rate', '0', '--quiet']
    cmd += ['--model', str(tiny_model()), '--record', str(rec), '--state-dir', str(state)]
    # One lot: replay records no trend/lot_change, so a detector's false alarm would be in the
    # journal only (the lots are test_shift_report.py's subject).
    cmd += ['--param', 'lot_detection=false']
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stdout + done.stderr
    truth = read_session(BAG).session
    want = direct_figures(truth.weights_g.tolist(), TARGET_G, TOL_G)
    assert want['grasps'] == 45

    numbers = {}
    for name, source in (('journal', state), ('bag', rec)):
        out = tmp_path / f'{name}.json'
        args = ['report', str(source), '--out', str(tmp_path / f'{name}.html')]
        assert main([*args, '--json', str(out), '--target-g', '8', '--tol-g', '1']) == 0
        numbers[name] = json.loads(out.read_text())
        assert_figures(numbers[name], want)
        assert numbers[name]['t_start_s'] == truth.times_s[0]
        assert numbers[name]['t_end_s'] == truth.times_s[-1]
    assert numbers['bag']['trend_states'] == 45  # the node's trend/state after each grasp
    # The node's clean stop closed its one lot into lots.json: its first and last state.
    assert numbers['journal']['trend_states'] == 2
