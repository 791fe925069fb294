"""A shift from a node's ``state_dir``: its journal, and the lot library beside it.

Read only (the journal is never opened for appending, a torn tail never cut, nothing created):
the node may be running. The journal (``journal.jsonl``, :mod:`trendid_ros.nodes.journal`)
gives every labelled grasp (image stamp, weight; images are not decoded) and every lot change
in file order; a lot begins where the node's restart rule puts it: after a ``reset`` record at
the next grasp, after a ``lot`` record at its first grasp stamped ``start_s`` or later (without
``start_s``: the ``onset`` grasps before the record), never before the current lot's start.
Damaged, torn or unknown records are skipped and counted in the notes; ``calibration``
records are read past (the report draws no calibration).

The journal records no Trend state and no target: the Trend comes from the lot library
(``lots.json``): the first and last state of each lot this node closed (``source`` ``local``)
within the journal's time span; the target and tolerance from the options.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from trendid_ros.core.lots import LIBRARY_NAME, LotLibrary, LotLibraryError
from trendid_ros.nodes.journal import JOURNAL_NAME, LotMark, decode_record
from trendid_ros.shift_report.data import (
    LotStart,
    ReportSourceError,
    ShiftData,
    TargetOptions,
    TrendTrace,
    next_lot_start,
    no_grasps,
    resolve_target,
)


def load_journal(state_dir: Path, options: TargetOptions) -> ShiftData:
    """The shift of ``state_dir`` (module docstring); ReportSourceError naming the file."""
    path = state_dir / JOURNAL_NAME
    t_s: list[float] = []
    weight_g: list[float] = []
    starts: list[LotStart] = []
    skipped = {'damaged': 0, 'torn': 0, 'unknown': 0}
    try:
        with open(path, 'rb') as f:
            for line in f:
                if not line.endswith(b'\n'):
                    skipped['torn'] += 1
                    continue
                body = decode_record(line[:-1])
                if body is None:
                    skipped['damaged'] += 1
                elif body.get('kind') == 'grasp':
                    grasp = _grasp(body)
                    if grasp is None:
                        skipped['unknown'] += 1
                        continue
                    t_s.append(grasp[0])
                    weight_g.append(grasp[1])
                elif body.get('kind') in ('reset', 'lot'):
                    try:
                        mark = LotMark.of(body)
                    except (KeyError, ValueError, TypeError):
                        skipped['unknown'] += 1
                        continue
                    starts.append(
                        next_lot_start(
                            starts,
                            t_s,
                            mark.reason,
                            mark.score,
                            mark.onset,
                            mark.start_s,
                            mark.material,
                            mark.batch,
                        )
                    )
                elif body.get('kind') == 'calibration':
                    continue  # the cell calibration in force: nothing the report draws
                else:
                    skipped['unknown'] += 1
    except OSError as e:
        raise ReportSourceError(f'{path}: cannot read the journal: {e.strerror or e}') from e
    if not t_s:
        raise no_grasps(path, 'journal')
    notes = [
        f'{n} {what} journal record{"s" if n > 1 else ""} skipped'
        for what, n in skipped.items()
        if n
    ]
    times = np.asarray(t_s, dtype=np.float64)
    if np.any(np.diff(times) < 0):
        notes.append('grasp stamps go backwards in places (the figures plot them as journaled)')
    trend, note = _library_trend(state_dir, float(times.min()), float(times.max()))
    notes += [note] if note else []
    target, tol, where = resolve_target(None, None, '', options, len(times), f'the journal {path}')
    return ShiftData(
        kind='journal',
        path=state_dir,
        t_s=times,
        weight_g=np.asarray(weight_g, dtype=np.float64),
        target_g=target,
        tolerance_g=tol,
        target_from=where,
        lot_starts=tuple(starts),
        trend=trend,
        notes=tuple(notes),
    )


def _grasp(body: dict[str, Any]) -> tuple[float, float] | None:
    """(stamp, weight) of a grasp record; None if they are missing or not finite."""
    try:
        t, w = float(body['t_s']), float(body['weight_g'])
    except (KeyError, TypeError, ValueError):
        return None
    return (t, w) if math.isfinite(t) and math.isfinite(w) else None


def _library_trend(state_dir: Path, t0: float, t1: float) -> tuple[TrendTrace | None, str]:
    """The first and last Trend state of this node's lots in [t0, t1]; else why not."""
    path = state_dir / LIBRARY_NAME
    if not path.exists():
        return None, f'no lot library ({LIBRARY_NAME}): the Trend figure is left out'
    try:
        fingerprint = json.loads(path.read_text(encoding='utf-8'))['fingerprint']
        library = LotLibrary.load(path, str(fingerprint))
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as e:
        reason = e if isinstance(e, LotLibraryError) else f'{path}: {e}'
        return None, f'lot library unusable ({reason}): the Trend figure is left out'
    lots = [
        r
        for r in library.records
        if r.source == 'local' and r.t_end_s >= t0 and r.t_start_s <= t1 and len(r.start_state)
    ]
    if not lots:
        return None, (
            f"the lot library ({LIBRARY_NAME}) holds no lot this node closed in the journal's "
            'time span: the Trend figure is left out'
        )
    d = len(lots[0].start_state) // 2
    times = [t for r in lots for t in (r.t_start_s, r.t_end_s)]
    z = [s[:d] for r in lots for s in (r.start_state, r.final_state)]
    what = (
        f'the lot library ({LIBRARY_NAME}): the Trend z at the first and last grasp of each of '
        f'the {len(lots)} lots this node closed (the journal records no Trend state; the '
        'current lot joins the library when it ends)'
    )
    return TrendTrace(np.asarray(times, dtype=np.float64), np.asarray(z), True, what), ''
