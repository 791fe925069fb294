"""`GraspModel`: the frozen F and G with everything a checkpoint describes.

    f         = (raw - feature_mean) / feature_std               (B, Df)
    raw       = [F(x); level; V(a_k) / s_V; V_cut(a_k) / s_V]    parts by config.inputs
    mu, sigma = weight_scale_g * G([f; z])(a)                     grams, for every depth a

(`inputs`; Df = `ModelConfig.feature_size`). The volumes need the cell calibration of the
images: `features` takes it, or uses the training one (`GraspModel.calibration`). With
``z = None`` a Trend model predicts at the population mean z of its training sessions' start
states (no Trend information). The modules are in eval mode with requires_grad False: nothing
a caller does through this class changes a parameter.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.model.config import ModelConfig
from trendid_ros.core.model.errors import ModelInputError
from trendid_ros.core.model.extractor import FeatureCNN
from trendid_ros.core.model.head import HeadArrays, WeightHead
from trendid_ros.core.model.inference import inference_copy
from trendid_ros.core.model.inputs import assemble, volume_features
from trendid_ros.core.model.preprocess import as_image_batch, image_level, preprocess
from trendid_ros.core.model.selection import ModelSelection
from trendid_ros.core.session import FloatArray

FEATURE_BATCH = 256
"""Images per forward pass of F in `GraspModel.features`."""


def readonly(a: npt.ArrayLike) -> FloatArray:
    """A float64 copy that cannot be written (safe to share between threads)."""
    out = np.array(a, dtype=np.float64)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class TrainedTrend:
    """The Trend trajectory that stage 2 learned for one training session."""

    name: str
    """Session name."""
    times_s: FloatArray
    """(n,) grasp times, s."""
    states: FloatArray
    """(n, 2d) Trend states Z_i = [z_i; zdot_i] at the grasps."""
    calibration: CellCalibration | None = None
    """The session's cell calibration (None: the session had none)."""


@dataclass(frozen=True)
class TrendPrior:
    """Population distribution N(mean, cov) of a session's start state Z_0 (2d)."""

    mean: FloatArray
    """(2d,) mean of the training sessions' Z_0."""
    cov: FloatArray
    """(2d, 2d) covariance of the training sessions' Z_0 (with a small ridge)."""


