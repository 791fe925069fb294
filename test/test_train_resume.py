"""A killed `trendid train` resumes from its training checkpoint to the uninterrupted model."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from test_train_cache import weights

from trendid_ros.cli.main import main
from trendid_ros.cli.train import checkpoint_path
from trendid_ros.core.model import GraspModel

TRAIN = ['train', '--sim', '--sessions', '2', '--grasps', '12', '--no-progress']
TRAIN += ['--stage1-epochs', '4', '--stage2-epochs', '30']
"""4 simulated sessions, inputs auto (the default): each candidate's two stages, then the
pick's (9 phases), short."""
EVERY = ['--checkpoint-every', '3']
"""A checkpoint inside stage 1 (epoch 3 of 4) and every 3 stage-2 epochs."""
WAIT_S = 300.0
"""Bound on a wait for a checkpoint (only a failing run comes near it)."""

Blob = dict[str, Any]


def kill_at(cmd: list[str], ckpt: Path, log: Path, wanted: Callable[[Blob], bool]) -> Blob:
    """Run cmd, freeze it (SIGSTOP) at each new checkpoint and read it; SIGKILL it at the
    first that ``wanted`` accepts (the events: a checkpoint, then the one wanted)."""
    with log.open('w') as err:
        proc = subprocess.Popen(cmd, env=dict(os.environ), stderr=err)
        try:
            deadline = time.monotonic() + WAIT_S
            seen = None
            while True:
                assert proc.poll() is None, f'train ended first: {log.read_text()}'
                assert time.monotonic() < deadline, 'no wanted checkpoint appeared'
                stamp = ckpt.stat().st_mtime_ns if ckpt.exists() else None
                if stamp is not None and stamp != seen:
                    proc.send_signal(signal.SIGSTOP)
                    seen = ckpt.stat().st_mtime_ns
                    blob: Blob = torch.load(ckpt, weights_only=False)
                    if wanted(blob):
                        proc.send_signal(signal.SIGKILL)
                        break
                    proc.send_signal(signal.SIGCONT)
                time.sleep(0.01)
        finally:
            proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    return blob


def loop(blob: Blob) -> tuple[int, Blob] | None:
    out: tuple[int, Blob] | None = blob['ranks'][0]['loop']
    return out


def test_killed_training_resumes_to_the_uninterrupted_model(tmp_path: Path) -> None:
    """Killed twice (kill -9: inside stage 1's epochs, then inside a later candidate's stage
    2), resumed each time: exact equality (tolerance 0) of every weight and Trend state with
    an uninterrupted run. The checkpoint restores every state the training reads (weights,
    AdamW, the schedule, early stopping, the generators) and one machine computes the same
    numbers from the same state."""
    out = tmp_path / 'killed.pt'
    ckpt = checkpoint_path(out)
    cmd = [sys.executable, '-m', 'trendid_ros.cli.main', *TRAIN, '--out', str(out), *EVERY]
    cmd += ['--cache-dir', str(tmp_path / 'cache')]

    def in_stage1(blob: Blob) -> bool:
        at = loop(blob)
        return at is not None and at[0] == 0 and 'extractor' in at[1]

    def in_a_later_stage2(blob: Blob) -> bool:
        at = loop(blob)
        return at is not None and at[0] >= 3 and 'sched' in at[1]

    first = kill_at(cmd, ckpt, tmp_path / 'first.log', in_stage1)
    assert loop(first) is not None and not out.exists()
    second = kill_at([*cmd, '--resume'], ckpt, tmp_path / 'second.log', in_a_later_stage2)
    assert 'resumed from' in (tmp_path / 'second.log').read_text()
    assert len(second['ranks'][0]['results']) >= 3  # the phases done are kept
    resumed = subprocess.run(
        [*cmd, '--resume'], env=dict(os.environ), capture_output=True, text=True, timeout=WAIT_S
    )
    assert resumed.returncode == 0, resumed.stderr
    assert 'phases done, resuming at epoch' in resumed.stderr
    assert not ckpt.exists()  # removed once the model is written

    whole = tmp_path / 'whole.pt'
    assert main([*TRAIN, '--out', str(whole)]) == 0  # in memory, no checkpoints
    a, b = GraspModel.load(out), GraspModel.load(whole)
    assert all(torch.equal(x, y) for x, y in zip(weights(a), weights(b), strict=True))
    assert a.selection is not None and b.selection is not None
    assert a.selection.candidates == b.selection.candidates
