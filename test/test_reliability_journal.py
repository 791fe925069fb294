"""A torn journal is recovered, never fatal: cut the last record at every byte offset.

A kill -9 mid-append leaves a prefix of the last record (any length, from its first byte to
all but its newline), or a filesystem may leave zeros after it. For every one of those, the
journal opens, holds exactly the earlier records bit for bit, reports the torn bytes, cuts
them off the file, and takes the next append as if nothing had happened.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from trendid_ros.core.session import Grasp
from trendid_ros.nodes.journal import JOURNAL_NAME, Journal


def _grasp(i: int) -> Grasp:
    rng = np.random.default_rng(100 + i)
    img = rng.uniform(300, 400, (3, 4)).astype(np.float32)
    img[0, i % 4] = np.nan
    return Grasp(img, 10.0 + i / 3, 5.0 + i / 7, 1000.0 + 29.5 * i)


def _same(a: Grasp, b: Grasp) -> bool:
    images = np.array_equal(a.image_mm, b.image_mm, equal_nan=True)
    return images and (a.depth_mm, a.weight_g, a.t_s) == (b.depth_mm, b.weight_g, b.t_s)


def _write(state: Path, n: int, reset_after: int | None = None) -> bytes:
    j = Journal(state)
    for i in range(n):
        j.append_grasp(_grasp(i), decided_depth_mm=math.nan if i % 2 else 20.0)
        if reset_after == i:
            j.append_reset()
    j.close()
    return (state / JOURNAL_NAME).read_bytes()


def test_last_record_torn_at_every_byte_offset_is_cut_and_the_rest_kept(tmp_path: Path) -> None:
    n = 4
    full = _write(tmp_path / 'src', n)
    last = full.rstrip(b'\n').rfind(b'\n') + 1
    assert 100 < len(full) - last < 1000  # a real record, every offset below is tried
    path = tmp_path / 'state' / JOURNAL_NAME
    path.parent.mkdir()
    for cut in range(last, len(full)):
        path.write_bytes(full[:cut])
        j = Journal(path.parent)
        r = j.report
        assert (r.grasps, r.torn_bytes, r.damaged_lines) == (n - 1, cut - last, 0), cut
        assert all(_same(g, _grasp(i)) for i, g in enumerate(j.since_reset))
        assert path.stat().st_size == last
        j.append_grasp(_grasp(n - 1))
        j.close()
        assert path.read_bytes() == full, f'append after a cut at {cut} differs from the original'
    whole = Journal(path.parent)
    assert (whole.report.grasps, whole.report.torn_bytes) == (n, 0)


def test_zeros_or_garbage_after_the_last_record_are_cut(tmp_path: Path) -> None:
    full = _write(tmp_path, 3)
    path = tmp_path / JOURNAL_NAME
    for tail in (b'\x00' * 4096, b'\x00' * 7 + b'\n', b'deadbeef {"kind":"grasp"', b'\n\n'):
        path.write_bytes(full + tail)
        j = Journal(tmp_path)
        assert (j.report.grasps, j.report.torn_bytes) == (3, len(tail))
        assert path.read_bytes() == full
        j.close()


def test_torn_record_after_a_reset_keeps_the_reset(tmp_path: Path) -> None:
    """Grasps 0-2, reset, grasps 3-4 with 4 torn: the refit set is exactly grasp 3."""
    full = _write(tmp_path, 5, reset_after=2)
    path = tmp_path / JOURNAL_NAME
    last = full.rstrip(b'\n').rfind(b'\n') + 1
    path.write_bytes(full[: last + (len(full) - last) // 2])
    j = Journal(tmp_path)
    assert (j.report.grasps, j.report.resets) == (4, 1)
    assert len(j.since_reset) == 1 and _same(j.since_reset[0], _grasp(3))
