"""`trendid train` under torchrun: 2 CPU processes (gloo, loopback) against one process."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import torch

from trendid_ros.cli.main import main
from trendid_ros.core.model import GraspModel
from trendid_ros.core.model.select_inputs import online_scores
from trendid_ros.core.sim import SimConfig, generate_dataset

TRAIN = [
    '--sim',
    '--sessions',
    '2',
    '--grasps',
    '16',
    '--quick',
    '--no-progress',
    '--inputs',
    'both',
]
"""4 simulated sessions, the quick config, inputs both (F with BatchNorm, G, the volumes)."""
HELD_OUT = SimConfig(seed=99, sessions_per_material=1, grasps_per_session=24)
"""2 sessions none of the models trained on (another simulator seed)."""
SHOTS = 5
"""Grasps of a held-out session learnt as one batch before the first scored prediction."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


def held_out_mae(model: GraspModel) -> float:
    """Prequential MAE (g) on the held-out sessions, as the node runs the model."""
    scores, _ = online_scores(model, generate_dataset(HELD_OUT), SHOTS)
    return scores.mae_g


def test_two_processes_train_the_one_process_model(tmp_path: Path) -> None:
    """The final loss within 2% of one process's, and the held-out MAE within the spread of
    three one-process seeds (measured here: loss -4.4815 vs -4.4814; MAE 1.815 g vs 1.810 g,
    seeds 0-2 spread 1.810-2.487 g)."""
    torch.set_num_threads(1)
    env = dict(os.environ, MASTER_ADDR='127.0.0.1', GLOO_SOCKET_IFNAME='lo', OMP_NUM_THREADS='1')
    ddp_out = tmp_path / 'ddp.pt'
    ran = subprocess.run(
        [
            sys.executable,
            '-m',
            'torch.distributed.run',
            '--nnodes',
            '1',
            '--nproc-per-node',
            '2',
            '--master-addr',
            '127.0.0.1',
            '--master-port',
            str(free_port()),
            '-m',
            'trendid_ros.cli.main',
            'train',
            *TRAIN,
            '--out',
            str(ddp_out),
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert ran.returncode == 0, ran.stderr[-4000:]
    assert ran.stdout.count('by 2 processes') == 1  # rank 0 alone reports (and writes)
    ddp = GraspModel.load(ddp_out)
    assert len(ddp.sessions) == 4  # every rank's sessions' Trend trajectories, gathered

    singles = []
    for seed in (0, 1, 2):
        out = tmp_path / f'one{seed}.pt'
        assert (
            main(
                ['train', *TRAIN, '--inputs', 'both', '--train-seed', str(seed), '--out', str(out)]
            )
            == 0
        )
        singles.append(GraspModel.load(out))
    one = singles[0]  # the same seed as the torchrun run (0)
    loss, loss1 = ddp.info['stage2_loss'], one.info['stage2_loss']
    assert abs(loss - loss1) <= 0.02 * abs(loss1), (loss, loss1)
    maes = [held_out_mae(m) for m in singles]
    spread = max(maes) - min(maes)
    assert spread > 0
    assert abs(held_out_mae(ddp) - maes[0]) <= spread, (held_out_mae(ddp), maes)
