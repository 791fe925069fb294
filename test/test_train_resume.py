"""A killed `trendid train` resumes from its training checkpoint to the uninterrupted model."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import torch
from test_train_cache import weights

from trendid_ros.cli.main import main
from trendid_ros.cli.train import checkpoint_path
from trendid_ros.core.model import GraspModel
from trendid_ros.core.model.resume import KILL_AT_ENV

TRAIN = ['train', '--sim', '--sessions', '2', '--grasps', '12', '--no-progress']
TRAIN += ['--stage1-epochs', '4', '--stage2-epochs', '30']
"""4 simulated sessions, inputs auto (the default): each candidate's two stages, then the
pick's (9 phases), short."""
EVERY = ['--checkpoint-every', '3']
"""A checkpoint inside stage 1 (epoch 3 of 4) and every 3 stage-2 epochs."""
WAIT_S = 300.0
"""Bound on a training run (only a failing run comes near it)."""

Blob = dict[str, Any]


def kill_at(cmd: list[str], ckpt: Path, log: Path, phase: int, epoch: int) -> Blob:
    """Run cmd until it kills itself (SIGKILL) right after writing the checkpoint of
    ``phase``'s epoch ``epoch`` (the trainer's test hook, `resume.KILL_AT_ENV`); that
    checkpoint."""
    env = dict(os.environ, **{KILL_AT_ENV: f'{phase}:{epoch}'})
    with log.open('w') as err:
        proc = subprocess.run(cmd, env=env, stderr=err, timeout=WAIT_S)
    assert proc.returncode == -signal.SIGKILL, f'not killed at the checkpoint: {log.read_text()}'
    blob: Blob = torch.load(ckpt, weights_only=False)
    at, state = loop(blob)
    assert (at, state['epoch']) == (phase, epoch)
    return blob


def loop(blob: Blob) -> tuple[int, Blob]:
    """(phase, state) of the phase in progress in a training checkpoint."""
    out: tuple[int, Blob] | None = blob['ranks'][0]['loop']
    assert out is not None, 'the checkpoint holds no phase in progress'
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

    # phases: volume's stage 1 and 2, both's stage 1, its 4 stage 2s (the noise grid), the pick's
    first = kill_at(cmd, ckpt, tmp_path / 'first.log', 0, 3)  # stage 1's epoch 3 of 4
    assert 'extractor' in loop(first)[1] and not out.exists()
    second = kill_at([*cmd, '--resume'], ckpt, tmp_path / 'second.log', 3, 6)
    assert 'sched' in loop(second)[1]  # a stage 2, of a later candidate
    assert 'resumed from' in (tmp_path / 'second.log').read_text()
    assert len(second['ranks'][0]['results']) == 3  # the phases done (0-2) are kept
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
