"""Two-stage training of the grasp-weight model on labelled sessions.

The units (set from the data, stored in the checkpoint's ModelConfig), the footprint volumes
(each session's with its cell calibration, which the checkpoint keeps) and the sessions as
tensors are `train_data`'s. A fraction val_frac of each session's grasps is held out of every
loss (validation): it picks the epoch of each stage (early stopping) and calibrates sigma.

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

The file reads: the networks DDP wraps (`_Stage1Net`, `_Stage2Net`), the two stages' losses
(`_Stage1Loss`, `_Stage2Loss`), each trained by the one fit loop (`fit`: early stopping, the
kept epoch, checkpoints), and `stage1` / `stage2`, the two halves of `train_model`, so that
candidates differing only in stage 2 share one stage 1 (bit-identical to training each).
Inputs ``auto`` (`TrainConfig`'s default) are not a layout: `select_inputs.select_and_train`,
the entry point, picks the inputs and ``cnn_noise_std`` on held-out training sessions
(`selection`), then trains the pick as above on all sessions.

How it runs (`TrainRun`, hooks behind the losses and `fit`): data in memory or from the keyed
on-disk session cache (`data_cache`: the same model bit for bit); training checkpoints
(`resume`: a resumed run gives the same model bit for bit); one process or the ranks of a
torchrun (`ranks`: each owns its sessions and their Trend parameters, F and G are
DDP-synchronised, every rank makes the one-process random draws and uses its part, so the run
follows one process to float rounding).

Calibration: sigma_scale c = sqrt(mean r^2) of the held-out grasps' standardised residuals
r = (y - mu) / sigma at their trained Trend states (sigma is otherwise fitted to the grasps it
was trained on and too small for new ones).
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
import torch
from torch import nn

from trendid_ros.core.model.config import AUTO_INPUTS, ModelConfig
from trendid_ros.core.model.data_cache import GraspImages, SessionCache
from trendid_ros.core.model.errors import ModelConfigError
from trendid_ros.core.model.extractor import FeatureCNN
from trendid_ros.core.model.fit import fit
from trendid_ros.core.model.grasp_model import GraspModel, TrainedTrend, TrendPrior, readonly
from trendid_ros.core.model.head import WeightHead, interp_weights
from trendid_ros.core.model.inputs import feature_std_floor
from trendid_ros.core.model.ranks import SINGLE, Ranks
from trendid_ros.core.model.resume import Checkpointer
from trendid_ros.core.model.selection import SelectionConfig
from trendid_ros.core.model.train_data import (
    FEATURE_BATCH,
    TrainData,
    check_sessions,
    distinct_calibrations,
    every_session,
    raw_features,
    tensors,
    units,
    volumes,
)
from trendid_ros.core.model.trend import prior_terms, rollout, time_steps, whitening
from trendid_ros.core.session import Session

LOG_2PI = float(np.log(2.0 * np.pi))


@dataclass(frozen=True)
class TrainConfig:
    """Options of `train_model`."""

    model: ModelConfig = field(default_factory=lambda: ModelConfig(inputs=AUTO_INPUTS))
    """Architecture and loss weights (unit and range fields are set from the data). Its
    ``inputs`` default here is ``auto``: the inputs are picked on held-out training sessions
    (`selection`); give ``both``, ``volume``, ``cnn`` or ``law`` to train that layout alone."""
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


class _Stage1Net(nn.Module):
    """F and G_1: mu, sigma of grasps from their inputs and Trend IDs (what DDP wraps)."""

    def __init__(self, cfg: ModelConfig, extractor: FeatureCNN, head: WeightHead) -> None:
        super().__init__()
        self.cfg = cfg
        self.head = head
        self.extractor = extractor if cfg.uses_cnn else None

    def forward(
        self, data: TrainData, idx: torch.Tensor, x: torch.Tensor, z: torch.Tensor, a: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """G_1([raw; z]) at depths a of the grasps idx with (augmented) inputs x."""
        f = data.raw(self.cfg, idx, self.extractor or nn.Identity(), x)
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


class _Stage1Loss:
    """Stage 1's loss (module docstring) on minibatches, for `fit`.

    Under DDP each rank takes its grasps of the one-process batches and its part of the
    one-process draws (flips, z noise), and its share of the batch mean.
    """

    def __init__(
        self,
        data: TrainData,
        cfg: ModelConfig,
        tc: TrainConfig,
        gen: torch.Generator,
        ranks: Ranks,
    ) -> None:
        d = cfg.trend_dim
        self.data, self.cfg, self.tc, self.gen, self.ranks = data, cfg, tc, gen, ranks
        self.uses_cnn = cfg.uses_cnn
        self.extractor = FeatureCNN(cfg)
        self.head = WeightHead(cfg, cfg.feature_size + d)
        every = tc.z_noise_std * torch.randn(len(data.fit_counts), d, generator=gen)
        self.emb = nn.Parameter(data.mine(every))
        self.net = ranks.wrap(_Stage1Net(cfg, self.extractor, self.head))
        cnn_params = list(self.extractor.parameters()) if cfg.uses_cnn else []
        params: list[torch.Tensor] = [*cnn_params, *self.head.parameters()]
        groups: list[dict[str, Any]] = [
            {'params': params},
            {'params': [self.emb], 'weight_decay': 0.0},
        ]
        self.opt = torch.optim.AdamW(groups, lr=tc.stage1_lr, weight_decay=tc.weight_decay)
        self.y = data.y[data.sid, data.slot]
        self.a = data.depth[data.sid, data.slot]
        self.val_idx = torch.nonzero(data.val[data.sid, data.slot])[:, 0]
        self.fit_idx = torch.nonzero(~data.held_all)[:, 0]  # all ranks' fitted grasps
        self.validates = data.validates
        self.parts: dict[str, Any] = {
            'extractor': self.extractor,
            'head': self.head,
            'emb': self.emb,
            'opt': self.opt,
            'gen': gen,
        }
        self.kept: tuple[str, ...] = ('extractor', 'head', 'emb')

    def step(self) -> float:
        """One epoch of minibatches of ``stage1_batch`` fitted grasps (a last one < 2 dropped)."""
        self.extractor.train()
        data, d, gen = self.data, self.cfg.trend_dim, self.gen
        order = self.fit_idx[torch.randperm(len(self.fit_idx), generator=gen)]
        size = self.tc.stage1_batch
        batches = [order[k : k + size] for k in range(0, len(order), size)]
        steps = [(len(b), *data.part(b)) for b in batches if len(b) >= 2]
        last = math.nan
        for (n, idx, which), x in zip(steps, data.images([s[1] for s in steps]), strict=True):
            # the draws of the whole batch, as one process makes them; this rank's part
            flips = [torch.rand(n, generator=gen) < 0.5 for _ in range(2)] if self.uses_cnn else []
            noise = self.tc.z_noise_std * torch.randn((n, d), generator=gen)
            if flips:  # along y, along x
                fy, fx = (f[which] if len(which) else f[:1] & False for f in flips)
                x = torch.where(fy[:, None, None, None], x.flip(2), x)
                x = torch.where(fx[:, None, None, None], x.flip(3), x)
            z = self.emb[data.sid[idx]] + (noise[which] if len(which) else torch.zeros(1, d))
            mu, sigma = self.net(data, idx, x, z, self.a[idx, None])
            nll2 = gaussian_nll2(self.y[idx, None], mu, sigma)
            loss = nll2.sum() / n if len(which) else 0.0 * nll2.sum()
            self.opt.zero_grad(set_to_none=True)
            loss.backward()  # type: ignore[no-untyped-call]
            self.opt.step()
            last = loss.item()
        self.ranks.same_buffers(self.extractor)
        return last

    def score(self) -> float:
        """Mean 2 x NLL of the validation grasps at their sessions' e_s (no noise).

        In memory: one batch; from the cache: batches of `FEATURE_BATCH` images (memory maps).
        """
        self.extractor.eval()
        idx, data = self.val_idx, self.data
        nll2 = torch.zeros(0, 1)
        if len(idx):
            step = FEATURE_BATCH if isinstance(data.x, GraspImages) else len(idx)

            def batch(b: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
                f = data.raw(self.cfg, b, self.extractor, x)
                mu, sigma = self.head(
                    torch.cat([f, self.emb[data.sid[b]]], dim=1), self.a[b, None]
                )
                return gaussian_nll2(self.y[b, None], mu, sigma)

            nll2 = data.batched(idx, step, batch)
        return self.ranks.mean(nll2)


class _Stage2Loss:
    """Stage 2's loss (module docstring) over all sessions at once, for `fit`.

    Trains G (in place) and the Trend states Z_0 = [z0; s_v v0_w], eps = s_e sqrt(dt) eps_w
    of this rank's sessions (each rank draws the one-process noise and takes its part);
    ``fit``: the non-held-out grasps; ``total``: their count over all ranks.
    """

    def __init__(
        self,
        feats: torch.Tensor,
        data: TrainData,
        head: WeightHead,
        emb: torch.Tensor,
        cfg: ModelConfig,
        tc: TrainConfig,
        gen: torch.Generator,
        ranks: Ranks,
    ) -> None:
        n_sess, n = data.y.shape
        d, lc = cfg.trend_dim, cfg.trend_loss
        self.data, self.cfg, self.tc, self.gen, self.ranks = data, cfg, tc, gen, ranks
        self.f = torch.zeros(n_sess, n, feats.shape[1])
        self.f[data.sid, data.slot] = feats
        self.dt = time_steps(data.tau, lc)
        self.s_v, s_e = whitening(lc)
        self.eps_scale = s_e * self.dt.sqrt().unsqueeze(-1)
        self.trend = [
            nn.Parameter(emb.clone()),  # z0
            nn.Parameter(torch.zeros_like(emb)),  # v0_w
            nn.Parameter(torch.zeros(n_sess, max(n - 1, 0), d)),  # eps_w
        ]
        self.net = ranks.wrap(_Stage2Net(head))
        self.opt = torch.optim.AdamW(
            [
                {'params': list(head.parameters()), 'lr': tc.head_lr},
                {'params': self.trend, 'lr': tc.trend_lr, 'weight_decay': 0.0},
            ],
            weight_decay=tc.weight_decay,
        )
        steps, final = max(tc.stage2_epochs, 1), tc.final_lr_frac
        sched = torch.optim.lr_scheduler.LambdaLR(  # cosine decay to final_lr_frac
            self.opt,
            lambda k: final + (1 - final) * 0.5 * (1 + float(np.cos(np.pi * min(k / steps, 1.0)))),
        )
        self.sched = sched
        interp = torch.from_numpy(interp_weights(data.depth.double().numpy(), cfg)).float()
        self.interp = interp.reshape(-1, 1, cfg.knots)  # one depth per grasp
        self.fit = data.mask & ~data.val
        self.total = float(sum(data.fit_counts))
        self.n_all = max(c + v for c, v in zip(data.fit_counts, data.val_counts, strict=True))
        self.validates = data.validates
        self.parts = {
            'head': head,
            'trend': self.trend,
            'opt': self.opt,
            'sched': sched,
            'gen': gen,
        }
        self.kept: tuple[str, ...] = ('head', 'trend')

    def draw(self, shape: torch.Size) -> torch.Tensor:
        """Noise of this rank's part of the one-process draw over all sessions."""
        every = torch.randn(
            (len(self.data.fit_counts), self.n_all, *shape[2:]), generator=self.gen
        )
        return self.data.mine(every)[:, : shape[1]]

    def terms(self, noisy: bool) -> tuple[torch.Tensor, ...]:
        """loss, z, zdot (S, N, d), 2 x NLL and standardised residuals (S, N) of every grasp.

        ``noisy``: with the training noise on z, f and f's CNN entries.
        """
        cfg, tc, lc, z0, v0_w, eps_w = self.cfg, self.tc, self.cfg.trend_loss, *self.trend
        z, v = rollout(torch.cat([z0, self.s_v * v0_w], dim=1), self.eps_scale * eps_w, self.dt)
        zn, fn = z, self.f
        if noisy:
            zn = z + tc.z_noise_std * self.draw(z.shape)
            fn = fn + tc.feature_noise_std * self.draw(fn.shape)
            cnn_noise, k = (tc.cnn_noise_std if cfg.uses_cnn else 0.0), cfg.feature_dim
            if cnn_noise > 0:  # F(x) comes first in f (inputs.assemble)
                extra = cnn_noise * self.draw(fn[..., :k].shape)
                fn = torch.cat([fn[..., :k] + extra, fn[..., k:]], dim=-1)
        y = self.data.y.reshape(-1, 1)
        mu, sigma = self.net(
            torch.cat([fn, zn], dim=-1).reshape(-1, fn.shape[-1] + z.shape[-1]), self.interp
        )
        nll2 = gaussian_nll2(y, mu, sigma).reshape(z.shape[:2])
        mask = self.data.mask[:, 1:]
        l_eps, l_v, l_p = prior_terms(z, v, self.eps_scale * eps_w, self.dt, mask, lc)
        l_obs = (nll2 * self.fit).sum()
        loss = (lc.alpha * l_obs + lc.beta * l_eps + lc.gamma * l_v + lc.zeta * l_p) / self.total
        return loss, z, v, nll2, ((y - mu) / sigma).reshape(z.shape[:2])

    def step(self) -> float:
        """One full-batch step; the loss summed over the ranks."""
        loss = self.terms(True)[0]
        self.opt.zero_grad(set_to_none=True)
        loss.backward()  # type: ignore[no-untyped-call]
        self.opt.step()
        self.sched.step()
        return self.ranks.sum(float(loss.detach()))[0]

    def score(self) -> float:
        """Mean 2 x NLL of the validation grasps at their trained Trend states (no noise)."""
        return self.ranks.mean(self.terms(False)[3][self.data.val])


