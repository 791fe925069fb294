# mypy: disable-error-code="no-untyped-call"
"""Online update after a labelled grasp, beside fine-tuning and a gain filter on the same grasps.

Trend (``update.p50_ms``, ``p99_ms``): `TrendTracker.add`, warm-started, per grasp of each
unseen session (a fresh tracker each); fine-tuning to the same in-sample error
(``finetune_*``), the gain filter (``gain_*``) and the warm-started fine-tune competitor
(``warm_finetune_*``) on the same grasps. Definitions: docs/BENCHMARKS.md ("Same error").
"""

from __future__ import annotations

import copy
import time
from typing import Any

import numpy as np
import torch

from trendid_ros.bench.config import BenchConfig
from trendid_ros.bench.timing import Timing, time_calls, torch_threads
from trendid_ros.core.model.estimation import TrendPosterior
from trendid_ros.core.model.grasp_model import GraspModel
from trendid_ros.core.model.training import gaussian_nll2
from trendid_ros.core.model.trend_tracker import TrackerConfig, TrendTracker
from trendid_ros.core.session import FloatArray, Session
from trendid_ros.evaluation.adapters import FeatureCache, FinetuneAdapter, FinetuneConfig
from trendid_ros.evaluation.competitors import GainConfig, GainFilter


def _add(tracker: TrendTracker, s: Session, feats: FloatArray, i: int) -> TrendPosterior:
    return tracker.add(feats[i], float(s.depths_mm[i]), float(s.weights_g[i]), float(s.times_s[i]))


def trend_times(model: GraspModel, session: Session, feats: FloatArray) -> Timing:
    """Every `TrendTracker.add` over the session (a fresh tracker), timed."""
    tracker = TrendTracker(model, TrackerConfig())
    return time_calls(lambda i: _add(tracker, session, feats, i), len(session))


def trend_mae_g(
    model: GraspModel, post: TrendPosterior, feats: FloatArray, session: Session
) -> float:
    """In-sample MAE (g) of the grasps in the posterior's window at its MAP states."""
    n, d = post.n_grasps, model.trend_dim
    sl = slice(len(feats) - n, len(feats))  # the window holds the newest n grasps
    mu, _ = model.predict(feats[sl], post.states[:, :d], session.depths_mm[sl, None])
    return float(np.abs(session.weights_g[sl] - mu[:, 0]).mean())


def finetune_to(
    model: GraspModel, session: Session, feats: FloatArray, n: int, mae_g: float, max_steps: int
) -> tuple[float, float, int, bool]:
    """(ms, CPU ms, steps, reached): fine-tune G on the first n grasps to in-sample MAE mae_g."""
    scale = model.config.weight_scale_g
    inputs = model.head_input(torch.as_tensor(feats[:n], dtype=torch.float32), None)
    depth = torch.as_tensor(session.depths_mm[:n], dtype=torch.float32)[:, None]
    y = torch.as_tensor(session.weights_g[:n] / scale, dtype=torch.float32)[:, None]
    t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
    head = copy.deepcopy(model.head).requires_grad_(True)
    opt = torch.optim.Adam(head.parameters(), lr=FinetuneConfig().lr)
    steps = 0
    while True:
        mu, sigma = head(inputs, depth)
        reached = scale * float((mu - y).abs().mean().detach()) <= mae_g
        if reached or steps >= max_steps:
            break
        loss = gaussian_nll2(y, mu, sigma).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        steps += 1
    cpu = (time.thread_time_ns() - c0) / 1e6
    return (time.perf_counter_ns() - t0) / 1e6, cpu, steps, reached


def _finetune_session(
    model: GraspModel, session: Session, feats: FloatArray, max_steps: int
) -> list[tuple[float, float, int, bool]]:
    tracker = TrendTracker(model, TrackerConfig())
    out = []
    for n in range(1, len(session) + 1):
        post = _add(tracker, session, feats, n - 1)
        target = trend_mae_g(model, post, feats[:n], session)
        out.append(finetune_to(model, session, feats, n, target, max_steps))
    return out


