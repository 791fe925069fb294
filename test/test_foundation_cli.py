"""The `trendid` command line exists, with every subcommand and clear usage errors."""

from __future__ import annotations

import pytest

from helpers import run, script
from trendid_ros.cli.errors import CliError, failed, refused
from trendid_ros.cli.main import SUBCOMMANDS, main


def test_help_lists_every_subcommand() -> None:
    result = run([script('trendid'), '--help'])
    assert result.returncode == 0, result.stderr
    for name in ('simulate', 'train', 'evaluate', 'replay', 'bench', 'demo'):
        assert name in result.stdout


@pytest.mark.parametrize('name', SUBCOMMANDS)
def test_subcommand_help(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    # In this process: the parser the script runs (its start-up is test_help_lists_...).
    with pytest.raises(SystemExit) as done:
        main([name, '--help'])
    assert done.value.code == 0, capsys.readouterr().err
    assert f'trendid {name}' in capsys.readouterr().out


def test_unknown_subcommand_is_a_usage_error() -> None:
    result = run([script('trendid'), 'frobnicate'])
    assert result.returncode == 2
    assert "invalid choice: 'frobnicate'" in result.stderr


def test_no_subcommand_is_a_usage_error() -> None:
    result = run([script('trendid')])
    assert result.returncode == 2
    assert 'COMMAND' in result.stderr


OUT = ['--out', '/nonexistent/never-written.json']
"""Refused before anything is written."""


@pytest.mark.parametrize(
    ('argv', 'message'),
    [
        (['evaluate', *OUT, '--threads', '0'], 'trendid evaluate: --threads must be >= 1, got 0'),
        (
            ['evaluate-lots', *OUT, '--threads', '0'],
            'trendid evaluate-lots: --threads must be >= 1',
        ),
        (['spread', *OUT, '--sections', 'bogus'], 'trendid spread: sections must be among'),
        (
            ['bench', *OUT, '--bag', '/nonexistent.mcap'],
            'trendid bench: --bag /nonexistent.mcap: no',
        ),
        (['demo', '--cells', '1'], 'trendid demo: --cells needs at least 2, got 1'),
    ],
)
def test_a_refusal_is_one_line_and_exit_2(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    # One guard in cli/main.py words every subcommand's refusal the same way.
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.strip().splitlines() == [err.strip()]
    assert err.startswith(message), err


def test_the_script_exits_with_the_refusal() -> None:
    result = run([script('trendid'), 'demo', '--cells', '1'])
    assert result.returncode == 2, result.stderr
    assert result.stderr == 'trendid demo: --cells needs at least 2, got 1\n', result.stderr


def test_the_guard_converts_domain_errors() -> None:
    with pytest.raises(CliError) as refusal, refused(ValueError):
        raise ValueError('bad option')
    assert (refusal.value.code, str(refusal.value)) == (2, 'bad option')
    with pytest.raises(CliError) as failure, failed(OSError, prefix='model failed: '):
        raise OSError('disk')
    assert (failure.value.code, str(failure.value)) == (1, 'model failed: disk')
    with pytest.raises(KeyError), failed(OSError):
        raise KeyError('not converted')
