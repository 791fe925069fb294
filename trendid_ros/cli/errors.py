"""One error guard for every subcommand: a refusal or a failure becomes one line and a code.

A subcommand raises `CliError` (or converts a domain error with `refused` / `failed`) and
`main` prints ``trendid COMMAND: message`` on stderr and exits with the error's code:
2 for arguments or options refused before any work, 1 for a failure while working.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

USAGE = 2
"""Exit code of refused arguments or options."""
FAILED = 1
"""Exit code of a failure while working."""


class CliError(Exception):
    """A subcommand's refusal or failure, worded for the user."""

    def __init__(self, message: str, code: int = FAILED) -> None:
        super().__init__(message)
        self.code = code


def usage(message: str) -> CliError:
    """A refusal of the arguments (exit 2), to raise."""
    return CliError(message, USAGE)


@contextmanager
def refused(*errors: type[Exception]) -> Iterator[None]:
    """Turn ``errors`` raised inside into a refusal of the arguments (exit 2)."""
    try:
        yield
    except errors as e:
        raise CliError(str(e), USAGE) from e


@contextmanager
def failed(*errors: type[Exception], prefix: str = '') -> Iterator[None]:
    """Turn ``errors`` raised inside into a failure (exit 1), the message after ``prefix``."""
    try:
        yield
    except errors as e:
        raise CliError(f'{prefix}{e}', FAILED) from e
