"""Two-stage training of the grasp-weight model on labelled sessions.

Units are set from the data: weight_scale_g = mean weight, time_unit_s = median interval
between consecutive grasps, depth range = executed depths' range, level_ref_mm = median
surface distance, region_mm = image side x the sessions' ``mm_per_px`` fact (unset when a
session lacks it or they disagree), volume_scale_mm3 = mean V at the deepest knot, all stored
in the checkpoint's ModelConfig. A model that sees footprint volumes (``inputs`` both or
volume) computes them per session with that session's cell calibration (`Session.calibration`,
required); the checkpoint keeps the calibrations. A fraction
val_frac of each session's grasps is held out of every loss (validation): it picks the epoch
of each stage (early stopping) and calibrates sigma.

Stage 1 (F and a head G_1): every session s gets one free static Trend ID e_s, so F need not
encode which session an image came from to explain the session's weight level; minimise

    (1/N) sum_i (y_i - mu_i)^2 / sigma_i^2 + log(2 pi sigma_i^2),
    [mu_i, sigma_i] = G_1([raw_i; e_s + n]),  raw_i = [F(x_i); level_i; v_i] (`inputs`)

with n ~ N(0, z_noise_std^2) and random horizontal/vertical flips of the CNN's image (the
footprint is centred and symmetric; the volumes v_i are those of the image as taken). With
inputs ``volume`` there is no F: only G_1 and the e_s train. F is then frozen, its features
cached and normalised (the volume entries' std floored: `inputs.VOLUME_STD_FLOOR`).

Stage 2 (F frozen; G and the Trend states): G starts from G_1 (the normalisation folded into
its first layer), each session from Z_0 = [e_s; 0], eps = 0. Minimise, over all sessions at
once (padded; no loop over grasps),

    (alpha L_obs + beta L_eps + gamma L_v + zeta L_p) / N_fit

(terms in config.TrendLossConfig, L_obs over the non-held-out grasps) with Gaussian noise
N(0, z_noise_std^2) on z, N(0, feature_noise_std^2) on f and N(0, cnn_noise_std^2) more on
f's CNN entries F(x) in L_obs; the z noise fixes the scale of the Trend space (otherwise G
could grow its z-weights while every prior shrinks z).
The Trend states are optimised in whitened units (trend.whitening: zdot_0 = s_v w_0, eps_i =
s_e sqrt(dt_i) w_i) so that one learning rate suits them all. AdamW with cosine-decayed
learning rates, full batch.

Inputs ``auto`` (`TrainConfig`'s default): the inputs and ``cnn_noise_std`` are picked on
held-out training sessions first (`selection`, `select_inputs`), then the pick trains as
above on all sessions. `stage1` / `stage2` are the two halves of `train_model`, so that
candidates differing only in stage 2 share one stage 1 (bit-identical to training each).

Calibration: sigma_scale c = sqrt(mean r^2) of the held-out grasps' standardised residuals
r = (y - mu) / sigma at their trained Trend states (sigma is otherwise fitted to the grasps it
was trained on and too small for new ones).
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.model.config import AUTO_INPUTS, ModelConfig
from trendid_ros.core.model.errors import ModelConfigError, ModelInputError
from trendid_ros.core.model.extractor import FeatureCNN
from trendid_ros.core.model.grasp_model import GraspModel, TrainedTrend, TrendPrior, readonly
from trendid_ros.core.model.head import WeightHead, interp_weights
from trendid_ros.core.model.inputs import (
    assemble,
    feature_std_floor,
    raw_volumes,
    volume_scale,
)
from trendid_ros.core.model.preprocess import preprocess
from trendid_ros.core.model.selection import SelectionConfig
from trendid_ros.core.model.trend import prior_terms, rollout, time_steps, whitening
from trendid_ros.core.session import FloatArray, Session

LOG_2PI = float(np.log(2.0 * np.pi))


@dataclass(frozen=True)
class TrainConfig:
    """Options of `train_model`."""

    model: ModelConfig = field(default_factory=lambda: ModelConfig(inputs=AUTO_INPUTS))
    """Architecture and loss weights (unit and range fields are set from the data). Its
    ``inputs`` default here is ``auto``: the inputs are picked on held-out training sessions
    (`selection`); give ``both``, ``volume`` or ``cnn`` to train that layout alone."""
    seed: int = 0
    """Seed of the initialisation, the z noise and the augmentation."""
    stage1_epochs: int = 40
    """Epochs of stage 1 (F with G_1 and static session Trend IDs)."""
    stage1_batch: int = 64
    """Images per stage-1 minibatch."""
    stage1_lr: float = 3e-3
    """Adam learning rate of stage 1."""
    weight_decay: float = 1e-4
    """Decoupled weight decay of F, G_1 and G (AdamW)."""
    stage2_epochs: int = 1000
    """Epochs of stage 2 (G and the Trend states, F frozen)."""
    head_lr: float = 2e-3
    """Adam learning rate of G in stage 2."""
    trend_lr: float = 1e-2
    """Adam learning rate of the Trend states Z_0 and eps in stage 2."""
    final_lr_frac: float = 0.1
    """Cosine decay of both stage-2 learning rates to this fraction."""
    z_noise_std: float = 0.05
    """Std of the Gaussian noise added to z in the training losses, Trend units."""
    feature_noise_std: float = 0.0
    """Std of the Gaussian noise added to the normalised features in stage 2 (regulariser)."""
    cnn_noise_std: float = 0.0
    """Std of more Gaussian noise on the normalised CNN entries F(x) of f in stage 2 (inputs
    ``both`` or ``cnn``): keeps G from leaning on CNN features where the volumes explain the
    weight. Inputs ``auto`` pick it from `SelectionConfig.cnn_noise`."""
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    """How inputs ``auto`` pick the inputs (and ``cnn_noise_std``) on held-out training
    sessions (`selection`); unused for other inputs."""
    prior_ridge: float = 0.05
    """Relative ridge added to the population covariance of Z_0: cov + ridge diag(cov)."""
    val_frac: float = 0.2
    """Fraction of each session's grasps held out of the losses to choose the epoch of each
    stage (early stopping on their NLL); 0: no validation, every epoch runs."""
    stage1_patience: int = 8
    """Stage 1 stops after this many epochs without a better validation NLL."""
    stage2_patience: int = 10
    """Stage 2 stops after this many validation checks without a better validation NLL."""
    val_every: int = 10
    """Stage-2 epochs between two validation checks."""

    def __post_init__(self) -> None:
        if min(self.stage1_epochs, self.stage2_epochs) < 0:
            raise ModelConfigError('epochs must be >= 0')
        if self.stage1_batch < 1:
            raise ModelConfigError('stage1_batch must be >= 1')
        if min(self.stage1_lr, self.head_lr, self.trend_lr) <= 0:
            raise ModelConfigError('learning rates must be > 0')
        if min(self.z_noise_std, self.feature_noise_std, self.cnn_noise_std) < 0:
            raise ModelConfigError('noise stds must be >= 0')
        if not 0 < self.final_lr_frac <= 1 or self.prior_ridge < 0 or self.weight_decay < 0:
            raise ModelConfigError('need 0 < final_lr_frac <= 1, prior_ridge, weight_decay >= 0')
        if not 0 <= self.val_frac < 1 or min(self.stage1_patience, self.stage2_patience) < 1:
            raise ModelConfigError('need 0 <= val_frac < 1 and patiences >= 1')
        if self.val_every < 1:
            raise ModelConfigError('val_every must be >= 1')

    def quick(self) -> TrainConfig:
        """A fast variant for tests and smoke runs (few epochs)."""
        return replace(self, stage1_epochs=min(self.stage1_epochs, 4), stage2_epochs=150)

    def trained_as(self, model: GraspModel) -> TrainConfig:
        """The config with the inputs and ``cnn_noise_std`` that ``model`` was trained with.

        So no selection: e.g. an evaluation's ablation models, trained as its main model.
        """
        return replace(
            self,
            model=replace(self.model, inputs=model.config.inputs),
            cnn_noise_std=model.info.get('cnn_noise_std', self.cnn_noise_std),
        )


@dataclass
class _Data:
    """Training sessions as padded tensors, (S, N) per grasp."""

    x: torch.Tensor
    """(T, 2, S, S) network inputs of all T grasps."""
    level: torch.Tensor
    """(T,) surface level of all grasps."""
    vol: torch.Tensor | None
    """(T, 2K) volume features [V; V_cut] / s_V of all grasps (None: the model sees none)."""
    sid: torch.Tensor
    """(T,) session index of every grasp."""
    slot: torch.Tensor
    """(T,) position of every grasp in its session."""
    depth: torch.Tensor
    """(S, N) executed depths, mm (padded with the last value)."""
    y: torch.Tensor
    """(S, N) weights in weight units."""
    tau: torch.Tensor
    """(S, N) times in time units, from the session start (padded with the last value)."""
    mask: torch.Tensor
    """(S, N) True where a grasp exists."""
    val: torch.Tensor
    """(S, N) True where a grasp is held out for validation."""


def _check_sessions(sessions: Sequence[Session], cfg: ModelConfig) -> None:
    if not sessions:
        raise ModelInputError('no training sessions')
    for s in sessions:
        if len(s) < 1:
            raise ModelInputError(f'session {s.name} has no grasps')
        if cfg.uses_volume and s.calibration is None:
            raise ModelInputError(
                f'session {s.name} has no cell calibration: a model with inputs '
                f"{cfg.inputs!r} computes footprint volumes with each session's calibration "
                "(record it in the bag's custom_data 'calibration', give a calibration file: "
                "`trendid train --calibration FILE`, or train inputs 'cnn')"
            )
        for name in ('depths_mm', 'weights_g', 'times_s'):
            if not np.all(np.isfinite(getattr(s, name))):
                raise ModelInputError(f'session {s.name}: {name} has non-finite values')
        if np.any(s.weights_g < 0):
            raise ModelInputError(f'session {s.name}: negative weights')


def _units(sessions: Sequence[Session], cfg: ModelConfig) -> ModelConfig:
    """The model config with its units and ranges taken from the data (module docstring)."""
    depths = np.concatenate([s.depths_mm for s in sessions])
    weights = np.concatenate([s.weights_g for s in sessions])
    gaps = np.concatenate([np.diff(s.times_s) for s in sessions])
    gaps = gaps[gaps > 0]
    lo, hi = float(depths.min()), float(depths.max())
    if hi - lo < 1e-3:
        lo, hi = lo - 1.0, hi + 1.0
    level = np.concatenate(
        [np.nanmedian(s.images_mm.reshape(len(s), -1), axis=1) for s in sessions]
    )
    level = level[np.isfinite(level)]
    return replace(
        cfg,
        depth_min_mm=lo,
        depth_max_mm=hi,
        weight_scale_g=max(float(weights.mean()), 1e-3),
        time_unit_s=float(np.median(gaps)) if len(gaps) else cfg.time_unit_s,
        level_ref_mm=float(np.median(level)) if len(level) else 0.0,
        region_mm=_region_mm(sessions, cfg.region_mm),
    )


def _region_mm(sessions: Sequence[Session], default: float) -> float:
    """min(H, W) x ``mm_per_px`` if every session states the same; else ``default``."""
    sides = set()
    for s in sessions:
        try:
            sides.add(min(s.images_mm.shape[1:]) * float(s.facts.get('mm_per_px', 'nan')))
        except ValueError:
            return default
    side = sides.pop() if len(sides) == 1 else math.nan
    return side if math.isfinite(side) and side > 0 else default


def _volumes(sessions: Sequence[Session], cfg: ModelConfig) -> list[FloatArray] | None:
    """(N_s, 2K) raw volumes mm^3 per session, each with its own calibration (None: unused)."""
    if not cfg.uses_volume:
        return None
    out = []
    for s in sessions:
        assert s.calibration is not None  # _check_sessions
        try:
            out.append(raw_volumes(s.images_mm, s.calibration, cfg))
        except ModelInputError as err:
            raise ModelInputError(f'session {s.name}: {err}') from err
    return out


def _distinct(sessions: Sequence[Session]) -> tuple[CellCalibration, ...]:
    """The sessions' distinct calibrations, in order of first use."""
    return tuple(dict.fromkeys(s.calibration for s in sessions if s.calibration is not None))