def _population_prior(states0: torch.Tensor, ridge: float) -> TrendPrior:
    """N(mean, cov + ridge diag(cov)) of the sessions' start states (S, 2d)."""
    s = states0.double().numpy()
    k = s.shape[1]
    if len(s) < 2:
        return TrendPrior(readonly(s.mean(axis=0)), readonly(np.eye(k)))
    cov = np.cov(s, rowvar=False, bias=True).reshape(k, k)
    cov = cov + ridge * np.diag(np.diag(cov)) + 1e-9 * np.eye(k)
    return TrendPrior(readonly(s.mean(axis=0)), readonly(cov))


def _fold(head: WeightHead, mean: torch.Tensor, std: torch.Tensor) -> WeightHead:
    """G with inputs ([f] - mean) / std that computes what G_1 computed on raw [f]."""
    out = copy.deepcopy(head)
    out.normalise(mean, std)
    first = out.mlp[0]
    assert isinstance(first, nn.Linear)
    df = len(mean)
    with torch.no_grad():
        w = first.weight[:, :df].clone()
        first.bias.add_(w @ mean)
        first.weight[:, :df] = w * std[None, :]
    return out


@dataclass
class Stage1:
    """What stage 1 leaves for stage 2: candidates that differ only in stage 2 share it."""

    cfg: ModelConfig
    """The model config with its units set from the data."""
    data: TrainData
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

    ``tc.model.inputs`` names the layout (both, volume, cnn); inputs ``auto`` are picked by
    `select_inputs.select_and_train`, the entry point that trains any `TrainConfig`.
    ``run``: the on-disk cache the sessions come from, training checkpoints, the ranks of a
    torchrun training (`TrainRun`; default: in memory, no checkpoints, one process).

    ``base``: reuse its frozen F, units and feature normalisation and skip stage 1 (e.g. a
    no-trend model, ``trend_dim = 0``, over the same features); G then starts fresh, trained
    with the base's inputs (and, for inputs ``auto``, its ``cnn_noise_std``).
    """
    tc = tc or TrainConfig()
    if tc.model.inputs == AUTO_INPUTS and base is not None:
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
    check_sessions(sessions, base.config if base is not None else tc.model)
    gen = torch.Generator().manual_seed(tc.seed)
    torch.manual_seed(tc.seed)
    if base is None:
        cfg = units(sessions, tc.model, run.cache)
        vols, scale = volumes(sessions, cfg, run.cache, run.ranks)
        cfg = cfg if vols is None else replace(cfg, volume_scale_mm3=scale)
    else:
        taken = [f.name for f in fields(ModelConfig) if f.name not in _OWN_FIELDS]
        cfg = replace(tc.model, **{k: getattr(base.config, k) for k in taken})
        vols, _ = volumes(sessions, cfg, run.cache, run.ranks)
    data = tensors(sessions, cfg, vols, tc.val_frac, gen, run.cache, run.ranks)
    epochs, d = 0, cfg.trend_dim
    if base is not None:
        extractor, mean, std = copy.deepcopy(base.extractor), base.feature_mean, base.feature_std
        raw = raw_features(extractor, data, cfg, sessions, run.cache)
        head = WeightHead(cfg, cfg.feature_size + d)
        head.normalise(mean, std)
        emb = data.mine(tc.z_noise_std * torch.randn(len(sessions), d, generator=gen))
    elif (phase := run.checkpoint.begin()).result is not None:  # recorded (`resume`)
        r = phase.result
        extractor, head = FeatureCNN(cfg), WeightHead(cfg, cfg.feature_size + d)
        extractor.load_state_dict(r['extractor'])
        extractor.eval()
        head.load_state_dict(r['head'])
        gen.set_state(r['gen'])
        emb, mean, std, epochs = r['emb'], r['mean'], r['std'], int(r['epochs'])
        raw = raw_features(extractor, data, cfg, sessions, run.cache)
    else:
        loss = _Stage1Loss(data, cfg, tc, gen, run.ranks)
        extractor = loss.extractor
        with run.ranks.synced_batchnorm(extractor):  # BN over the whole batch, as one process
            show = progress and run.ranks.main
            epochs = fit(loss, tc.stage1_epochs, 1, tc.stage1_patience, phase, show, 'stage 1')[0]
        run.ranks.same_buffers(extractor)
        extractor.eval()
        emb = loss.emb.detach().clone()
        raw = raw_features(extractor, data, cfg, sessions, run.cache)
        every = every_session(raw, data, run.ranks)
        mean, std = every.mean(0), torch.maximum(every.std(0), feature_std_floor(cfg))
        head = _fold(loss.head, mean, std)
        recorded = {'extractor': extractor.state_dict(), 'head': head.state_dict(), 'emb': emb}
        phase.end({**recorded, 'mean': mean, 'std': std, 'epochs': epochs, 'gen': gen.get_state()})
    feats = (raw - mean) / std
    return Stage1(cfg, data, extractor, head, emb, mean, std, feats, epochs, gen.get_state())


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
    Its info: ``stage2_loss`` (the last epoch's loss, with its noise), ``stage2_fit_loss``
    (the loss without noise at the kept epoch's weights), the kept epoch, its validation
    score and sigma_scale (module docstring), over all the ranks' grasps.
    """
    run = run or TrainRun()
    start = time.perf_counter()
    cfg, d, data = first.cfg, first.cfg.trend_dim, first.data
    gen = torch.Generator()
    gen.set_state(first.gen_state)
    head = copy.deepcopy(first.head)
    head.train()
    phase = run.checkpoint.begin()
    if phase.result is None:
        loss = _Stage2Loss(first.feats, data, head, first.emb, cfg, tc, gen, run.ranks)
        show, patience = progress and run.ranks.main, tc.stage2_patience * tc.val_every
        epoch, val, last = fit(
            loss, tc.stage2_epochs, tc.val_every, patience, phase, show, 'stage 2'
        )
        with torch.no_grad():
            fit_loss, z, v, _, r = loss.terms(False)
        scale = math.sqrt(run.ranks.mean(r[data.val] ** 2)) if data.validates else 1.0
        facts = {'stage2_loss': last, 'stage2_best_epoch': float(epoch), 'stage2_val_nll2': val}
        facts.update(sigma_scale=scale, stage2_fit_loss=run.ranks.sum(float(fit_loss))[0])
        phase.end({'head': head.state_dict(), 'z': z, 'v': v, 'facts': facts})
    else:  # recorded (`resume`)
        head.load_state_dict(phase.result['head'])
        z, v, facts = phase.result['z'], phase.result['v'], phase.result['facts']
    cfg = replace(cfg, sigma_scale=facts['sigma_scale'])
    calibrated = WeightHead(cfg, cfg.feature_size + d)
    calibrated.load_state_dict(head.state_dict())
    states = torch.cat([z, v], dim=-1)
    mine = {g: states[k, : len(sessions[g])].numpy() for k, g in enumerate(data.index)}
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
        distinct_calibrations(sessions),
    )


_OWN_FIELDS = (
    'trend_dim',
    'hidden',
    'sigma_min',
    'sigma_max',
    'sigma_scale',
    'law_residual',
    'law_capacity_trend',
    'trend_loss',
)
"""ModelConfig fields (G's and the Trend's) that a model over a base model's F sets itself;
it takes every other field (F's, its inputs, the units) from the base."""
