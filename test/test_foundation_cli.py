"""The `trendid` command line exists, with every subcommand and clear usage errors."""

from __future__ import annotations

import pytest

from helpers import run, script
from trendid_ros.cli.main import SUBCOMMANDS


def test_help_lists_every_subcommand() -> None:
    result = run([script('trendid'), '--help'])
    assert result.returncode == 0, result.stderr
    for name in ('simulate', 'train', 'evaluate', 'replay', 'bench', 'demo'):
        assert name in result.stdout


@pytest.mark.parametrize('name', SUBCOMMANDS)
def test_subcommand_help(name: str) -> None:
    result = run([script('trendid'), name, '--help'])
    assert result.returncode == 0, result.stderr
    assert f'trendid {name}' in result.stdout


def test_unknown_subcommand_is_a_usage_error() -> None:
    result = run([script('trendid'), 'frobnicate'])
    assert result.returncode == 2
    assert "invalid choice: 'frobnicate'" in result.stderr


def test_no_subcommand_is_a_usage_error() -> None:
    result = run([script('trendid')])
    assert result.returncode == 2
    assert 'COMMAND' in result.stderr
