"""`trendid demo` end to end on the shipped models: live lines, table, JSON, figures, and no
process left behind."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from node_harness import BIN

from helpers import alive, as_from_a_shell, note_children, run_watching
from trendid_ros.core.average_quantity import compliance, tolerable_negative_error
from trendid_ros.core.lots import LotConfig, LotTracker, library_from_model
from trendid_ros.core.model import GraspModel, TrackerConfig
from trendid_ros.core.sim import SimConfig
from trendid_ros.demo.config import Environment
from trendid_ros.demo.models import SHIPPED_NO_TREND, SHIPPED_TREND
from trendid_ros.demo.sim_check import oracle_success
from trendid_ros.nodes import ros_messages
from trendid_ros.nodes.topics import NODE_NAME

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ENVS, GRASPS, SHOTS = 2, 7, 5
PERIOD_S = 0.2
"""Cell period of the test: ample time for each Trend update before the next image."""
TARGET, TOL = 6.0, 0.75
LINE = re.compile(
    r'^    grasp +(\d+)/\d+  depth +([\d.]+) mm  predicted +([\d.]+) \+- +([\d.]+) g  '
    r'weighed +([\d.]+) g  (in|OUT of) tolerance$'
)


def _run_demo(out_dir: Path) -> tuple[str, str, dict[int, str]]:
    """Run the demo; its stdout, stderr and every child (pid: command line) seen meanwhile."""
    cmd = [str(BIN / 'trendid'), 'demo', '--environments', str(ENVS), '--grasps', str(GRASPS)]
    cmd += ['--period', str(PERIOD_S), '--out', str(out_dir)]
    code, out, err, children = run_watching(cmd)
    logs = '\n'.join(f'--- {f.name}:\n{f.read_text()[-3000:]}' for f in out_dir.glob('*.log'))
    assert code == 0, out + err + logs
    return out, err, children


def _offline(
    model: GraspModel, runs: list[dict[str, Any]]
) -> list[tuple[np.ndarray, np.ndarray, list[int]]]:
    """(weights, predicted means, detections) of one model's runs redone in-process on the
    same depths: the cells' 16UC1 images, one LotTracker (the node's: seeded library, lot
    detection) fed every grasp before the one predicted, across the environments in order
    (the demo never resets the node); detections: 1-based grasps of each run that fired."""
    tracker = LotTracker(
        model, TrackerConfig(), LotConfig(), library_from_model(model), '/trend/' + NODE_NAME
    )
    out = []
    for r in runs:
        env = Environment(r['factory'], r['material'], r['seed'], r['start_s'], r['condition'])
        cell = env.cell(SimConfig())
        calibration = SimConfig().calibration(r['factory'])  # sim_cell gives the node its own
        weights, means, fired = [], [], []
        for k, depth in enumerate(r['grasps']['depth_mm']):
            image_mm, t_s = cell.observe()
            image = ros_messages.image_to_mm(ros_messages.mm_to_image(image_mm, '16UC1'))
            feat = model.features(image[None], calibration)[0]
            means.append(tracker.posterior.predict(model, feat, np.array([depth]), t_s)[0][0])
            weights.append(cell.grasp(float(depth)))
            if tracker.add(feat, depth, weights[-1], t_s).change is not None:
                fired.append(k + 1)
        out.append((np.array(weights), np.array(means), fired))
    return out


def test_demo_runs_both_models_and_leaves_no_process(tmp_path: Path) -> None:
    out, err, children = _run_demo(tmp_path)

    # a host per model (the driver's, serving cell /trend or /no_trend) and a cell per run were
    # separate processes, and none is left
    hosts = [c for c in children.values() if 'trendid_ros.nodes.fleet_host' in c]
    cells = [c for c in children.values() if 'trendid_ros.nodes.sim_cell' in c]
    assert len(hosts) == 2 and len(cells) == 2 * ENVS, children
    assert sorted(h.split('cells:=[')[1].split(']')[0] for h in hosts) == ['no_trend', 'trend']
    left = {pid: c for pid, c in children.items() if alive(pid)}
    assert left == {}, f'left behind: {left}'

    # the shipped models, no training
    assert 'models/default.pt' in out and 'models/no_trend.pt' in out, out
    assert 'training the' not in out + err

    # one live line per grasp, per model and environment
    grasps = [LINE.match(line) for line in out.splitlines() if line.startswith('    grasp')]
    assert len(grasps) == 2 * ENVS * GRASPS and all(grasps), out
    rows = np.array([[float(m.group(k)) for k in (1, 2, 3, 5)] for m in grasps if m])
    ok = np.array([m.group(6) == 'in' for m in grasps if m])
    assert np.array_equal(ok, np.abs(rows[:, 3] - TARGET) <= TOL)
    assert np.array_equal(rows[:, 0], np.tile(np.arange(1, GRASPS + 1), 2 * ENVS))

    # the JSON holds the printed grasps; its weights are the simulator's at those depths
    summary = json.loads((tmp_path / 'demo.json').read_text())
    paths = {'trend': SHIPPED_TREND, 'no_trend': SHIPPED_NO_TREND}
    models = {method: GraspModel.load(path) for method, path in paths.items()}
    runs = summary['runs']
    assert [(r['environment'], r['method']) for r in runs] == [
        (env, method)
        for env in ('f1_green_onion_seed90000', 'f2_chili_seed90001')
        for method in ('trend', 'no_trend')
    ]
    offline = {m: _offline(models[m], [r for r in runs if r['method'] == m]) for m in paths}
    for k, r in enumerate(runs):
        g = {name: np.array(v) for name, v in r['grasps'].items()}
        printed = rows[k * GRASPS : (k + 1) * GRASPS]
        np.testing.assert_allclose(printed[:, 1], g['depth_mm'], atol=0.051)
        np.testing.assert_allclose(printed[:, 2], g['mean_g'], atol=0.0051)
        np.testing.assert_allclose(printed[:, 3], g['weight_g'], atol=0.0051)
        # the simulator gives the same weights at those depths, and the node predicted each
        # grasp with the Trend of all grasps before it (no decision ran on a stale state),
        # carried across the unannounced lot change, and detected the same changes
        weights, means, fired = offline[r['method']][k // 2]
        np.testing.assert_allclose(g['weight_g'], weights, rtol=0, atol=1e-9)
        np.testing.assert_allclose(g['mean_g'], means, rtol=0, atol=1e-6)
        assert [n['grasp'] for n in r['lot_changes']] == (fired if r['method'] == 'trend' else [])
        assert all(n['reason'] == 'detected' for n in r['lot_changes'])
        if r['method'] == 'trend':  # one trend/state per labelled grasp, z of dimension 2
            assert g['trend_z'].shape == (GRASPS, 2)
        first, after = g['weight_g'][:SHOTS], g['weight_g'][SHOTS:]
        err_first = np.abs(first - g['mean_g'][:SHOTS]).mean()
        for key, w in (('success_first', first), ('success_after', after)):
            assert r['scores'][key] == pytest.approx(np.mean(np.abs(w - TARGET) <= TOL))
        assert r['scores']['mae_first_g'] == pytest.approx(err_first)

    # the table: a row per environment and model, and the pooled rows
    table = out[out.index('environment   ') :]
    for name in ('f1_green_onion_seed90000', 'f2_chili_seed90001', 'all 2 environments'):
        assert re.search(rf'^{name} +Trend +[\d.]+', table, re.M), table
    assert len(re.findall(r'^ +no Trend +[\d. ]+$', table, re.M)) == ENVS + 1, table
    pooled = summary['methods']['trend']
    pooled_row = re.search(r'^all 2 environments +Trend +([\d. ]+)$', table, re.M)
    assert pooled_row is not None
    assert float(pooled_row.group(1).split()[2]) == pytest.approx(pooled['success'], abs=0.005)
    # the physics oracle's own closed loop on each environment, a row under its models
    assert len(re.findall(r'^ +oracle +[\d. ]+$', table, re.M)) == ENVS + 1, table
    for r in runs[::2]:
        env = Environment(r['factory'], r['material'], r['seed'], r['start_s'], r['condition'])
        ok = oracle_success(env, SimConfig(), GRASPS, 64)
        assert summary['oracle_success'][r['environment']]['all'] == pytest.approx(ok.mean())

    # the pack table: each run judged by the e-mark's rules, one grasp a pack
    packs = out[out.index('packs (one grasp a pack') :]
    for k, r in enumerate(runs):
        c = compliance(r['grasps']['weight_g'], TARGET, tolerable_negative_error(TARGET).t1_g)
        assert r['compliance']['verdict'] == c.verdict
        assert r['compliance']['packs'] == GRASPS and r['compliance']['rejects'] == c.rejects
        if k % 2 == 0:
            row = rf'^{r["environment"]} +Trend +[\d.]+ +{GRASPS} +{c.below_t1} +{c.rejects} '
            assert re.search(row, packs, re.M), packs

    # the lot table: the second environment came unannounced; what the node saw of it
    lots = out[out.index('lot changes (') :]
    second = runs[2]['lot_changes']
    seen = f'detected at grasp {second[0]["grasp"]}' if second else 'not detected in'
    assert re.search(rf'^f2_chili_seed90001 +new +{seen}', lots, re.M), lots

    # the figures, at the paths printed
    for role in ('trend_space', 'adaptation', 'lots', 'summary'):
        path = Path(re.search(rf'^{role}: (.+)$', out, re.M).group(1))  # type: ignore[union-attr]
        assert path.parent == tmp_path and path.stat().st_size > 1000
        if role != 'summary':
            assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_ctrl_c_mid_environment_stops_every_child(tmp_path: Path) -> None:
    cmd = [str(BIN / 'trendid'), 'demo', '--environments', '1', '--out', str(tmp_path)]
    p = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        preexec_fn=as_from_a_shell,
    )
    assert p.stdout is not None
    children: dict[int, str] = {}
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(p.stdout or ()), daemon=True)
    reader.start()
    deadline = time.monotonic() + 120.0
    while not any(line.startswith('    grasp  3/') for line in lines):  # mid-environment
        assert p.poll() is None and time.monotonic() < deadline, ''.join(lines)
        note_children(p.pid, children)
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    assert p.wait(30.0) == 130
    reader.join(5.0)
    assert len(children) == 3, children  # two hosts and the first cell
    assert {pid: c for pid, c in children.items() if alive(pid)} == {}
    assert not any(line.startswith('    grasp 45/') for line in lines)
