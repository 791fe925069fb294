"""Layering: imports point one way (docs/ARCHITECTURE.md).

The core imports no ROS, no bag library, no plotting and not the evaluation above it; bag
I/O starts no rclpy; the node's ROS-free engine imports no ROS package; the evaluation
imports no ROS; the simulated cell imports no torch.
"""

from __future__ import annotations

import pkgutil
import sys

import pytest

import trendid_ros.core
from helpers import REPO, run

ROS_PACKAGES = ('rclpy', 'rcl_interfaces', 'rosbags', 'mcap', 'sensor_msgs', 'std_msgs')


def _modules(package: str) -> list[str]:
    root = REPO / package.replace('.', '/')
    return [f'{package}.{m.name}' for m in pkgutil.walk_packages([str(root)])]


def _loaded_after_import(modules: list[str]) -> set[str]:
    code = (
        'import sys\n'
        + ''.join(f'import {m}\n' for m in modules)
        + 'print("\\n".join(sorted(sys.modules)))'
    )
    result = run([sys.executable, '-c', code])
    assert result.returncode == 0, result.stderr
    return set(result.stdout.split())


def _tops(loaded: set[str]) -> set[str]:
    return {m.split('.')[0] for m in loaded}


def test_core_is_ros_free() -> None:
    modules = ['trendid_ros.core', *_modules('trendid_ros.core')]
    assert len(modules) >= 2, trendid_ros.core.__path__
    loaded = _loaded_after_import(modules)
    for forbidden in (*ROS_PACKAGES, 'matplotlib'):
        assert forbidden not in _tops(loaded), forbidden
    assert not {m for m in loaded if m.startswith('trendid_ros.evaluation')}


@pytest.mark.parametrize('package', ['trendid_ros.bagio'])
def test_bag_io_does_not_start_ros(package: str) -> None:
    loaded = _loaded_after_import([package, *_modules(package)])
    assert 'rclpy' not in loaded


def test_engine_imports_no_ros() -> None:
    loaded = _loaded_after_import(['trendid_ros.nodes.engine'])
    for forbidden in ROS_PACKAGES:
        assert forbidden not in _tops(loaded), forbidden


def test_evaluation_imports_no_ros() -> None:
    modules = ['trendid_ros.evaluation', *_modules('trendid_ros.evaluation')]
    loaded = _loaded_after_import(modules)
    for forbidden in ROS_PACKAGES:
        assert forbidden not in _tops(loaded), forbidden


def test_the_simulated_cell_and_the_simulator_import_no_torch() -> None:
    """The cell peer the node tests start by the dozen loads no model (torch: ~2 s a process)."""
    loaded = _loaded_after_import(['trendid_ros.nodes.sim_cell', 'trendid_ros.core.sim'])
    assert 'torch' not in _tops(loaded)
