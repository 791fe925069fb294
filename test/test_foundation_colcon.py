"""`colcon build` of the repository (both packages) installs the console scripts and messages."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from helpers import REPO, script

pytestmark = pytest.mark.slow

SCRIPTS = ('trendid', 'grasp_weight_node', 'sim_cell')


def test_colcon_build_installs_scripts_share_and_interfaces(tmp_path: Path) -> None:
    """The README's integrator path: the repository in src/, both packages in one build."""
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
    # The venv's ROS 2 wheels as the underlay (a ROS install: `source /opt/ros/jazzy/setup.bash`).
    env = dict(os.environ)
    env['PATH'] = f'{Path(sys.executable).parent}{os.pathsep}{env["PATH"]}'
    env['AMENT_PREFIX_PATH'] = env['CMAKE_PREFIX_PATH'] = sys.prefix
    result = subprocess.run(
        [script('colcon'), 'build', '--base-paths', 'src', 'src/trendid_ros/msg_schemas'],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert 'Summary: 2 packages finished' in result.stdout, result.stdout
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

    # The workspace's own trendid_interfaces (not the venv's) imports and serialises.
    ws = tmp_path / 'install' / 'trendid_interfaces'
    env['PYTHONPATH'] = str(
        ws / 'lib' / f'python{sys.version_info.major}.{sys.version_info.minor}' / 'site-packages'
    )
    env['LD_LIBRARY_PATH'] = f'{ws / "lib"}{os.pathsep}{env.get("LD_LIBRARY_PATH", "")}'
    code = (
        'import trendid_interfaces\n'
        'from rclpy.serialization import deserialize_message, serialize_message\n'
        'from trendid_interfaces.msg import LotChange\n'
        'm = LotChange(reason=LotChange.REASON_ANNOUNCED, grasps_in_lot=5)\n'
        'assert deserialize_message(serialize_message(m), LotChange) == m\n'
        'print(trendid_interfaces.__file__)\n'
    )
    check = subprocess.run(
        [sys.executable, '-c', code], capture_output=True, text=True, timeout=120, env=env
    )
    assert check.returncode == 0, check.stderr
    assert Path(check.stdout.strip()).is_relative_to(ws), check.stdout
    assert (ws / 'share' / 'trendid_interfaces' / 'msg' / 'GraspPrediction.msg').is_file()
