"""Training time on the paper-sized simulated data (20 sessions x 45 grasps by default).

Times `train_model` with the default `TrainConfig` (stage 1 on F, then ~1000 full-batch
stage-2 epochs) with ``train_threads`` torch threads; data generation is not timed.
"""

from __future__ import annotations

import time
from typing import Any

from trendid_ros.bench.config import BenchConfig
from trendid_ros.bench.timing import torch_threads
from trendid_ros.core.model.grasp_model import GraspModel
from trendid_ros.core.model.training import TrainConfig, train_model
from trendid_ros.core.sim import SimConfig, generate_dataset


def bench_train(cfg: BenchConfig) -> tuple[GraspModel, dict[str, Any]]:
    """The trained model and ``train.{seconds, samples, epochs, ...}``."""
    t0 = time.perf_counter()
    sessions = generate_dataset(SimConfig(sessions_per_material=cfg.train_sessions_per_material))
    data_s = time.perf_counter() - t0
    tc = TrainConfig().quick() if cfg.train_quick else TrainConfig()
    with torch_threads(cfg.train_threads):
        t0 = time.perf_counter()
        model = train_model(sessions, tc)
        seconds = time.perf_counter() - t0
    return model, {
        'seconds': seconds,
        'samples': float(sum(len(s) for s in sessions)),
        'epochs': float(tc.stage2_epochs),
        'stage1_epochs': float(tc.stage1_epochs),
        'sessions': float(len(sessions)),
        'threads': float(cfg.train_threads),
        'data_seconds': data_s,
    }
