"""A shift from a node's ``state_dir``: its journal, and the lot library beside it.

Read only (the journal is never opened for appending, a torn tail never cut, nothing created):
the node may be running. The journal (``journal.jsonl``, :mod:`trendid_ros.nodes.journal`)
gives every labelled grasp (image stamp, weight; images are not decoded) and every lot change
in file order, its lots those of `journal.read_lots` (as a restart cuts them), and every
pack done (``pack`` records, each in the lot it was journaled in). Damaged, torn
or unknown records are skipped and counted in the notes; the calibration is not drawn.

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
from trendid_ros.core.packs import PackDone
from trendid_ros.nodes.journal import JOURNAL_NAME, JournalScan, read_lots
from trendid_ros.shift_report.data import (
    LotStart,
    ReportSourceError,
    ShiftData,
    TargetOptions,
    TrendTrace,
    no_grasps,
    resolve_target,
)


def load_journal(state_dir: Path, options: TargetOptions) -> ShiftData:
    """The shift of ``state_dir`` (module docstring); ReportSourceError naming the file."""
    path = state_dir / JOURNAL_NAME
    t_s: list[float] = []
    weight_g: list[float] = []
    starts: list[LotStart] = []
    packs: list[PackDone] = []
    pack_lot_first: list[int] = []
    scan = JournalScan()
    try:
        with open(path, 'rb') as f:
            for lot in read_lots(f, _weight, scan):
                m = lot.change
                if m is not None:
                    starts.append(LotStart(len(t_s), m.reason, m.score, m.material, m.batch))
                packs += lot.packs
                pack_lot_first += [len(t_s)] * len(lot.packs)
                t_s += [g.t_s for g in lot.grasps]
                weight_g += [g.value for g in lot.grasps]
    except OSError as e:
        raise ReportSourceError(f'{path}: cannot read the journal: {e.strerror or e}') from e
    if not t_s:
        raise no_grasps(path, 'journal')
    skipped = {'damaged': 0, 'torn': 0, 'unknown': scan.unknown}
    for b in scan.bad:
        skipped[b.kind if b.kind in skipped else 'unknown'] += 1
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
        packs=tuple(packs),
        pack_lot_first=tuple(pack_lot_first),
    )


def _weight(body: dict[str, Any]) -> float:
    """The weight of a grasp record; ValueError if it is missing or not finite."""
    w = float(body['weight_g'])
    if not math.isfinite(w):
        raise ValueError(f'weight_g is {w}')
    return w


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
