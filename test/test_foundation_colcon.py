"""`colcon build` of the repository installs every console script under lib/trendid_ros."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from helpers import REPO, run, script

pytestmark = pytest.mark.slow

SCRIPTS = ('trendid', 'grasp_weight_node', 'sim_cell')


def test_colcon_build_installs_scripts_and_share(tmp_path: Path) -> None:
    src = tmp_path / 'src' / 'trendid_ros'
    tracked = subprocess.run(
        ['git', 'ls-files', '-co', '--exclude-standard'],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    for rel in tracked:
        if (REPO / rel).is_file():
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / rel, src / rel)
    result = run([script('colcon'), 'build', '--base-paths', 'src'], cwd=tmp_path, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    prefix = tmp_path / 'install' / 'trendid_ros'
    for name in SCRIPTS:
        assert (prefix / 'lib' / 'trendid_ros' / name).is_file(), name
    share = prefix / 'share' / 'trendid_ros'
    assert (share / 'package.xml').is_file()
    assert (
        prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'trendid_ros'
    ).is_file()
    for folder, pattern in (('launch', '*.launch.py'), ('config', '*.yaml')):
        shipped = sorted(p.name for p in (REPO / folder).glob(pattern))
        installed = sorted(p.name for p in (share / folder).glob(pattern))
        assert installed == shipped, folder
