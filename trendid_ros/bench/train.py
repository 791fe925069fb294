"""Training time on the paper-sized simulated data (20 sessions x 45 grasps by default).

`select_and_train` with ``val_frac = 0`` and inputs ``both``: no early stopping, so the workload is
fixed (docs/BENCHMARKS.md). The sessions are of one factory (f1), so that the model has one
training calibration, which the node uses by default (a model trained on several factories'
volumes has none and the node would refuse every image). ``cpu_seconds``: this process's CPU
time meanwhile.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

from trendid_ros.bench.config import BenchConfig
from trendid_ros.bench.timing import torch_threads
from trendid_ros.core.model import GraspModel, TrainConfig, select_and_train
from trendid_ros.core.sim import SimConfig, generate_dataset


def bench_train(
    cfg: BenchConfig, over: GraspModel | None = None
) -> tuple[GraspModel, GraspModel, dict[str, Any]]:
    """The trained model, the no-trend base model over its F, ``train.{seconds, ...}``.

    The base model (``trend_dim = 0``, the `finetune` competitor's, as `trendid evaluate`
    trains it) is trained after the timed training, its time in ``base_seconds``, over the
    trained model, or over ``over`` (``trendid bench --model``: its F and inputs).
    """
    t0 = time.perf_counter()
    sim = SimConfig(sessions_per_material=cfg.train_sessions_per_material, n_factories=1)
    sessions = generate_dataset(sim)
    data_s = time.perf_counter() - t0
    tc = TrainConfig(val_frac=0.0)
    tc = replace(tc, model=replace(tc.model, inputs='both'))
    tc = tc.quick() if cfg.train_quick else tc
    with torch_threads(cfg.train_threads):
        t0, c0 = time.perf_counter(), time.process_time()
        model = select_and_train(sessions, tc)
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
        t0 = time.perf_counter()
        base_tc = replace(tc, model=replace(tc.model, trend_dim=0))
        base = select_and_train(sessions, base_tc, base=model if over is None else over)
        base_s = time.perf_counter() - t0
    return (
        model,
        base,
        {
            'base_seconds': base_s,
            'seconds': seconds,
            'cpu_seconds': cpu,
            'samples': float(sum(len(s) for s in sessions)),
            'epochs': float(tc.stage2_epochs),
            'stage1_epochs': float(tc.stage1_epochs),
            'sessions': float(len(sessions)),
            'threads': float(cfg.train_threads),
            'data_seconds': data_s,
        },
    )
