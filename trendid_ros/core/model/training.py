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

Where the data come from and how it runs (`TrainRun`): in memory (the default), or from the
keyed on-disk session cache (`data_cache`: memory-mapped images read per batch; the same
model bit for bit); with training checkpoints (`resume`: a resumed run gives the same model
bit for bit); in one process or sharded over the ranks of a torchrun (`ranks`: each owns its
sessions and their Trend parameters, F and G are DDP-synchronised, and every rank makes the
one-process random draws and uses its part, so the run follows one process to float
rounding).

Calibration: sigma_scale c = sqrt(mean r^2) of the held-out grasps' standardised residuals
r = (y - mu) / sigma at their trained Trend states (sigma is otherwise fitted to the grasps it
was trained on and too small for new ones).
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.model.config import AUTO_INPUTS, ModelConfig
from trendid_ros.core.model.data_cache import GraspImages, SessionCache, image_levels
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
from trendid_ros.core.model.preprocess import preprocess, surface_level
from trendid_ros.core.model.ranks import SINGLE, Ranks
from trendid_ros.core.model.resume import Checkpointer, Phase, set_rng_states
from trendid_ros.core.model.selection import SelectionConfig
from trendid_ros.core.model.trend import prior_terms, rollout, time_steps, whitening
from trendid_ros.core.session import FloatArray, Session

LOG_2PI = float(np.log(2.0 * np.pi))
FEATURE_BATCH = 256
"""Images per batch where F only computes features (no gradient)."""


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
        """A fast variant for tests and smoke runs (few epochs, no CNN-noise grid in `auto`).

        `auto` then tries each input layout once, without CNN noise, instead of the grid.
        """
        return replace(
            self,
            stage1_epochs=min(self.stage1_epochs, 4),
            stage2_epochs=150,
            selection=replace(self.selection, cnn_noise=self.selection.cnn_noise[:1]),
        )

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
class TrainRun:
    """Where a training reads its data from, checkpoints to and runs (not what it learns)."""

    cache: SessionCache | None = None
    """The on-disk cache of the sessions (`data_cache`: the sessions were read back from it
    and their network inputs, volumes and stage-2 features are kept there); None: all in
    memory."""
    checkpoint: Checkpointer = field(default_factory=Checkpointer)
    """Training checkpoints (`resume`); the default writes none."""
    ranks: Ranks = SINGLE
    """The processes of a torchrun training (`ranks`): each trains its shard of sessions."""


@dataclass
class _Data:
    """The training sessions of this rank as padded tensors, (S, N) per grasp."""

    x: torch.Tensor | GraspImages
    """(T, 2, S, S) network inputs of all T grasps (in memory, or read from the cache)."""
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
    index: list[int]
    """Position of each of the S sessions among all the run's sessions (all ranks')."""
    fit_counts: list[int]
    """Grasps of each of all the run's sessions that the losses fit (not held out)."""
    val_counts: list[int]
    """Held-out grasps of each of all the run's sessions."""
    held_all: torch.Tensor
    """(T_all,) True where a grasp of all the run's sessions (in order) is held out."""
    local_of: torch.Tensor
    """(T_all,) position of each grasp of all the sessions among this rank's, -1: another's."""

    def images(self, batches: list[torch.Tensor]) -> Iterator[torch.Tensor]:
        """(B, 2, S, S) network inputs of each index batch, in order."""
        if isinstance(self.x, GraspImages):
            yield from self.x.batches(batches)
        else:
            for idx in batches:
                yield self.x[idx]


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


