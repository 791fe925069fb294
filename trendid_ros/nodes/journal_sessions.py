"""A node's journal read back as training sessions: one per lot, bad records named and skipped.

A ``state_dir`` holds ``journal.jsonl`` (:mod:`.journal`); its lots are `journal.read_lots`'s.
Lot k becomes a :class:`Session` ``<state_dir name>-lot<k>-t<first stamp>`` with its facts, split
into parts ``...-lot<k>p<j>-t<stamp>`` where its calibration or image size changes; bad records
are reported with ``file:line`` and skipped (``strict``: :class:`JournalReadError`), parts under
``min_grasps`` skipped and reported. The names, facts and bad records: docs/TOOLS.md ("Training
on what the cells recorded"). Read only, one lot's grasps in memory at a time: a
:class:`JournalLots` is read anew on each pass, its :attr:`JournalLots.report` filled as it
goes. ROS-free.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.session import Grasp, Session
from trendid_ros.core.volume import volume_problem
from trendid_ros.nodes.journal import (
    JOURNAL_NAME,
    BadRecord,
    JournaledLot,
    JournalScan,
    LotGrasp,
    grasp_of,
    read_lots,
)


class JournalReadError(ValueError):
    """A journal cannot be read, or (strict) holds a bad record; the message says where."""


def is_state_dir(path: Path) -> bool:
    """``path`` is a node's ``state_dir``: a directory with a ``journal.jsonl``."""
    return (path / JOURNAL_NAME).is_file()


@dataclass
class SessionsReport:
    """What reading a journal's lots found (filled as the sessions are taken)."""

    path: Path
    """The journal file."""
    lots: int = 0
    """Lots in the journal (empty ones included)."""
    sessions: int = 0
    """Sessions given (parts of split lots counted each)."""
    grasps: int = 0
    """Labelled grasps in those sessions."""
    bad: list[str] = field(default_factory=list)
    """``file:line: why`` of every bad record skipped."""
    small: list[str] = field(default_factory=list)
    """Why each lot part with fewer than ``min_grasps`` grasps was skipped."""
    unknown: int = 0
    """Intact records of a kind this version does not know (kept in the file, skipped)."""

    def summary(self) -> str:
        """One line and one indented line per skip, like the bags' summary."""
        why = [*self.bad, *self.small]
        unknown = f', {self.unknown} records of an unknown kind' if self.unknown else ''
        return (
            f'{self.path}: {self.sessions} sessions of {self.lots} lots used ({self.grasps} '
            f'labelled grasps), {len(self.small)} lot parts too small, {len(self.bad)} bad '
            f'records skipped{unknown}' + ''.join(f'\n  {w}' for w in why)
        )


Entry = LotGrasp[Grasp]


class JournalLots:
    """The lots of a ``state_dir``'s journal as sessions (module docstring)."""

    def __init__(
        self,
        state_dir: Path,
        min_grasps: int = 1,
        strict: bool = False,
        calibration: CellCalibration | None = None,
    ) -> None:
        """Read ``state_dir/journal.jsonl``; ``min_grasps`` >= 1 per session.

        ``calibration``: the one the grasps under none will be used under (their images are
        checked under it; the sessions still record none).
        """
        if min_grasps < 1:
            raise ValueError(f'min_grasps must be >= 1, got {min_grasps}')
        self.state_dir = Path(state_dir)
        self.path = self.state_dir / JOURNAL_NAME
        self.min_grasps = min_grasps
        self.strict = strict
        self.calibration = calibration
        self.report = SessionsReport(self.path)
        """What the latest pass found so far."""

    def __iter__(self) -> Iterator[Session]:
        """The sessions in journal order, one lot read at a time."""
        self.report = SessionsReport(self.path)
        try:
            f = open(self.path, 'rb')  # noqa: SIM115 - closed below, the generator may pause
        except OSError as e:
            raise JournalReadError(f'{self.path}: cannot read the journal: {e.strerror}') from e
        scan = JournalScan()
        with f:
            for lot in read_lots(f, _checked, scan, ordered=True, on_bad=self._bad):
                yield from self._sessions(lot)
                self.report.lots = lot.index + 1 if scan.lines else 0
                self.report.unknown = scan.unknown

    def _bad(self, bad: BadRecord) -> None:
        where = f'{self.path}:{bad.line}: {bad.why}'
        if self.strict:
            raise JournalReadError(where)
        self.report.bad.append(where)

    def _sessions(self, lot: JournaledLot[Grasp]) -> Iterator[Session]:
        """The sessions of one lot: one per run of one calibration and one image size."""
        runs: list[list[Entry]] = []
        for e in lot.grasps:
            cal = e.calibration if e.calibration is not None else self.calibration
            why = volume_problem(e.value.image_mm, cal) if cal is not None else None
            if why is not None:
                self._bad(BadRecord(e.line, 'grasp', f'grasp record: {why}'))
                continue
            last = runs[-1][-1] if runs else None
            if (
                last is None
                or last.calibration != e.calibration
                or last.value.image_mm.shape != e.value.image_mm.shape
            ):
                runs.append([])
            runs[-1].append(e)
        for j, run in enumerate(runs, 1):
            part = f'p{j}' if len(runs) > 1 else ''
            lines = f'{run[0].line}-{run[-1].line}'
            if len(run) < self.min_grasps:
                self.report.small.append(
                    f'{self.path}:{lines}: lot {lot.index}{part}: {len(run)} labelled grasps, '
                    f'fewer than {self.min_grasps}'
                )
                continue
            session = self._session(lot, run, part, lines)
            if len(runs) > 1:
                session.facts['journal_part'] = f'{j}/{len(runs)}'
            self.report.sessions += 1
            self.report.grasps += len(session)
            yield session

    def _session(
        self, lot: JournaledLot[Grasp], run: list[Entry], part: str, lines: str
    ) -> Session:
        grasps = [e.value for e in run]
        cal = run[0].calibration
        facts = {
            'source': 'journal',
            'state_dir': str(self.state_dir),
            'journal_lot': str(lot.index),
            'lot_start': lot.start,
            'journal_lines': lines,
        }
        if lot.material:
            facts['material'] = lot.material
        if lot.batch:
            facts['batch'] = lot.batch
        if cal is not None:
            facts['mm_per_px'] = repr(cal.mm_per_px)
        return Session(
            name=f'{self.state_dir.name}-lot{lot.index}{part}-t{grasps[0].t_s:.3f}',
            images_mm=np.stack([g.image_mm for g in grasps]),
            depths_mm=np.array([g.depth_mm for g in grasps], dtype=np.float64),
            weights_g=np.array([g.weight_g for g in grasps], dtype=np.float64),
            times_s=np.array([g.t_s for g in grasps], dtype=np.float64),
            facts=facts,
            calibration=cal,
        )


def _checked(body: dict[str, Any]) -> Grasp:
    """The grasp of a record if it can be trained on; ValueError naming what is wrong."""
    g = grasp_of(body)
    for name in ('t_s', 'depth_mm', 'weight_g'):
        if not math.isfinite(getattr(g, name)):
            raise ValueError(f'{name} is {getattr(g, name)}')
    if g.weight_g < 0:
        raise ValueError(f'negative weight {g.weight_g} g')
    if g.image_mm.ndim != 2 or not np.isfinite(g.image_mm).any():
        raise ValueError(f'image {g.image_mm.shape} has no valid depth pixel')
    return g
