"""`trendid demo` (first version): closed loop over unseen environments, no process left."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest
from node_harness import BIN, tiny_model

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _children_of(pid: int) -> list[int]:
    out = []
    for entry in Path('/proc').iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / 'stat').read_text()
            except OSError:
                continue
            if int(stat.rsplit(')', 1)[1].split()[1]) == pid:
                out.append(int(entry.name))
    return out


def test_demo_runs_the_closed_loop_and_leaves_no_process(tmp_path: Path) -> None:
    cmd = [str(BIN / 'trendid'), 'demo', '--model', str(tiny_model()), '--environments', '2',
           '--grasps', '6', '--out', str(tmp_path)]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    pids: set[int] = set()
    while p.poll() is None:
        pids.update(_children_of(p.pid))
        try:
            p.wait(0.2)
        except subprocess.TimeoutExpired:
            pass
    out, err = p.communicate()
    assert p.returncode == 0, out + err
    assert out.count('  grasp ') == 12, out
    assert 'environment 2/2' in out and 'success' in out
    assert len(pids) >= 3  # the node and two cells were separate processes
    alive = [pid for pid in pids if Path(f'/proc/{pid}').exists()
             and 'zombie' not in (Path(f'/proc/{pid}/status').read_text().lower())]
    assert alive == [], f'left behind: {alive}'
    assert os.path.exists(tmp_path / 'grasp_weight_node.log')
