"""Layering: the core imports no ROS and no bag library; bag I/O imports no rclpy."""

from __future__ import annotations

import pkgutil
import sys

import pytest

import trendid_ros.core
from helpers import REPO, run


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


def test_core_is_ros_free() -> None:
    modules = ['trendid_ros.core', *_modules('trendid_ros.core')]
    assert len(modules) >= 2, trendid_ros.core.__path__
    loaded = _loaded_after_import(modules)
    for forbidden in ('rclpy', 'rosbags', 'mcap', 'sensor_msgs', 'std_msgs'):
        assert not {m for m in loaded if m.split('.')[0] == forbidden}, forbidden


@pytest.mark.parametrize('package', ['trendid_ros.bagio'])
def test_bag_io_does_not_start_ros(package: str) -> None:
    loaded = _loaded_after_import([package, *_modules(package)])
    assert 'rclpy' not in loaded