def _tensors(
    sessions: Sequence[Session],
    cfg: ModelConfig,
    volumes: list[FloatArray] | None,
    val_frac: float,
    gen: torch.Generator,
) -> _Data:
    n = max(len(s) for s in sessions)
    shape = (len(sessions), n)
    depth, y, tau = (torch.zeros(shape, dtype=torch.float32) for _ in range(3))
    mask = torch.zeros(shape, dtype=torch.bool)
    val = torch.zeros(shape, dtype=torch.bool)
    xs, levels, sid, slot = [], [], [], []
    for k, s in enumerate(sessions):
        m = len(s)
        x, level = preprocess(s.images_mm, cfg)
        xs.append(x)
        levels.append(level)
        sid.append(torch.full((m,), k))
        slot.append(torch.arange(m))
        pad = n - m
        depth[k] = torch.from_numpy(np.pad(s.depths_mm, (0, pad), mode='edge'))
        y[k, :m] = torch.from_numpy(s.weights_g / cfg.weight_scale_g)
        t = (s.times_s - s.times_s[0]) / cfg.time_unit_s
        tau[k] = torch.from_numpy(np.pad(t, (0, pad), mode='edge'))
        mask[k, :m] = True
        held = round(val_frac * m) if m > 2 else 0
        val[k, torch.randperm(m, generator=gen)[:held]] = True
    vol = None
    if volumes is not None:
        vol = torch.from_numpy(np.concatenate(volumes) / cfg.volume_scale_mm3).float()
    return _Data(
        torch.cat(xs),
        torch.cat(levels),
        vol,
        torch.cat(sid),
        torch.cat(slot),
        depth,
        y,
        tau,
        mask,
        val,
    )


