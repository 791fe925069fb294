"""A `WorkerReports` for the tests that drive a `TrendWorker` directly: it keeps every report."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from trendid_ros.core.packs import PackDone
from trendid_ros.nodes.engine import LotChanged, Update


@dataclass
class ReportsLog:
    """Every report of a worker, each kind in its order; ``strict``: an error fails the test."""

    strict: bool = False
    """:meth:`failed` fails the test (a worker that must not fail)."""
    labelled_count: int = 0
    updates: list[Update | None] = field(default_factory=list)
    changes: list[LotChanged] = field(default_factory=list)
    library_changes: int = 0
    errors: list[Exception] = field(default_factory=list)
    packs: list[PackDone] = field(default_factory=list)

    def labelled(self) -> None:
        self.labelled_count += 1

    def updated(self, update: Update | None) -> None:
        self.updates.append(update)

    def lot_changed(self, change: LotChanged) -> None:
        self.changes.append(change)

    def library_changed(self) -> None:
        self.library_changes += 1

    def packed(self, done: PackDone) -> None:
        self.packs.append(done)

    def failed(self, error: Exception) -> None:
        if self.strict:
            pytest.fail(f'the worker reported {error!r}')
        self.errors.append(error)
