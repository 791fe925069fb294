"""The grasp-weight model with a latent Trend ID (ROS-free; torch and numpy only).

F (`extractor`) maps the depth image of the grasp region (`preprocess`) to features f; G
(`head`) maps [f; z] to N(mu(a), sigma(a)^2) for every insertion depth a at once; the Trend
state-space (`trend`) drives z. `select_and_train` (`select_inputs`) is the entry point of
training: with inputs ``auto`` it picks the inputs on held-out training sessions (`selection`),
and `training` learns F, G and the training sessions' Trend trajectories (`fit`: the one fit
loop of both stages); `estimation` and `trend_tracker` estimate a new session's Trend with F
and G frozen; `checkpoint` stores everything in a weights-only file.
"""

from trendid_ros.core.model.bounds import BoundsConfig, TrendBounds, TrendOutOfRangeError
from trendid_ros.core.model.checkpoint import load_checkpoint, save_checkpoint
from trendid_ros.core.model.config import ModelConfig, TrendLossConfig
from trendid_ros.core.model.errors import (
    CheckpointError,
    ModelConfigError,
    ModelError,
    ModelInputError,
)
from trendid_ros.core.model.estimation import (
    EstimatorConfig,
    TrendPosterior,
    empty_posterior,
    fit_trend,
)
from trendid_ros.core.model.grasp_model import GraspModel, TrainedTrend, TrendPrior
from trendid_ros.core.model.reference import predict_per_candidate
from trendid_ros.core.model.select_inputs import select_and_train
from trendid_ros.core.model.training import TrainConfig
from trendid_ros.core.model.trend_tracker import TrackerConfig, TrendTracker

__all__ = [
    'BoundsConfig',
    'CheckpointError',
    'EstimatorConfig',
    'GraspModel',
    'ModelConfig',
    'ModelConfigError',
    'ModelError',
    'ModelInputError',
    'TrackerConfig',
    'TrainConfig',
    'TrainedTrend',
    'TrendBounds',
    'TrendLossConfig',
    'TrendOutOfRangeError',
    'TrendPosterior',
    'TrendPrior',
    'TrendTracker',
    'empty_posterior',
    'fit_trend',
    'load_checkpoint',
    'predict_per_candidate',
    'save_checkpoint',
    'select_and_train',
]
