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
PACKAGES = ('trendid_ros', 'trendid_interfaces')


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

    # The workspace's own packages (not the venv's): trendid_interfaces imports and serialises,
    # and the installed trendid_ros's bag typestore reads its installed .msg files.
    ws = tmp_path / 'install'
    site = (
        Path('lib') / f'python{sys.version_info.major}.{sys.version_info.minor}' / 'site-packages'
    )
    env['PYTHONPATH'] = os.pathsep.join(str(ws / p / site) for p in PACKAGES)
    env['LD_LIBRARY_PATH'] = (
        f'{ws / "trendid_interfaces" / "lib"}{os.pathsep}{env["LD_LIBRARY_PATH"]}'
    )
    code = (
        'import trendid_interfaces, trendid_ros\n'
        'from rclpy.serialization import deserialize_message, serialize_message\n'
        'from trendid_interfaces.msg import LotChange\n'
        'from trendid_ros.bagio.layout import TYPESTORE, interface_msg_dir\n'
        'm = LotChange(reason=LotChange.REASON_ANNOUNCED, grasps_in_lot=5)\n'
        'raw = serialize_message(m)\n'
        'assert deserialize_message(raw, LotChange) == m\n'
        "got = TYPESTORE.deserialize_cdr(raw, 'trendid_interfaces/msg/LotChange')\n"
        "assert (got.reason, got.grasps_in_lot) == ('announced', 5), got\n"
        'print(trendid_interfaces.__file__, trendid_ros.__file__, interface_msg_dir())\n'
    )
    check = subprocess.run(  # cwd: not the repository, whose trendid_ros `-c` would import
        [sys.executable, '-c', code],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        cwd=tmp_path,
    )
    assert check.returncode == 0, check.stderr
    iface, ros, msg_dir = (Path(p) for p in check.stdout.split())
    assert iface.is_relative_to(ws / 'trendid_interfaces'), check.stdout
    assert ros.is_relative_to(ws / 'trendid_ros'), check.stdout
    assert msg_dir == ws / 'trendid_interfaces' / 'share' / 'trendid_interfaces' / 'msg'
    assert (msg_dir / 'GraspPrediction.msg').is_file()