class GraspModel:
    """F and G frozen, with the checkpoint's configuration, normalisation and Trend data."""

    def __init__(
        self,
        config: ModelConfig,
        extractor: FeatureCNN,
        head: WeightHead,
        feature_mean: torch.Tensor,
        feature_std: torch.Tensor,
        prior: TrendPrior,
        sessions: tuple[TrainedTrend, ...] = (),
        info: dict[str, float] | None = None,
        calibrations: tuple[CellCalibration, ...] = (),
        selection: ModelSelection | None = None,
    ) -> None:
        self.config = config
        """Self-described configuration: input size, Trend dimension, depth range, units."""
        self.extractor = extractor.eval().requires_grad_(False)
        """F (frozen)."""
        self.extractor_fast = inference_copy(self.extractor)
        """The same F with BatchNorm folded and dense convolutions, for `features` (speed)."""
        self.head = head.eval().requires_grad_(False)
        """G (frozen)."""
        self.head_arrays = HeadArrays.of(self.head)
        """G as float64 arrays (the fast path of Trend estimation)."""
        self.feature_mean = feature_mean.detach().float().clone()
        """(Df,) mean of the raw features over the training images."""
        self.feature_std = feature_std.detach().float().clone()
        """(Df,) std of the raw features over the training images."""
        self.prior = prior
        """Population prior of a new session's start state."""
        self.sessions = sessions
        """Trained Trend trajectory of every training session."""
        self.info = dict(info or {})
        """Training facts: seconds, samples, epochs (numbers only)."""
        self.calibrations = tuple(calibrations)
        """The distinct cell calibrations of the training sessions, in order of first use."""
        self.selection = selection
        """How training picked the inputs (inputs ``auto``: `selection`); None: they were
        given."""

    @property
    def feature_dim(self) -> int:
        """Df: length of a feature vector (`ModelConfig.feature_size`)."""
        return self.config.feature_size

    @property
    def calibration(self) -> CellCalibration | None:
        """The training calibration if every training session shared one, else None."""
        return self.calibrations[0] if len(self.calibrations) == 1 else None

    def calibration_for(self, calibration: CellCalibration | None) -> CellCalibration | None:
        """The calibration `features` uses: the given one, else the training one.

        None for a model that sees no volumes; ModelInputError if it does and there is none.
        """
        if not self.config.uses_volume:
            return None
        if calibration is not None:
            return calibration
        if self.calibration is None:
            raise ModelInputError(
                f'this model (inputs {self.config.inputs!r}) sees footprint volumes and was '
                f'trained on {len(self.calibrations)} cell calibrations, so it has no default: '
                'a cell calibration is required (features(images, calibration))'
            )
        return self.calibration

    @property
    def trend_dim(self) -> int:
        """d: dimension of the Trend ID (0 for a no-trend model)."""
        return self.config.trend_dim

    def features(
        self, images_mm: npt.ArrayLike, calibration: CellCalibration | None = None
    ) -> npt.NDArray[np.float32]:
        """(B, Df) normalised features of depth images (B, H, W) mm (NaN = invalid).

        ``calibration``: the images' cell calibration (None: the training one,
        `calibration_for`; a model with inputs ``cnn`` ignores it). ModelInputError, with the
        reason, for an image the volumes cannot be computed from.
        """
        cfg = self.config
        cal = self.calibration_for(calibration)
        parts = []
        with torch.no_grad():
            images = as_image_batch(images_mm)
            if cfg.uses_cnn:
                x, level = preprocess(images, cfg)
            else:  # no CNN: of preprocess only the level
                x, level = None, image_level(images, cfg)
            vol = volume_features(images.numpy(), cal, cfg) if cal is not None else None
            for start in range(0, len(level), FEATURE_BATCH):
                sl = slice(start, start + FEATURE_BATCH)
                cnn = self.extractor_fast(x[sl]) if x is not None else None
                raw = assemble(cfg, cnn, level[sl], None if vol is None else vol[sl])
                parts.append((raw - self.feature_mean) / self.feature_std)
        return torch.cat(parts).numpy() if parts else np.zeros((0, self.feature_dim), np.float32)

    def head_input(self, feats: torch.Tensor, z: torch.Tensor | None) -> torch.Tensor:
        """[f; z] (B, Df + d); z None: the population mean z."""
        if feats.ndim != 2 or feats.shape[1] != self.feature_dim:
            raise ModelInputError(f'features must be (B, {self.feature_dim}), got {feats.shape}')
        d = self.trend_dim
        if z is None:
            z = torch.tensor(self.prior.mean[:d], dtype=feats.dtype).expand(len(feats), d)
        elif z.shape != (len(feats), d):
            raise ModelInputError(f'z must be ({len(feats)}, {d}), got {tuple(z.shape)}')
        return torch.cat([feats, z.to(feats.dtype)], dim=1)

    def predict_units(
        self, feats: torch.Tensor, z: torch.Tensor | None, depths_mm: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """mu, sigma (B, K) in weight units; differentiable in z (for Trend estimation)."""
        mu, sigma = self.head(self.head_input(feats, z), depths_mm)
        return mu, sigma

    def predict(
        self, feats: npt.ArrayLike, z: npt.ArrayLike | None, depths_mm: npt.ArrayLike
    ) -> tuple[FloatArray, FloatArray]:
        """mu, sigma (B, K) grams for features (B, Df), z (B, d) or None, depths (K,)/(B, K)."""
        f = torch.as_tensor(np.asarray(feats, dtype=np.float32))
        zt = None if z is None else torch.as_tensor(np.asarray(z, dtype=np.float32))
        a = torch.as_tensor(np.asarray(depths_mm, dtype=np.float32))
        if a.ndim not in (1, 2) or (a.ndim == 2 and a.shape[0] != len(f)):
            raise ModelInputError(f'depths must be (K,) or ({len(f)}, K), got {tuple(a.shape)}')
        with torch.no_grad():
            mu, sigma = self.predict_units(f, zt, a)
        scale = self.config.weight_scale_g
        return mu.double().numpy() * scale, sigma.double().numpy() * scale

    def save(self, path: str | Path) -> None:
        """Write a self-describing checkpoint (see `checkpoint`)."""
        from trendid_ros.core.model.checkpoint import save_checkpoint

        save_checkpoint(self, path)

    @staticmethod
    def load(path: str | Path) -> GraspModel:
        """Read a checkpoint; CheckpointError with a clear message if it is not usable."""
        from trendid_ros.core.model.checkpoint import load_checkpoint

        return load_checkpoint(path)
