"""`trendid demo --plant` end to end over DDS, small: a shift, a candidate trained on the
journals, validate's decision followed (PROMOTE: the swap into every running cell; KEEP: the
current model stays), no grasp lost, no process left, the table in the JSON."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from helpers import alive, run_watching, script
from trendid_ros.cli.main import main
from trendid_ros.core.lots import model_fingerprint
from trendid_ros.core.model import GraspModel
from trendid_ros.nodes.journal_sessions import JournalLots

CELLS, LOTS, AFTER, GRASPS = 2, 2, 1, 12
TARGET, TOL = 6.0, 0.75
SHIPPED = Path(__file__).resolve().parents[1] / 'models' / 'default.pt'
LINE = re.compile(
    r'^    (cell[12]) +(L[123]) +(current|candidate) +grasp +(\d+)/\d+  depth +[\d.]+ mm  '
    r'predicted +[\d.]+ \+- +[\d.]+ g  weighed +([\d.]+) g  (in|OUT of) tolerance$'
)


@pytest.mark.ros
@pytest.mark.slow
def test_plant_demo_trains_validates_and_follows_the_decision(tmp_path: Path) -> None:
    cmd = [script('trendid'), 'demo', '--plant', '--cells', str(CELLS)]
    cmd += ['--environments', str(LOTS), '--grasps', str(GRASPS), '--quick-train']
    cmd += ['--out', str(tmp_path)]
    code, out, err, children = run_watching(cmd)
    logs = '\n'.join(f'--- {f.name}:\n{f.read_text()[-3000:]}' for f in tmp_path.glob('*.log'))
    assert code == 0, out + err + logs

    # one host for every cell, a sim_cell per lot and cell, simulate/train/validate; none left
    hosts = [c for c in children.values() if 'trendid_ros.nodes.fleet_host' in c]
    cells = [c for c in children.values() if 'trendid_ros.nodes.sim_cell' in c]
    commands = sorted(
        c.split('trendid_ros.cli.main')[1].split()[0]
        for c in children.values()
        if 'trendid_ros.cli.main' in c
    )
    assert len(hosts) == 1 and 'cells:=[cell1,cell2]' in hosts[0], children
    assert len(cells) == CELLS * (LOTS + AFTER), children
    assert commands == ['simulate', 'train', 'validate'], children
    assert {pid: c for pid, c in children.items() if alive(pid)} == {}

    # validate's table and decision are printed; the JSON keeps them; exit code and rule agree
    report = json.loads((tmp_path / 'demo_plant.json').read_text())
    v = report['validate']
    assert v['decision'] in ('promote', 'keep')
    promoted = v['decision'] == 'promote'
    after = 'candidate' if promoted else 'current'
    assert report['model_after'] == after

    # a live line per grasp, under the current model until the decision, then the one in force
    lines = [m for m in map(LINE.match, out.splitlines()) if m]
    assert len(lines) == CELLS * (LOTS + AFTER) * GRASPS, out
    served = {(m.group(2), m.group(3)) for m in lines}
    assert served == {('L1', 'current'), ('L2', 'current'), ('L3', after)}, served
    said = 'PROMOTE: the candidate is swapped' if promoted else 'KEEP: the cells keep the current'
    assert f'5. validate said {said}' in out, out
    assert v['exit_code'] == (0 if v['decision'] == 'promote' else 3)
    assert re.search(rf'^{v["decision"].upper()} \(clause: {v["rule"]["clause"]}\)', out, re.M)
    assert re.search(rf'^validate: {v["decision"].upper()} \(clause', out, re.M), out
    assert '--quick' in report['train']['command'] and 'quick' in out
    assert 'not an evaluation' in report['note'] and 'not an evaluation' in out

    # the candidate trained on the shipped sessions and each cell's L1, never on L2 (held out)
    candidate = GraspModel.load(tmp_path / 'candidate.pt')
    current = GraspModel.load(SHIPPED)
    names = {s.name for s in candidate.sessions}
    assert {s.name for s in current.sessions} <= names
    for cell in ('cell1', 'cell2'):
        assert any(n.startswith(f'{cell}-lot1-') for n in names), names
        assert not any(n.startswith(f'{cell}-lot2-') for n in names), names
    validated = json.loads((tmp_path / 'validate.json').read_text())
    fresh = [lot['name'] for lot in validated['fresh']['lots']]
    assert sorted(n.split('-t')[0] for n in fresh) == ['cell1-lot2', 'cell2-lot2']

    # PROMOTE: the swap happened in every cell (its answer and /diagnostics name the
    # candidate); KEEP: no cell was swapped
    new, old = model_fingerprint(candidate), model_fingerprint(current)
    assert report['fingerprints'] == {'current': old, 'candidate': new}
    for cell, c in report['cells'].items():
        assert ('swap' in c) == promoted, c.keys()
        if promoted:
            s = c['swap']
            assert s['success'] and s['fingerprint'] == new
            assert s['diagnostics_fingerprint'] == new
            assert s['fingerprint_before'] == old != new
            assert s['diagnostics_model'] == str(tmp_path / 'candidate.pt')
            assert s['refit_grasps'] == GRASPS  # the held-out lot, the current one at the swap
            assert s['swap_s'] > 0

        # no labelled grasp lost across the swap: the journal holds every grasp the cell made
        sessions = list(JournalLots(tmp_path / 'plant_state' / cell))
        assert sum(len(x) for x in sessions) == c['grasps_made'] == (LOTS + AFTER) * GRASPS
        assert c['journal']['grasps'] == c['grasps_made'] and not c['journal']['bad_records']
        assert len(sessions) == LOTS + AFTER

    # the table's figures are those of the grasps (after: on the model in force)
    for cell, c in report['cells'].items():
        for part in ('before', 'after'):
            mine = [
                x
                for x in report['lots']
                if x['cell'] == cell and (x['phase'] == 'after') == (part == 'after')
            ]
            assert {x['model'] for x in mine} == {after if part == 'after' else 'current'}
            w = np.concatenate([x['weight_g'] for x in mine])
            mu = np.concatenate([x['mean_g'] for x in mine])
            assert c[part]['grasps'] == len(w) == (LOTS if part == 'before' else AFTER) * GRASPS
            assert c[part]['mae_g'] == pytest.approx(np.abs(w - mu).mean())
            assert c[part]['success_rate'] == pytest.approx(np.mean(np.abs(w - TARGET) <= TOL))
        assert c['held_out']['name'].startswith(f'{cell}-lot2-')
    row = re.compile(r'^(cell[12]) +(f[12]) +2 +24 +[\d.]+ +[\d.]+ +1 +12 ', re.M)
    assert len(row.findall(out)) == CELLS, out
    assert ('after the swap (candidate)' if promoted else 'after: kept (current)') in out

    # the files, at the paths printed
    for role in ('summary', 'figure'):
        found = re.search(rf'^{role}: (.+)$', out, re.M)
        assert found is not None, out
        assert Path(found.group(1)).parent == tmp_path
    assert (tmp_path / 'plant_before_after.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_plant_demo_refuses_one_cell(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['demo', '--plant', '--cells', '1', '--out', str(tmp_path)]) == 1
    assert '--plant needs at least 2 cells' in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []  # refused before anything started


def test_plant_options_need_plant(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['demo', '--after', '2', '--out', str(tmp_path)]) == 2
    assert '--after and --quick-train go with --plant' in capsys.readouterr().err