def _raw(
    data: _Data,
    cfg: ModelConfig,
    idx: torch.Tensor,
    extractor: FeatureCNN,
    flip: torch.Generator | None = None,
) -> torch.Tensor:
    """Raw features of the grasps idx (`inputs.assemble`); flip: augment the CNN's images."""
    cnn = None
    if cfg.uses_cnn:
        x = data.x[idx]
        cnn = extractor(_flip(x, flip) if flip is not None else x)
    vol = data.vol[idx] if data.vol is not None else None
    return assemble(cfg, cnn, data.level[idx], vol)


def gaussian_nll2(y: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """Elementwise (y - mu)^2 / sigma^2 + log(2 pi sigma^2) (twice the Gaussian NLL)."""
    r = (y - mu) / sigma
    return r * r + 2.0 * torch.log(sigma) + LOG_2PI


def _flip(x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Flip each image along y and/or x with probability 1/2 each."""
    fy = torch.rand(len(x), generator=gen) < 0.5
    fx = torch.rand(len(x), generator=gen) < 0.5
    x = torch.where(fy[:, None, None, None], x.flip(2), x)
    return torch.where(fx[:, None, None, None], x.flip(3), x)


def _stage1(
    data: _Data, cfg: ModelConfig, tc: TrainConfig, gen: torch.Generator, bar: tqdm
) -> tuple[FeatureCNN, WeightHead, torch.Tensor, int]:
    """F, G_1, the static session Trend IDs e_s (S, d) and the epoch kept (best validation)."""
    d = cfg.trend_dim
    extractor = FeatureCNN(cfg)
    head = WeightHead(cfg, cfg.feature_size + d)
    emb = nn.Parameter(tc.z_noise_std * torch.randn(len(data.y), d, generator=gen))
    cnn_params = list(extractor.parameters()) if cfg.uses_cnn else []
    params: list[torch.Tensor] = [*cnn_params, *head.parameters()]
    groups: list[dict[str, Any]] = [{'params': params}, {'params': [emb], 'weight_decay': 0.0}]
    opt = torch.optim.AdamW(groups, lr=tc.stage1_lr, weight_decay=tc.weight_decay)
    y_all = data.y[data.sid, data.slot]
    a_all = data.depth[data.sid, data.slot]
    held = data.val[data.sid, data.slot]
    train_idx, val_idx = torch.nonzero(~held)[:, 0], torch.nonzero(held)[:, 0]
    best = (float('inf'), 0, copy.deepcopy((extractor.state_dict(), head.state_dict(), emb.data)))
    for epoch in range(tc.stage1_epochs):
        extractor.train()
        order = train_idx[torch.randperm(len(train_idx), generator=gen)]
        for start in range(0, len(order), tc.stage1_batch):
            idx = order[start : start + tc.stage1_batch]
            if len(idx) < 2:
                continue
            f = _raw(data, cfg, idx, extractor, gen)
            z = emb[data.sid[idx]]
            z = z + tc.z_noise_std * torch.randn(z.shape, generator=gen)
            mu, sigma = head(torch.cat([f, z], dim=1), a_all[idx, None])
            loss = gaussian_nll2(y_all[idx, None], mu, sigma).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()  # type: ignore[no-untyped-call]
            opt.step()
        bar.update(1)
        if len(val_idx):
            extractor.eval()
            with torch.no_grad():
                f = _raw(data, cfg, val_idx, extractor)
                z = emb[data.sid[val_idx]]
                mu, sigma = head(torch.cat([f, z], dim=1), a_all[val_idx, None])
                val = float(gaussian_nll2(y_all[val_idx, None], mu, sigma).mean())
            if val < best[0]:
                best = (
                    val,
                    epoch + 1,
                    copy.deepcopy((extractor.state_dict(), head.state_dict(), emb.data)),
                )
            bar.set_postfix(stage=1, val_nll2=f'{val:.3f}')
            if epoch + 1 - best[1] >= tc.stage1_patience:
                bar.update(tc.stage1_epochs - epoch - 1)
                break
        else:
            best = (float('nan'), epoch + 1, (extractor.state_dict(), head.state_dict(), emb.data))
            bar.set_postfix(stage=1, nll2=f'{loss.item():.3f}')
    extractor.load_state_dict(best[2][0])
    head.load_state_dict(best[2][1])
    extractor.eval()
    return extractor, head, best[2][2].detach().clone(), best[1]


def _cosine(
    opt: torch.optim.Optimizer, steps: int, final: float
) -> torch.optim.lr_scheduler.LambdaLR:
    """Learning rates decayed as final + (1 - final) (1 + cos(pi k / steps)) / 2."""
    n = max(steps, 1)
    return torch.optim.lr_scheduler.LambdaLR(
        opt, lambda k: final + (1 - final) * 0.5 * (1 + float(np.cos(np.pi * min(k / n, 1.0))))
    )


def _raw_features(extractor: FeatureCNN, data: _Data, cfg: ModelConfig) -> torch.Tensor:
    """(T, Df) raw features of every grasp under the frozen F."""
    with torch.no_grad():
        idx = torch.arange(len(data.x))
        return torch.cat(
            [_raw(data, cfg, idx[k : k + 256], extractor) for k in range(0, len(idx), 256)]
        )


def _fold(head: WeightHead, mean: torch.Tensor, std: torch.Tensor) -> WeightHead:
    """G with inputs ([f] - mean) / std that computes what G_1 computed on raw [f]."""
    out = copy.deepcopy(head)
    first = out.mlp[0]
    assert isinstance(first, nn.Linear)
    df = len(mean)
    with torch.no_grad():
        w = first.weight[:, :df].clone()
        first.bias.add_(w @ mean)
        first.weight[:, :df] = w * std[None, :]
    return out


def _stage2(
    feats: torch.Tensor,
    data: _Data,
    head: WeightHead,
    emb: torch.Tensor,
    cfg: ModelConfig,
    tc: TrainConfig,
    gen: torch.Generator,
    bar: tqdm,
) -> tuple[torch.Tensor, torch.Tensor, dict[str, float]]:
    """Train G (in place) and the Trend states; z, zdot (S, N, d) and facts of the run."""
    n_sess, n = data.y.shape
    d, lc = cfg.trend_dim, cfg.trend_loss
    f = torch.zeros(n_sess, n, feats.shape[1])
    f[data.sid, data.slot] = feats
    dt = time_steps(data.tau, lc)
    s_v, s_e = whitening(lc)
    eps_scale = s_e * dt.sqrt().unsqueeze(-1)
    z0 = nn.Parameter(emb.clone())
    v0_w = nn.Parameter(torch.zeros_like(emb))
    eps_w = nn.Parameter(torch.zeros(n_sess, max(n - 1, 0), d))
    trend = [z0, v0_w, eps_w]
    opt = torch.optim.AdamW(
        [
            {'params': list(head.parameters()), 'lr': tc.head_lr},
            {'params': trend, 'lr': tc.trend_lr, 'weight_decay': 0.0},
        ],
        weight_decay=tc.weight_decay,
    )
    sched = _cosine(opt, tc.stage2_epochs, tc.final_lr_frac)
    interp = torch.from_numpy(interp_weights(data.depth.double().numpy(), cfg)).float()
    interp = interp.reshape(-1, 1, cfg.knots)  # one depth per grasp
    y = data.y.reshape(-1, 1)
    fit = data.mask & ~data.val
    total = float(fit.sum())
    has_val = bool(data.val.any())
    cnn_noise = tc.cnn_noise_std if cfg.uses_cnn else 0.0
    k_cnn = cfg.feature_dim  # F(x) comes first in f (inputs.assemble)

    def forward(noisy: bool) -> tuple[torch.Tensor, ...]:
        z, v = rollout(torch.cat([z0, s_v * v0_w], dim=1), eps_scale * eps_w, dt)
        zn, fn = z, f
        if noisy:
            zn = z + tc.z_noise_std * torch.randn(z.shape, generator=gen)
            fn = f + tc.feature_noise_std * torch.randn(f.shape, generator=gen)
            if cnn_noise > 0:
                extra = cnn_noise * torch.randn(f[..., :k_cnn].shape, generator=gen)
                fn = torch.cat([fn[..., :k_cnn] + extra, fn[..., k_cnn:]], dim=-1)
        mu, sigma = head.at(torch.cat([fn, zn], dim=-1).reshape(-1, f.shape[-1] + d), interp)
        r = ((y - mu) / sigma).reshape(n_sess, n)
        return z, v, gaussian_nll2(y, mu, sigma).reshape(n_sess, n), r

    best = (float('inf'), 0, copy.deepcopy((head.state_dict(), [t.data for t in trend])))
    facts = {'stage2_loss': float('nan')}
    for epoch in range(tc.stage2_epochs):
        z, v, nll2, _ = forward(True)
        l_eps, l_v, l_p = prior_terms(z, v, eps_scale * eps_w, dt, data.mask[:, 1:], lc)
        l_obs = (nll2 * fit).sum()
        loss = (lc.alpha * l_obs + lc.beta * l_eps + lc.gamma * l_v + lc.zeta * l_p) / total
        opt.zero_grad(set_to_none=True)
        loss.backward()  # type: ignore[no-untyped-call]
        opt.step()
        sched.step()
        bar.update(1)
        facts['stage2_loss'] = float(loss.detach())
        last = epoch + 1 == tc.stage2_epochs
        if has_val and ((epoch + 1) % tc.val_every == 0 or last):
            with torch.no_grad():
                val = float(forward(False)[2][data.val].mean())
            if val < best[0]:
                best = (
                    val,
                    epoch + 1,
                    copy.deepcopy((head.state_dict(), [t.data for t in trend])),
                )
            bar.set_postfix(stage=2, loss=f'{facts["stage2_loss"]:.3f}', val_nll2=f'{val:.3f}')
            if (epoch + 1 - best[1]) >= tc.stage2_patience * tc.val_every:
                bar.update(tc.stage2_epochs - epoch - 1)
                break
        elif not has_val:
            best = (float('nan'), epoch + 1, (head.state_dict(), [t.data for t in trend]))
    head.load_state_dict(best[2][0])
    with torch.no_grad():
        for t, value in zip(trend, best[2][1], strict=True):
            t.copy_(value)
        z, v, _, r = forward(False)
    scale = float(torch.sqrt((r[data.val] ** 2).mean())) if has_val else 1.0
    facts.update(stage2_best_epoch=float(best[1]), stage2_val_nll2=best[0], sigma_scale=scale)
    return z, v, facts


def _population_prior(states0: torch.Tensor, ridge: float) -> TrendPrior:
    """N(mean, cov + ridge diag(cov)) of the sessions' start states (S, 2d)."""
    s = states0.double().numpy()
    k = s.shape[1]
    if len(s) < 2:
        return TrendPrior(readonly(s.mean(axis=0)), readonly(np.eye(k)))
    cov = np.cov(s, rowvar=False, bias=True).reshape(k, k)
    cov = cov + ridge * np.diag(np.diag(cov)) + 1e-9 * np.eye(k)
    return TrendPrior(readonly(s.mean(axis=0)), readonly(cov))


@dataclass
class Stage1:
    """What stage 1 leaves for stage 2: candidates that differ only in stage 2 share it."""

    cfg: ModelConfig
    """The model config with its units set from the data."""
    data: _Data
    """The sessions as tensors (with the validation grasps drawn)."""
    extractor: FeatureCNN
    """F (trained, or the base model's)."""
    head: WeightHead
    """G's start: G_1 with the normalisation folded in, or a fresh G over a base model."""
    emb: torch.Tensor
    """(S, d) start Trend IDs of the sessions."""
    mean: torch.Tensor
    """(Df,) feature normalisation mean."""
    std: torch.Tensor
    """(Df,) feature normalisation std."""
    feats: torch.Tensor
    """(T, Df) normalised features of every grasp."""
    epochs: int
    """Stage-1 epoch kept (0 over a base model)."""
    gen_state: torch.Tensor
    """State of the training generator after stage 1 (stage 2 starts from it)."""


def train_model(
    sessions: Sequence[Session],
    tc: TrainConfig | None = None,
    *,
    base: GraspModel | None = None,
    progress: bool = False,
) -> GraspModel:
    """Train F (stage 1) and G with the sessions' Trend trajectories (stage 2).

    ``base``: reuse its frozen F, units and feature normalisation and skip stage 1 (e.g. a
    no-trend model, ``trend_dim = 0``, over the same features); G then starts fresh. Inputs
    ``auto`` without a base: pick the inputs on held-out training sessions, then train the
    pick on all sessions (`selection.select_and_train`); with a base, G is trained as the
    base's was (its inputs and its ``cnn_noise_std``).
    """
    tc = tc or TrainConfig()
    if tc.model.inputs == AUTO_INPUTS:
        if base is None:
            from trendid_ros.core.model.select_inputs import select_and_train

            return select_and_train(sessions, tc, progress=progress)
        tc = replace(tc, cnn_noise_std=base.info.get('cnn_noise_std', tc.cnn_noise_std))
    start = time.perf_counter()
    first = stage1(sessions, tc, base=base, progress=progress)
    model = stage2(sessions, tc, first, progress=progress)
    model.info['seconds'] = time.perf_counter() - start
    return model


def stage1(
    sessions: Sequence[Session],
    tc: TrainConfig,
    *,
    base: GraspModel | None = None,
    progress: bool = False,
) -> Stage1:
    """Units, tensors and stage 1 of `train_model` (over a base: its F, no training)."""
    _check_sessions(sessions, base.config if base is not None else tc.model)
    gen = torch.Generator().manual_seed(tc.seed)
    torch.manual_seed(tc.seed)
    if base is None:
        cfg = _units(sessions, tc.model)
        volumes = _volumes(sessions, cfg)
        if volumes is not None:
            cfg = replace(cfg, volume_scale_mm3=volume_scale(np.concatenate(volumes), cfg.knots))
    else:
        cfg = replace(
            tc.model,
            **{k: getattr(base.config, k) for k in _BASE_FIELDS},
        )
        volumes = _volumes(sessions, cfg)
    data = _tensors(sessions, cfg, volumes, tc.val_frac, gen)
    d = cfg.trend_dim
    epochs1 = 0
    with tqdm(
        total=0 if base else tc.stage1_epochs,
        desc='train stage 1',
        unit='epoch',
        disable=not progress or base is not None,
    ) as bar:
        if base is None:
            extractor, head1, emb, epochs1 = _stage1(data, cfg, tc, gen, bar)
            raw = _raw_features(extractor, data, cfg)
            mean, std = raw.mean(0), torch.maximum(raw.std(0), feature_std_floor(cfg))
            head = _fold(head1, mean, std)
        else:
            extractor = copy.deepcopy(base.extractor)
            mean, std = base.feature_mean, base.feature_std
            raw = _raw_features(extractor, data, cfg)
            head = WeightHead(cfg, cfg.feature_size + d)
            emb = tc.z_noise_std * torch.randn(len(sessions), d, generator=gen)
    feats = (raw - mean) / std
    return Stage1(cfg, data, extractor, head, emb, mean, std, feats, epochs1, gen.get_state())


def stage2(
    sessions: Sequence[Session], tc: TrainConfig, first: Stage1, *, progress: bool = False
) -> GraspModel:
    """Stage 2 of `train_model` from a stage 1 (left unchanged: it can start several)."""
    start = time.perf_counter()
    cfg, d = first.cfg, first.cfg.trend_dim
    gen = torch.Generator()
    gen.set_state(first.gen_state)
    head = copy.deepcopy(first.head)
    head.train()
    with tqdm(
        total=tc.stage2_epochs, desc='train stage 2', unit='epoch', disable=not progress
    ) as bar:
        z, v, facts = _stage2(first.feats, first.data, head, first.emb, cfg, tc, gen, bar)
    cfg = replace(cfg, sigma_scale=facts['sigma_scale'])
    calibrated = WeightHead(cfg, cfg.feature_size + d)
    calibrated.load_state_dict(head.state_dict())
    states = torch.cat([z, v], dim=-1)
    trained = tuple(
        TrainedTrend(
            s.name, readonly(s.times_s), readonly(states[k, : len(s)].numpy()), s.calibration
        )
        for k, s in enumerate(sessions)
    )
    info = {
        'seconds': time.perf_counter() - start,
        'samples': float(sum(len(s) for s in sessions)),
        'sessions': float(len(sessions)),
        'stage1_best_epoch': float(first.epochs),
        'stage2_epochs': float(tc.stage2_epochs),
        'cnn_noise_std': tc.cnn_noise_std if cfg.uses_cnn else 0.0,
        **facts,
    }
    return GraspModel(
        cfg,
        copy.deepcopy(first.extractor),
        calibrated,
        first.mean,
        first.std,
        _population_prior(states[:, 0], tc.prior_ridge),
        trained,
        info,
        _distinct(sessions),
    )


_BASE_FIELDS = (
    'inputs',
    'volume_scale_mm3',
    'knots',
    'input_px',
    'region_mm',
    'depth_scale_mm',
    'surface_patch',
    'bottleneck',
    'level_scale_mm',
    'level_ref_mm',
    'channels',
    'feature_dim',
    'depth_min_mm',
    'depth_max_mm',
    'weight_scale_g',
    'time_unit_s',
)
"""ModelConfig fields that a model trained over a base model's F takes from it."""