def gain_times(model: GraspModel, session: Session, feats: FloatArray) -> Timing:
    """Every `GainFilter.update` over the session (a fresh filter), timed alone.

    Its input, the Trend model's N(mu, sigma^2) at the population z and the executed depth, is
    what the decision already computed (``trend_autotune``), so it is not timed.
    """
    gain = GainFilter(GainConfig(), model.config.time_unit_s)
    mu, sigma = model.predict(feats, None, session.depths_mm[:, None])

    def call(i: int) -> None:
        gain.update(
            float(mu[i, 0]),
            float(sigma[i, 0]),
            float(session.weights_g[i]),
            float(session.times_s[i]),
        )

    return time_calls(call, len(session))


def warm_finetune_times(
    base: GraspModel, session: Session, cfg: FinetuneConfig, shots: int
) -> Timing:
    """The `finetune` competitor's `FinetuneAdapter.learn` for each grasp after the shots.

    One G' per session, warm-started from the grasp before (``update_steps`` Adam steps on
    every grasp so far); the shots' fit (``shot_steps``) is untimed; F is prefetched.
    """
    cache = FeatureCache(base)
    cache.prefetch(session.images_mm, session.calibration)
    adapter = FinetuneAdapter(cache, cfg)
    adapter.learn([session.grasp(i) for i in range(shots)])
    return time_calls(lambda i: adapter.learn([session.grasp(shots + i)]), len(session) - shots)


def bench_update(
    model: GraspModel, base: GraspModel, sessions: list[Session], cfg: BenchConfig
) -> dict[str, Any]:
    """``update.{p50_ms, p99_ms, finetune_p99_ms, ...}`` (module docstring)."""
    with torch_threads(cfg.node_threads):
        feats = [
            np.asarray(model.features(s.images_mm, s.calibration), dtype=np.float64)
            for s in sessions
        ]
        trend_times(model, sessions[0], feats[0])  # warm-up
        parts = [
            trend_times(model, s, f)
            for _ in range(cfg.update_repeats)
            for s, f in zip(sessions, feats, strict=True)
        ]
        trend = _pooled(parts)
        finetune_to(model, sessions[0], feats[0], 5, 0.0, 5)  # warm-up
        runs = [
            r
            for s, f in zip(sessions[: cfg.finetune_sessions], feats, strict=False)
            for r in _finetune_session(model, s, f, cfg.finetune_max_steps)
        ]
        gain_times(model, sessions[0], feats[0])  # warm-up
        gain = _pooled([gain_times(model, s, f) for s, f in zip(sessions, feats, strict=True)])
        warm_finetune_times(base, sessions[0], cfg.warm_finetune, cfg.shots)  # warm-up
        warm = _pooled(
            [warm_finetune_times(base, s, cfg.warm_finetune, cfg.shots) for s in sessions]
        )
        threads = torch.get_num_threads()
    fine = Timing(np.array([r[0] for r in runs]), np.array([r[1] for r in runs]))
    return {
        'p50_ms': trend.p50,
        'p99_ms': trend.p99,
        'max_ms': float(trend.ms.max()),
        'cpu_p50_ms': trend.cpu(50),
        'cpu_p99_ms': trend.cpu(99),
        'finetune_p50_ms': fine.p50,
        'finetune_p99_ms': fine.p99,
        'finetune_cpu_p99_ms': fine.cpu(99),
        'speedup_p99': fine.p99 / trend.p99,
        'gain_p50_ms': gain.p50,
        'gain_p99_ms': gain.p99,
        'gain_ratio_p99': trend.p99 / gain.p99,
        'warm_finetune_p50_ms': warm.p50,
        'warm_finetune_p99_ms': warm.p99,
        'warm_finetune_ratio_p99': warm.p99 / trend.p99,
        'warm_finetune_steps': float(cfg.warm_finetune.update_steps),
        'warm_finetune_updates': float(warm.n),
        'finetune_steps_p50': float(np.median([r[2] for r in runs])),
        'finetune_steps_max': float(max(r[2] for r in runs)),
        'finetune_reached': float(np.mean([r[3] for r in runs])),
        'updates': float(trend.n),
        'finetune_updates': float(fine.n),
        'grasps_per_session': float(len(sessions[0])),
        'threads': float(threads),
    }


def _pooled(parts: list[Timing]) -> Timing:
    """The calls of several timings as one."""
    return Timing(
        np.concatenate([p.ms for p in parts]),
        np.concatenate([p.cpu_ms for p in parts if p.cpu_ms is not None]),
    )
