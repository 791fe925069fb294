"""Shared data for the model tests: a small simulated dataset, a random and a quick model."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.model import (
    GraspModel,
    ModelConfig,
    TrainConfig,
    TrendPrior,
    select_and_train,
)
from trendid_ros.core.model.extractor import FeatureCNN
from trendid_ros.core.model.head import WeightHead
from trendid_ros.core.session import Session
from trendid_ros.core.sim import SimConfig, generate_dataset

SMALL_SIM = SimConfig(seed=7, sessions_per_material=4, grasps_per_session=24)
"""8 sessions of 24 grasps (64 px images)."""
TRAIN_SESSIONS = 6
"""The first sessions train; the rest are unseen."""


@lru_cache(maxsize=1)
def small_sessions() -> tuple[Session, ...]:
    """The small simulated dataset (cached per process)."""
    return tuple(generate_dataset(SMALL_SIM))


def random_model(
    cfg: ModelConfig | None = None,
    seed: int = 0,
    calibrations: tuple[CellCalibration, ...] = (SMALL_SIM.calibration('f1'),),
) -> GraspModel:
    """An untrained model with random weights (architecture tests), by default with the
    calibration of the small dataset's factory f1 as its training one."""
    cfg = cfg or ModelConfig()
    torch.manual_seed(seed)
    head = WeightHead(cfg, cfg.feature_size + cfg.trend_dim)
    with torch.no_grad():
        for p in head.parameters():
            p.add_(0.3 * torch.randn_like(p))
    k = 2 * cfg.trend_dim
    prior = TrendPrior(
        np.zeros(k), np.diag(np.r_[np.ones(cfg.trend_dim), np.full(cfg.trend_dim, 1e-4)])
    )
    df = cfg.feature_size
    return GraspModel(
        cfg,
        FeatureCNN(cfg),
        head,
        torch.zeros(df),
        torch.ones(df),
        prior,
        calibrations=calibrations,
    )


@lru_cache(maxsize=1)
def quick_model() -> GraspModel:
    """A model trained briefly on the training part of the small dataset (cached)."""
    torch.set_num_threads(1)
    cfg = TrainConfig(stage1_epochs=12, stage2_epochs=300, seed=1)
    return select_and_train(small_sessions()[:TRAIN_SESSIONS], cfg)
