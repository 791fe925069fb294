"""docs/INTERFACE.md is in the repository, linked, and names what the code declares."""

from __future__ import annotations

import subprocess

from builtin_interfaces.msg import Time

from helpers import REPO
from trendid_ros.nodes import diagnostics, topics
from trendid_ros.nodes.diagnostics import NodeStats, status_array
from trendid_ros.nodes.params import FIELDS

INTERFACE = (REPO / 'docs' / 'INTERFACE.md').read_text()


def test_readme_links_the_contract_in_the_repository() -> None:
    assert '](docs/INTERFACE.md)' in (REPO / 'README.md').read_text()


def test_nothing_points_outside_the_repository() -> None:
    tracked = subprocess.run(
        ['git', 'ls-files'], cwd=REPO, capture_output=True, text=True, check=True
    ).stdout.split()
    outside = '../' + 'shared'  # not spelled out, so this file does not match itself
    offenders = []
    for name in tracked:
        path = REPO / name
        if path.suffix in ('.py', '.md', '.yaml', '.xml', '.cfg', '.toml', '') and path.is_file():
            try:
                if outside in path.read_text():
                    offenders.append(name)
            except UnicodeDecodeError:
                continue
    assert offenders == []


def test_contract_names_every_parameter_topic_and_diagnostics_key() -> None:
    for name in FIELDS:
        assert f'| `{name}` |' in INTERFACE, name
    for name in (
        topics.IMAGE,
        topics.ROI,
        topics.WEIGHT,
        topics.EXECUTED_DEPTH,
        topics.INSERTION_DEPTH,
        topics.PREDICTION,
        topics.GRASP_PREDICTION,
        topics.TREND,
        topics.DIAGNOSTICS,
        topics.RESET_TREND,
    ):
        assert f'`{name}`' in INTERFACE, name
    arr = status_array('n', '/n', NodeStats(), {}, {}, Time())
    for kv in arr.status[0].values:
        assert f'`{kv.key}`' in INTERFACE, kv.key
    for reason in diagnostics.FAULTS:
        assert f'`{reason}`' in INTERFACE, reason
