"""The training sessions as the two stages read them: units, volumes, padded tensors, features.

Units are set from the data (`units`): weight_scale_g = mean weight, time_unit_s = median
interval between consecutive grasps, depth range = executed depths' range, level_ref_mm =
median surface distance, region_mm = image side x the sessions' ``mm_per_px`` fact (unset
when a session lacks it or they disagree); volume_scale_mm3 = mean V at the deepest knot
(`volumes`). A fraction ``val_frac`` of each session's grasps is drawn for validation
(`tensors`).

The data of a run come from memory or from the on-disk cache (`data_cache`: network inputs,
volumes and stage-2 features read back or computed once and kept), and under torchrun each
rank holds its sessions only (`ranks`): `TrainData.mine` and `TrainData.part` are its parts
of the one-process draws and batches.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import nn

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.model.config import ModelConfig
from trendid_ros.core.model.data_cache import GraspImages, SessionCache, image_levels
from trendid_ros.core.model.errors import ModelInputError
from trendid_ros.core.model.inputs import assemble, raw_volumes, volume_scale
from trendid_ros.core.model.preprocess import preprocess, surface_level
from trendid_ros.core.model.ranks import Ranks
from trendid_ros.core.session import FloatArray, Session

FEATURE_BATCH = 256
"""Images per batch where F only computes features (no gradient)."""


@dataclass
class TrainData:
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

    @property
    def validates(self) -> bool:
        """Whether the run holds out any grasp (early stopping, sigma calibration)."""
        return sum(self.val_counts) > 0

    def images(self, batches: list[torch.Tensor]) -> Iterator[torch.Tensor]:
        """(B, 2, S, S) network inputs of each index batch, in order."""
        if isinstance(self.x, GraspImages):
            yield from self.x.batches(batches)
        else:
            for idx in batches:
                yield self.x[idx]

    def batched(
        self,
        idx: torch.Tensor,
        step: int,
        fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    ) -> torch.Tensor:
        """fn(grasps, their network inputs) over batches of ``step`` of ``idx``, concatenated."""
        batches = [idx[k : k + step] for k in range(0, len(idx), step)]
        return torch.cat([fn(b, x) for b, x in zip(batches, self.images(batches), strict=True)])

    def raw(
        self, cfg: ModelConfig, idx: torch.Tensor, f: nn.Module, x: torch.Tensor
    ) -> torch.Tensor:
        """Raw features of the grasps idx with network inputs x under F f (`inputs.assemble`)."""
        vol = self.vol[idx] if self.vol is not None else None
        return assemble(cfg, f(x) if cfg.uses_cnn else None, self.level[idx], vol)

    def mine(self, every: torch.Tensor) -> torch.Tensor:
        """The rows of this rank's sessions of a one-process draw over all sessions."""
        return every[self.index]

    def part(self, batch: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(Positions of this rank's grasps, which of the batch they are) of a batch of all.

        A rank with none in the batch takes one of its grasps (``which`` empty: at weight 0)
        so that it still joins the step's gradient sum.
        """
        local = self.local_of[batch]
        which = torch.nonzero(local >= 0)[:, 0]
        idx = local[which] if len(which) else self.local_of[self.local_of >= 0][:1]
        return idx, which


def check_sessions(sessions: Sequence[Session], cfg: ModelConfig) -> None:
    """ModelInputError naming the first session a model ``cfg`` cannot train on."""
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


def units(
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
        region_mm=region_mm(sessions, cfg.region_mm),
    )


def region_mm(sessions: Sequence[Session], default: float) -> float:
    """min(H, W) x ``mm_per_px`` if every session states the same; else ``default``."""
    sides = set()
    for s in sessions:
        try:
            sides.add(min(s.images_mm.shape[1:]) * float(s.facts.get('mm_per_px', 'nan')))
        except ValueError:
            return default
    side = sides.pop() if len(sides) == 1 else math.nan
    return side if math.isfinite(side) and side > 0 else default


def volumes(
    sessions: Sequence[Session], cfg: ModelConfig, cache: SessionCache | None, ranks: Ranks
) -> tuple[list[FloatArray] | None, float]:
    """Raw volumes (N_s, 2K) mm^3 of this rank's sessions and s_V of all the sessions'.

    Each session's with its own calibration; (None, nan) where the model sees no volume.
    """
    if not cfg.uses_volume:
        return None, math.nan
    out = {}
    for k in ranks.shard(len(sessions)):
        s = sessions[k]
        assert s.calibration is not None  # check_sessions
        try:
            if cache is not None:
                out[k] = cache.volumes(s, cfg)
            else:
                out[k] = raw_volumes(s.images_mm, s.calibration, cfg)
        except ModelInputError as err:
            raise ModelInputError(f'session {s.name}: {err}') from err
    every = {k: v for part in ranks.gather(out) for k, v in part.items()}
    scale = volume_scale(np.concatenate([every[k] for k in range(len(sessions))]), cfg.knots)
    return list(out.values()), scale


def distinct_calibrations(sessions: Sequence[Session]) -> tuple[CellCalibration, ...]:
    """The sessions' distinct calibrations, in order of first use."""
    return tuple(dict.fromkeys(s.calibration for s in sessions if s.calibration is not None))


def tensors(
    sessions: Sequence[Session],
    cfg: ModelConfig,
    vols: list[FloatArray] | None,
    val_frac: float,
    gen: torch.Generator,
    cache: SessionCache | None,
    ranks: Ranks,
) -> TrainData:
    """The sessions of this rank as tensors; the validation grasps of all drawn in order."""
    held_out = []
    for s in sessions:
        m = len(s)
        held = round(val_frac * m) if m > 2 else 0
        held_out.append(torch.randperm(m, generator=gen)[:held])
    local = ranks.shard(len(sessions))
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
        if cache is not None:
            x_mm, med = cache.inputs(s, cfg)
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
    if vols is not None:
        vol = torch.from_numpy(np.concatenate(vols) / cfg.volume_scale_mm3).float()
    lengths = [len(s) for s in sessions]
    starts = np.cumsum([0, *lengths])
    mine = torch.cat([torch.arange(int(starts[g]), int(starts[g + 1])) for g in local])
    local_of = torch.full((sum(lengths),), -1, dtype=torch.long).index_put_(
        (mine,), torch.arange(len(mine))
    )
    return TrainData(
        GraspImages(parts) if cache is not None else torch.cat(xs),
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
        [m - len(h) for m, h in zip(lengths, held_out, strict=True)],
        [len(h) for h in held_out],
        torch.cat(
            [
                torch.zeros(m, dtype=torch.bool).index_fill_(0, h, True)
                for m, h in zip(lengths, held_out, strict=True)
            ]
        ),
        local_of,
    )


def raw_features(
    extractor: nn.Module,
    data: TrainData,
    cfg: ModelConfig,
    sessions: Sequence[Session],
    cache: SessionCache | None,
) -> torch.Tensor:
    """(T, Df) raw features of this rank's grasps under the frozen F (kept in the cache)."""

    def compute() -> torch.Tensor:
        with torch.no_grad():
            idx = torch.arange(len(data.x))
            return data.batched(idx, FEATURE_BATCH, lambda b, x: data.raw(cfg, b, extractor, x))

    if cache is None:
        return compute()
    return cache.features([sessions[k] for k in data.index], extractor, cfg, compute)


def every_session(rows: torch.Tensor, data: TrainData, ranks: Ranks) -> torch.Tensor:
    """Per-grasp rows of this rank's sessions -> those of all sessions, in session order."""
    if not ranks.distributed:
        return rows
    counts = data.mask.sum(1).tolist()
    mine = dict(zip(data.index, torch.split(rows, counts), strict=True))
    every = {k: v for part in ranks.gather(mine) for k, v in part.items()}
    return torch.cat([every[k] for k in range(len(data.fit_counts))])
