"""A killed `trendid train` resumes from its training checkpoint to the uninterrupted model."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import torch
from test_train_cache import weights

from trendid_ros.cli.main import main
from trendid_ros.cli.train import checkpoint_path
from trendid_ros.core.model import GraspModel

TRAIN = ['train', '--sim', '--sessions', '2', '--grasps', '12', '--quick', '--no-progress']
"""4 simulated sessions, inputs auto (the default): the selection's candidates, then the pick."""
WAIT_S = 300.0
"""Bound on the wait for the first checkpoint (only a failing run comes near it)."""


def test_killed_training_resumes_to_the_uninterrupted_model(tmp_path: Path) -> None:
    """Exact equality (tolerance 0) of every weight and Trend state: the checkpoint restores
    every state the training reads (weights, AdamW, scheduler, early stopping, generators),
    and one machine computes the same numbers from the same state."""
    out = tmp_path / 'killed.pt'
    ckpt = checkpoint_path(out)
    args = [*TRAIN, '--out', str(out), '--cache-dir', str(tmp_path / 'cache')]
    cmd = [sys.executable, '-m', 'trendid_ros.cli.main', *args, '--checkpoint-every', '5']
    log = tmp_path / 'killed.log'
    with log.open('w') as err:
        proc = subprocess.Popen(cmd, env=dict(os.environ), stderr=err)
        try:
            deadline = time.monotonic() + WAIT_S
            while not ckpt.exists():  # the event: the first training checkpoint is in place
                assert proc.poll() is None, f'train ended first: {log.read_text()}'
                assert time.monotonic() < deadline, 'no training checkpoint appeared'
                time.sleep(0.05)
            proc.send_signal(signal.SIGKILL)
        finally:
            proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    assert not out.exists() and ckpt.exists()

    resumed = subprocess.run(
        [*cmd, '--resume'], env=dict(os.environ), capture_output=True, text=True, timeout=WAIT_S
    )
    assert resumed.returncode == 0, resumed.stderr
    assert 'trendid train: resumed from' in resumed.stderr
    assert not ckpt.exists()  # removed once the model is written

    whole = tmp_path / 'whole.pt'
    assert main([*TRAIN, '--out', str(whole)]) == 0  # in memory, no checkpoints
    a, b = GraspModel.load(out), GraspModel.load(whole)
    assert all(torch.equal(x, y) for x, y in zip(weights(a), weights(b), strict=True))
    assert a.selection is not None and b.selection is not None
    assert a.selection.candidates == b.selection.candidates