def _units(
    sessions: Sequence[Session], cfg: ModelConfig, cache: SessionCache | None = None
) -> ModelConfig:
    """The model config with its units and ranges taken from the data (module docstring)."""
    depths = np.concatenate([s.depths_mm for s in sessions])
    weights = np.concatenate([s.weights_g for s in sessions])
    gaps = np.concatenate([np.diff(s.times_s) for s in sessions])
    gaps = gaps[gaps > 0]
    lo, hi = float(depths.min()), float(depths.max())
    if hi - lo < 1e-3:
        lo, hi = lo - 1.0, hi + 1.0
    level = np.concatenate(
        [cache.levels(s) if cache else image_levels(s.images_mm) for s in sessions]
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


def _volumes(
    sessions: Sequence[Session], cfg: ModelConfig, run: TrainRun
) -> tuple[list[FloatArray] | None, float]:
    """Raw volumes (N_s, 2K) mm^3 of this rank's sessions and s_V of all the sessions'.

    Each session's with its own calibration; (None, nan) where the model sees no volume.
    """
    if not cfg.uses_volume:
        return None, math.nan
    out = {}
    for k in run.ranks.shard(len(sessions)):
        s = sessions[k]
        assert s.calibration is not None  # _check_sessions
        try:
            if run.cache is not None:
                out[k] = run.cache.volumes(s, cfg)
            else:
                out[k] = raw_volumes(s.images_mm, s.calibration, cfg)
        except ModelInputError as err:
            raise ModelInputError(f'session {s.name}: {err}') from err
    every = {k: v for part in run.ranks.gather(out) for k, v in part.items()}
    scale = volume_scale(np.concatenate([every[k] for k in range(len(sessions))]), cfg.knots)
    return list(out.values()), scale


def _distinct(sessions: Sequence[Session]) -> tuple[CellCalibration, ...]:
    """The sessions' distinct calibrations, in order of first use."""
    return tuple(dict.fromkeys(s.calibration for s in sessions if s.calibration is not None))


def _tensors(
    sessions: Sequence[Session],
    cfg: ModelConfig,
    volumes: list[FloatArray] | None,
    val_frac: float,
    gen: torch.Generator,
    run: TrainRun,
) -> _Data:
    """The sessions of this rank as tensors; the validation grasps of all drawn in order."""
    held_out = []
    for s in sessions:
        m = len(s)
        held = round(val_frac * m) if m > 2 else 0
        held_out.append(torch.randperm(m, generator=gen)[:held])
    local = run.ranks.shard(len(sessions))
    n = max(len(sessions[k]) for k in local)
    shape = (len(local), n)
    depth, y, tau = (torch.zeros(shape, dtype=torch.float32) for _ in range(3))
    mask = torch.zeros(shape, dtype=torch.bool)
    val = torch.zeros(shape, dtype=torch.bool)
    xs, levels, sid, slot = [], [], [], []
    parts = []
    for k, g in enumerate(local):
        s = sessions[g]
        m = len(s)
        if run.cache is not None:
            x_mm, med = run.cache.inputs(s, cfg)
            parts.append(x_mm)
            levels.append(surface_level(med, cfg))
        else:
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
        val[k, held_out[g]] = True
    vol = None
    if volumes is not None:
        vol = torch.from_numpy(np.concatenate(volumes) / cfg.volume_scale_mm3).float()
    return _Data(
        GraspImages(parts) if run.cache is not None else torch.cat(xs),
        torch.cat(levels),
        vol,
        torch.cat(sid),
        torch.cat(slot),
        depth,
        y,
        tau,
        mask,
        val,
        local,
        [len(s) - len(h) for s, h in zip(sessions, held_out, strict=True)],
        [len(h) for h in held_out],
        torch.cat(
            [
                torch.zeros(len(s), dtype=torch.bool).index_fill_(0, h, True)
                for s, h in zip(sessions, held_out, strict=True)
            ]
        ),
        _local_of([len(s) for s in sessions], local),
    )


def _local_of(lengths: list[int], local: list[int]) -> torch.Tensor:
    """(T_all,) position of each grasp among the grasps of the sessions ``local``, else -1."""
    out = torch.full((sum(lengths),), -1, dtype=torch.long)
    starts = np.cumsum([0, *lengths])
    at = 0
    for g in local:
        out[starts[g] : starts[g + 1]] = torch.arange(at, at + lengths[g])
        at += lengths[g]
    return out


def _raw(
    data: _Data, cfg: ModelConfig, idx: torch.Tensor, extractor: nn.Module, x: torch.Tensor
) -> torch.Tensor:
    """Raw features of the grasps idx with network inputs x (`inputs.assemble`)."""
    cnn = extractor(x) if cfg.uses_cnn else None
    vol = data.vol[idx] if data.vol is not None else None
    return assemble(cfg, cnn, data.level[idx], vol)


class _Stage1Net(nn.Module):
    """F and G_1: mu, sigma of grasps from their inputs and Trend IDs (what DDP wraps)."""

    def __init__(self, cfg: ModelConfig, extractor: FeatureCNN, head: WeightHead) -> None:
        super().__init__()
        self.cfg = cfg
        self.head = head
        self.extractor = extractor if cfg.uses_cnn else None

    def forward(
        self, data: _Data, idx: torch.Tensor, x: torch.Tensor, z: torch.Tensor, a: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """G_1([raw; z]) at depths a of the grasps idx with (augmented) inputs x."""
        f = _raw(data, self.cfg, idx, self.extractor or nn.Identity(), x)
        out: tuple[torch.Tensor, torch.Tensor] = self.head(torch.cat([f, z], dim=1), a)
        return out


class _Stage2Net(nn.Module):
    """G at precomputed interpolation weights (what DDP wraps in stage 2)."""

    def __init__(self, head: WeightHead) -> None:
        super().__init__()
        self.head = head

    def forward(
        self, inputs: torch.Tensor, weights: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """`WeightHead.at`."""
        return self.head.at(inputs, weights)


def gaussian_nll2(y: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """Elementwise (y - mu)^2 / sigma^2 + log(2 pi sigma^2) (twice the Gaussian NLL)."""
    r = (y - mu) / sigma
    return r * r + 2.0 * torch.log(sigma) + LOG_2PI


def _flips(n: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Which of n images to flip along y and which along x (probability 1/2 each)."""
    fy = torch.rand(n, generator=gen) < 0.5
    fx = torch.rand(n, generator=gen) < 0.5
    return fy, fx


def _apply_flips(x: torch.Tensor, fy: torch.Tensor, fx: torch.Tensor) -> torch.Tensor:
    """The images x flipped along y where fy and along x where fx."""
    x = torch.where(fy[:, None, None, None], x.flip(2), x)
    return torch.where(fx[:, None, None, None], x.flip(3), x)


def _steps(
    order: torch.Tensor, data: _Data, tc: TrainConfig, ranks: Ranks
) -> list[tuple[int, torch.Tensor, torch.Tensor | None]]:
    """Stage 1's minibatches of an epoch: (size, this rank's grasps, which of the batch).

    The batches are those of one process (``stage1_batch`` grasps of the permutation of all
    fitted grasps, a last one of fewer than 2 dropped); each rank takes its sessions' grasps
    of each (``which``: their positions in the batch; None: all, one process). A rank with
    none in a batch takes one of its grasps at weight 0 (``which`` empty) so that it still
    joins the step's gradient sum.
    """
    out: list[tuple[int, torch.Tensor, torch.Tensor | None]] = []
    for k in range(0, len(order), tc.stage1_batch):
        batch = order[k : k + tc.stage1_batch]
        if len(batch) < 2:
            continue
        if not ranks.distributed:
            out.append((len(batch), batch, None))
            continue
        local = data.local_of[batch]
        which = torch.nonzero(local >= 0)[:, 0]
        idx = local[which] if len(which) else data.local_of[data.local_of >= 0][:1]
        out.append((len(batch), idx, which))
    return out


def _stage1(
    data: _Data,
    cfg: ModelConfig,
    tc: TrainConfig,
    gen: torch.Generator,
    bar: tqdm,
    ranks: Ranks,
    phase: Phase,
) -> tuple[FeatureCNN, WeightHead, torch.Tensor, int]:
    """F, G_1, the static session Trend IDs e_s (S, d) and the epoch kept (best validation)."""
    d = cfg.trend_dim
    extractor = FeatureCNN(cfg)
    head = WeightHead(cfg, cfg.feature_size + d)
    every = tc.z_noise_std * torch.randn(len(data.fit_counts), d, generator=gen)
    emb = nn.Parameter(every[data.index] if ranks.distributed else every)
    net = ranks.wrap(_Stage1Net(cfg, extractor, head))
    cnn_params = list(extractor.parameters()) if cfg.uses_cnn else []
    params: list[torch.Tensor] = [*cnn_params, *head.parameters()]
    groups: list[dict[str, Any]] = [{'params': params}, {'params': [emb], 'weight_decay': 0.0}]
    opt = torch.optim.AdamW(groups, lr=tc.stage1_lr, weight_decay=tc.weight_decay)
    y_all = data.y[data.sid, data.slot]
    a_all = data.depth[data.sid, data.slot]
    held = data.val[data.sid, data.slot]
    train_idx, val_idx = torch.nonzero(~held)[:, 0], torch.nonzero(held)[:, 0]
    if ranks.distributed:  # every rank draws the one-process permutation of all grasps
        train_idx = torch.nonzero(~data.held_all)[:, 0]
    has_val = sum(data.val_counts) > 0
    best = (float('inf'), 0, copy.deepcopy((extractor.state_dict(), head.state_dict(), emb.data)))
    first = 0
    if phase.loop is not None:
        first = _restore_stage1(phase.loop, extractor, head, emb, opt, gen)
        best = phase.loop['best']
        bar.update(first)
    with ranks.synced_batchnorm(extractor):  # BN over the whole batch, as one process
        for epoch in range(first, tc.stage1_epochs):
            extractor.train()
            order = train_idx[torch.randperm(len(train_idx), generator=gen)]
            steps = _steps(order, data, tc, ranks)
            images = data.images([idx for _, idx, _ in steps])
            for (n, idx, which), x in zip(steps, images, strict=True):
                # the draws of the whole batch, as one process makes them; this rank's part
                flips = _flips(n, gen) if cfg.uses_cnn else None
                noise = tc.z_noise_std * torch.randn((n, d), generator=gen)
                if which is not None:
                    noise = noise[which] if len(which) else torch.zeros(1, d)
                    if flips is not None:
                        fy, fx = flips
                        flips = (fy[which], fx[which]) if len(which) else (fy[:1] & 0, fx[:1] & 0)
                if flips is not None:
                    x = _apply_flips(x, *flips)
                z = emb[data.sid[idx]] + noise
                mu, sigma = net(data, idx, x, z, a_all[idx, None])
                nll2 = gaussian_nll2(y_all[idx, None], mu, sigma)
                if which is None:
                    loss = nll2.mean()
                else:
                    loss = nll2.sum() / n if len(which) else 0.0 * nll2.sum()
                opt.zero_grad(set_to_none=True)
                loss.backward()  # type: ignore[no-untyped-call]
                opt.step()
            bar.update(1)
            ranks.same_buffers(extractor)
            if has_val:
                extractor.eval()
                with torch.no_grad():
                    nll2 = _val_nll2(data, cfg, val_idx, extractor, head, emb, y_all, a_all)
                    if ranks.distributed:
                        total_nll2, count = ranks.sum(float(nll2.sum()), float(nll2.numel()))
                        val = total_nll2 / count
                    else:
                        val = float(nll2.mean())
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
                live = (extractor.state_dict(), head.state_dict(), emb.data)
                best = (float('nan'), epoch + 1, live)
                bar.set_postfix(stage=1, nll2=f'{loss.item():.3f}')
            if phase.due(epoch + 1):
                state: dict[str, Any] = {'extractor': extractor.state_dict()}
                state['head'] = head.state_dict()
                state.update(emb=emb.data, opt=opt.state_dict(), gen=gen.get_state(), best=best)
                phase.save(epoch + 1, state)
    extractor.load_state_dict(best[2][0])
    head.load_state_dict(best[2][1])
    ranks.same_buffers(extractor)
    extractor.eval()
    return extractor, head, best[2][2].detach().clone(), best[1]


def _restore_stage1(
    loop: dict[str, Any],
    extractor: nn.Module,
    head: nn.Module,
    emb: torch.Tensor,
    opt: torch.optim.Optimizer,
    gen: torch.Generator,
) -> int:
    """Load a stage-1 loop state (`resume`); the epoch to continue from."""
    extractor.load_state_dict(loop['extractor'])
    head.load_state_dict(loop['head'])
    with torch.no_grad():
        emb.copy_(loop['emb'])
    opt.load_state_dict(loop['opt'])
    gen.set_state(loop['gen'])
    set_rng_states(loop['rng'])
    return int(loop['epoch'])


def _val_nll2(
    data: _Data,
    cfg: ModelConfig,
    idx: torch.Tensor,
    extractor: nn.Module,
    head: WeightHead,
    emb: torch.Tensor,
    y_all: torch.Tensor,
    a_all: torch.Tensor,
) -> torch.Tensor:
    """(n, 1) 2 x NLL of the validation grasps idx at their sessions' e_s (no noise).

    In memory: one batch; from the cache: batches of `FEATURE_BATCH` images (memory maps).
    """
    if not len(idx):
        return torch.zeros(0, 1)
    step = FEATURE_BATCH if isinstance(data.x, GraspImages) else len(idx)
    batches = [idx[k : k + step] for k in range(0, len(idx), step)]
    out = []
    for b, x in zip(batches, data.images(batches), strict=True):
        f = _raw(data, cfg, b, extractor, x)
        mu, sigma = head(torch.cat([f, emb[data.sid[b]]], dim=1), a_all[b, None])
        out.append(gaussian_nll2(y_all[b, None], mu, sigma))
    return torch.cat(out)


def _cosine(
    opt: torch.optim.Optimizer, steps: int, final: float
) -> torch.optim.lr_scheduler.LambdaLR:
    """Learning rates decayed as final + (1 - final) (1 + cos(pi k / steps)) / 2."""
    n = max(steps, 1)
    return torch.optim.lr_scheduler.LambdaLR(
        opt, lambda k: final + (1 - final) * 0.5 * (1 + float(np.cos(np.pi * min(k / n, 1.0))))
    )


def _raw_features(
    extractor: FeatureCNN,
    data: _Data,
    cfg: ModelConfig,
    sessions: Sequence[Session],
    run: TrainRun,
) -> torch.Tensor:
    """(T, Df) raw features of this rank's grasps under the frozen F (cached with a cache)."""

    def compute() -> torch.Tensor:
        with torch.no_grad():
            idx = torch.arange(len(data.x))
            step = FEATURE_BATCH
            batches = [idx[k : k + step] for k in range(0, len(idx), step)]
            return torch.cat(
                [
                    _raw(data, cfg, b, extractor, x)
                    for b, x in zip(batches, data.images(batches), strict=True)
                ]
            )

    if run.cache is None:
        return compute()
    return run.cache.features([sessions[k] for k in data.index], extractor, cfg, compute)


def _every_session(rows: torch.Tensor, data: _Data, ranks: Ranks) -> torch.Tensor:
    """Per-grasp rows of this rank's sessions -> those of all sessions, in session order."""
    if not ranks.distributed:
        return rows
    counts = data.mask.sum(1).tolist()
    mine = dict(zip(data.index, torch.split(rows, counts), strict=True))
    every = {k: v for part in ranks.gather(mine) for k, v in part.items()}
    return torch.cat([every[k] for k in range(len(data.fit_counts))])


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
    ranks: Ranks,
    phase: Phase,
) -> tuple[torch.Tensor, torch.Tensor, dict[str, float]]:
    """Train G (in place) and the Trend states; z, zdot (S, N, d) and facts of the run.

    Facts: ``stage2_loss`` (the last epoch's loss, with its noise), ``stage2_fit_loss``
    (the loss without noise at the kept epoch's weights), the kept epoch, its validation
    score and sigma_scale.

    Under DDP this rank's sessions' Trend states only; the losses, validation scores and
    sigma_scale are those of all the ranks' grasps.
    """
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
    net = ranks.wrap(_Stage2Net(head))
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
    total = float(sum(data.fit_counts)) if ranks.distributed else float(fit.sum())
    has_val = sum(data.val_counts) > 0
    cnn_noise = tc.cnn_noise_std if cfg.uses_cnn else 0.0
    k_cnn = cfg.feature_dim  # F(x) comes first in f (inputs.assemble)

    n_all = max(c + v for c, v in zip(data.fit_counts, data.val_counts, strict=True))
    rows = torch.tensor(data.index)

    def draw(shape: torch.Size) -> torch.Tensor:
        """Noise of this rank's part of the one-process draw over all sessions."""
        if not ranks.distributed:
            return torch.randn(shape, generator=gen)
        every = torch.randn((len(data.fit_counts), n_all, *shape[2:]), generator=gen)
        return every[rows, :n]

    def forward(noisy: bool) -> tuple[torch.Tensor, ...]:
        z, v = rollout(torch.cat([z0, s_v * v0_w], dim=1), eps_scale * eps_w, dt)
        zn, fn = z, f
        if noisy:
            zn = z + tc.z_noise_std * draw(z.shape)
            fn = f + tc.feature_noise_std * draw(f.shape)
            if cnn_noise > 0:
                extra = cnn_noise * draw(f[..., :k_cnn].shape)
                fn = torch.cat([fn[..., :k_cnn] + extra, fn[..., k_cnn:]], dim=-1)
        mu, sigma = net(torch.cat([fn, zn], dim=-1).reshape(-1, f.shape[-1] + d), interp)
        r = ((y - mu) / sigma).reshape(n_sess, n)
        return z, v, gaussian_nll2(y, mu, sigma).reshape(n_sess, n), r

    def mean_over_ranks(values: torch.Tensor) -> float:
        if not ranks.distributed:
            return float(values.mean())
        total_v, count = ranks.sum(float(values.sum()), float(values.numel()))
        return total_v / count

    best = (float('inf'), 0, copy.deepcopy((head.state_dict(), [t.data for t in trend])))
    facts = {'stage2_loss': float('nan')}
    first = 0
    if phase.loop is not None:
        loop = phase.loop
        head.load_state_dict(loop['head'])
        with torch.no_grad():
            for t, value in zip(trend, loop['trend'], strict=True):
                t.copy_(value)
        opt.load_state_dict(loop['opt'])
        sched.load_state_dict(loop['sched'])
        gen.set_state(loop['gen'])
        set_rng_states(loop['rng'])
        best, facts, first = loop['best'], loop['facts'], int(loop['epoch'])
        bar.update(first)
    for epoch in range(first, tc.stage2_epochs):
        z, v, nll2, _ = forward(True)
        l_eps, l_v, l_p = prior_terms(z, v, eps_scale * eps_w, dt, data.mask[:, 1:], lc)
        l_obs = (nll2 * fit).sum()
        loss = (lc.alpha * l_obs + lc.beta * l_eps + lc.gamma * l_v + lc.zeta * l_p) / total
        opt.zero_grad(set_to_none=True)
        loss.backward()  # type: ignore[no-untyped-call]
        opt.step()
        sched.step()
        bar.update(1)
        facts['stage2_loss'] = ranks.sum(float(loss.detach()))[0]
        last = epoch + 1 == tc.stage2_epochs
        if has_val and ((epoch + 1) % tc.val_every == 0 or last):
            with torch.no_grad():
                val = mean_over_ranks(forward(False)[2][data.val])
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
        if phase.due(epoch + 1):
            state: dict[str, Any] = {'head': head.state_dict()}
            state['trend'] = [t.data for t in trend]
            state.update(opt=opt.state_dict(), sched=sched.state_dict(), gen=gen.get_state())
            phase.save(epoch + 1, {**state, 'best': best, 'facts': dict(facts)})
    head.load_state_dict(best[2][0])
    with torch.no_grad():
        for t, value in zip(trend, best[2][1], strict=True):
            t.copy_(value)
        z, v, nll2, r = forward(False)
        l_eps, l_v, l_p = prior_terms(z, v, eps_scale * eps_w, dt, data.mask[:, 1:], lc)
        l_obs = (nll2 * fit).sum()
        fit_loss = (lc.alpha * l_obs + lc.beta * l_eps + lc.gamma * l_v + lc.zeta * l_p) / total
    scale = math.sqrt(mean_over_ranks(r[data.val] ** 2)) if has_val else 1.0
    facts.update(stage2_best_epoch=float(best[1]), stage2_val_nll2=best[0], sigma_scale=scale)
    facts['stage2_fit_loss'] = ranks.sum(float(fit_loss))[0]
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
    run: TrainRun | None = None,
) -> GraspModel:
    """Train F (stage 1) and G with the sessions' Trend trajectories (stage 2).

    ``run``: the on-disk cache the sessions come from, training checkpoints, the ranks of a
    torchrun training (`TrainRun`; default: in memory, no checkpoints, one process).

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

            return select_and_train(sessions, tc, progress=progress, run=run)
        tc = replace(tc, cnn_noise_std=base.info.get('cnn_noise_std', tc.cnn_noise_std))
    start = time.perf_counter()
    first = stage1(sessions, tc, base=base, progress=progress, run=run)
    model = stage2(sessions, tc, first, progress=progress, run=run)
    model.info['seconds'] = time.perf_counter() - start
    return model


def stage1(
    sessions: Sequence[Session],
    tc: TrainConfig,
    *,
    base: GraspModel | None = None,
    progress: bool = False,
    run: TrainRun | None = None,
) -> Stage1:
    """Units, tensors and stage 1 of `train_model` (over a base: its F, no training)."""
    run = run or TrainRun()
    _check_sessions(sessions, base.config if base is not None else tc.model)
    gen = torch.Generator().manual_seed(tc.seed)
    torch.manual_seed(tc.seed)
    if base is None:
        cfg = _units(sessions, tc.model, run.cache)
        volumes, scale = _volumes(sessions, cfg, run)
        if volumes is not None:
            cfg = replace(cfg, volume_scale_mm3=scale)
    else:
        cfg = replace(
            tc.model,
            **{k: getattr(base.config, k) for k in _BASE_FIELDS},
        )
        volumes, _ = _volumes(sessions, cfg, run)
    data = _tensors(sessions, cfg, volumes, tc.val_frac, gen, run)
    d = cfg.trend_dim
    epochs1 = 0
    phase = run.checkpoint.begin() if base is None else None
    with tqdm(
        total=0 if base else tc.stage1_epochs,
        desc='train stage 1',
        unit='epoch',
        disable=not progress or base is not None or not run.ranks.main,
    ) as bar:
        if phase is not None and phase.result is not None:
            extractor, head, emb, mean, std, epochs1 = _stage1_result(phase.result, cfg, gen)
            raw = _raw_features(extractor, data, cfg, sessions, run)
        elif base is None:
            assert phase is not None
            extractor, head1, emb, epochs1 = _stage1(data, cfg, tc, gen, bar, run.ranks, phase)
            raw = _raw_features(extractor, data, cfg, sessions, run)
            every = _every_session(raw, data, run.ranks)
            mean, std = every.mean(0), torch.maximum(every.std(0), feature_std_floor(cfg))
            head = _fold(head1, mean, std)
            phase.end(
                {
                    'extractor': extractor.state_dict(),
                    'head': head.state_dict(),
                    'emb': emb,
                    'mean': mean,
                    'std': std,
                    'epochs': epochs1,
                    'gen': gen.get_state(),
                }
            )
        else:
            extractor = copy.deepcopy(base.extractor)
            mean, std = base.feature_mean, base.feature_std
            raw = _raw_features(extractor, data, cfg, sessions, run)
            head = WeightHead(cfg, cfg.feature_size + d)
            every_emb = tc.z_noise_std * torch.randn(len(sessions), d, generator=gen)
            emb = every_emb[data.index] if run.ranks.distributed else every_emb
    feats = (raw - mean) / std
    return Stage1(cfg, data, extractor, head, emb, mean, std, feats, epochs1, gen.get_state())


def _stage1_result(
    result: dict[str, Any], cfg: ModelConfig, gen: torch.Generator
) -> tuple[FeatureCNN, WeightHead, torch.Tensor, torch.Tensor, torch.Tensor, int]:
    """F, G, e_s, mean, std and epoch of a recorded stage 1 (`resume`); sets gen's state."""
    extractor = FeatureCNN(cfg)
    extractor.load_state_dict(result['extractor'])
    extractor.eval()
    head = WeightHead(cfg, cfg.feature_size + cfg.trend_dim)
    head.load_state_dict(result['head'])
    gen.set_state(result['gen'])
    return extractor, head, result['emb'], result['mean'], result['std'], int(result['epochs'])


def stage2(
    sessions: Sequence[Session],
    tc: TrainConfig,
    first: Stage1,
    *,
    progress: bool = False,
    run: TrainRun | None = None,
) -> GraspModel:
    """Stage 2 of `train_model` from a stage 1 (left unchanged: it can start several).

    Under DDP every rank returns the whole model (the ranks' Trend trajectories gathered).
    """
    run = run or TrainRun()
    start = time.perf_counter()
    cfg, d = first.cfg, first.cfg.trend_dim
    gen = torch.Generator()
    gen.set_state(first.gen_state)
    head = copy.deepcopy(first.head)
    head.train()
    phase = run.checkpoint.begin()
    if phase.result is not None:
        head.load_state_dict(phase.result['head'])
        z, v, facts = phase.result['z'], phase.result['v'], phase.result['facts']
    else:
        with tqdm(
            total=tc.stage2_epochs,
            desc='train stage 2',
            unit='epoch',
            disable=not progress or not run.ranks.main,
        ) as bar:
            z, v, facts = _stage2(
                first.feats, first.data, head, first.emb, cfg, tc, gen, bar, run.ranks, phase
            )
        phase.end({'head': head.state_dict(), 'z': z, 'v': v, 'facts': facts})
    cfg = replace(cfg, sigma_scale=facts['sigma_scale'])
    calibrated = WeightHead(cfg, cfg.feature_size + d)
    calibrated.load_state_dict(head.state_dict())
    states = torch.cat([z, v], dim=-1)
    mine = {g: states[k, : len(sessions[g])].numpy() for k, g in enumerate(first.data.index)}
    every = {k: a for part in run.ranks.gather(mine) for k, a in part.items()}
    trained = tuple(
        TrainedTrend(s.name, readonly(s.times_s), readonly(every[k]), s.calibration)
        for k, s in enumerate(sessions)
    )
    starts = torch.from_numpy(np.stack([every[k][0] for k in range(len(sessions))]))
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
        _population_prior(starts, tc.prior_ridge),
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
