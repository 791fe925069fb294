"""Decision latency: a ``sensor_msgs/Image`` (16UC1) in, the insertion depth out, K candidates.

The node's own image callback (`NodeInputs.image`, on an in-process node: `inprocess`), at the
sim cell's size and in a ``large_image`` frame (`data.resized`), beside `engine.decide` alone,
the plain batched pass and the naive per-candidate paths (which must agree with it); the node,
batched and engine paths in `ROUNDS` alternating blocks, so that a change of the machine's
load falls on all alike. Every path gets the probe session's cell calibration (the large
frames' at their scale); stamps increase by `STAMP_STEP_S`. Definitions: docs/BENCHMARKS.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from sensor_msgs.msg import Image

from trendid_ros.bench.config import BenchConfig
from trendid_ros.bench.data import image_messages, scaled_calibration, upscale_factor
from trendid_ros.bench.errors import BenchError
from trendid_ros.bench.inprocess import inprocess_node
from trendid_ros.bench.timing import interleaved, time_calls, torch_threads
from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.model.estimation import TrendPosterior
from trendid_ros.core.model.grasp_model import GraspModel
from trendid_ros.core.model.reference import predict_per_candidate
from trendid_ros.core.policy import choose_depth
from trendid_ros.core.session import FloatArray, ImageArray, Session
from trendid_ros.nodes import ros_messages
from trendid_ros.nodes.engine import LabelledItem, candidate_depths, decide
from trendid_ros.nodes.grasp_weight_node import GraspWeightNode

STAMP_STEP_S = 1e-3
"""Header stamp increment between two timed decisions, s."""
NAIVE_WARMUP = 2
"""Untimed naive decisions (each is K model passes already)."""
ROUNDS = 20
"""Alternating blocks of the node, batched and engine timings (`interleaved`)."""


def head_per_candidate(
    model: GraspModel,
    posterior: TrendPosterior,
    image_mm: ImageArray,
    depths_mm: FloatArray,
    t_s: float,
    cal: CellCalibration | None,
) -> tuple[FloatArray, FloatArray]:
    """mu, sigma (K,): F once, then one posterior G pass per candidate depth."""
    mu, sigma = np.empty(len(depths_mm)), np.empty(len(depths_mm))
    feat = model.features(image_mm[None], cal)[0]
    for k in range(len(depths_mm)):
        m, s = posterior.predict(model, feat, depths_mm[k : k + 1], t_s)
        mu[k], sigma[k] = m[0], s[0]
    return mu, sigma


class _Stamps:
    """Header stamps increasing by `STAMP_STEP_S` from ``t0_s``, one per message sent."""

    def __init__(self, t0_s: float) -> None:
        self.t0_s = t0_s
        self.count = 0

    def stamp(self, msg: Image) -> Image:
        """The message with the next stamp."""
        msg.header.stamp = ros_messages.s_to_stamp(self.t0_s + STAMP_STEP_S * self.count)
        self.count += 1
        return msg


def _warm_posterior(node: GraspWeightNode, session: Session) -> TrendPosterior:
    """Feed one session's labelled grasps to the node's Trend worker (in this thread)."""
    feats = node.session.model.features(session.images_mm, session.calibration)
    for i in range(len(session)):
        node.session.worker.apply(
            LabelledItem(
                feats[i],
                float(session.depths_mm[i]),
                float(session.weights_g[i]),
                float(session.times_s[i]),
            )
        )
    posterior: TrendPosterior = node.session.worker.posterior
    return posterior


def bench_decision(model_path: Path, sessions: list[Session], cfg: BenchConfig) -> dict[str, Any]:
    """``decision.{p50_ms, p99_ms, naive_p99_ms, ...}`` (module docstring)."""
    warm, probe = sessions[0], sessions[-1]
    small = image_messages(probe)
    large = image_messages(probe, cfg.large_image)
    cal = probe.calibration
    if cal is None:
        raise BenchError('the probe session has no cell calibration')
    cal_large = scaled_calibration(cal, upscale_factor(probe.images_mm.shape[1:], cfg.large_image))
    with (
        torch_threads(cfg.node_threads),
        inprocess_node(model_path, cfg.num_candidates, cal) as node,
        inprocess_node(model_path, cfg.num_candidates, cal_large, 'large') as big_node,
    ):
        model, params = node.session.model, node.params
        posterior = _warm_posterior(node, warm)
        _warm_posterior(big_node, warm)
        t0 = float(warm.times_s[-1]) + 1.0
        stamps, stamps_large = _Stamps(t0), _Stamps(t0)
        threads = torch.get_num_threads()
        images = [ros_messages.image_to_mm(m) for m in small]
        rng = np.random.default_rng(0)
        t_probe = t0
        depths = candidate_depths(params)
        z = posterior.state_at(np.array([t_probe]))[0][0, : model.trend_dim]

        def on_image(i: int) -> None:
            node.inputs.image(stamps.stamp(small[i % len(small)]))

        def on_large(i: int) -> None:
            big_node.inputs.image(stamps_large.stamp(large[i % len(large)]))

        def naive(i: int, head_only: bool = False) -> int:
            image = ros_messages.image_to_mm(small[i % len(small)])
            if head_only:
                mu, sigma = head_per_candidate(model, posterior, image, depths, t_probe, cal)
            else:
                mu, sigma = predict_per_candidate(model, image, z, depths, cal)
            return choose_depth(
                depths, mu, sigma, params.target_weight_g, params.tolerance_g, params.policy, rng
            )

        def batched(msgs: list[Image], c: CellCalibration, i: int) -> int:
            image = ros_messages.image_to_mm(msgs[i % len(msgs)])
            mu, sigma = model.predict(model.features(image[None], c), z[None], depths)
            return choose_depth(
                depths,
                mu[0],
                sigma[0],
                params.target_weight_g,
                params.tolerance_g,
                params.policy,
                rng,
            )

        reps, large_reps = cfg.decision_reps, max(cfg.decision_reps // 4, 1)
        before = node.stats.decisions, big_node.stats.decisions
        t = interleaved(
            {
                'node': (on_image, reps),
                'node_large': (on_large, large_reps),
                'batched': (lambda i: batched(small, cal, i), reps),
                'batched_large': (lambda i: batched(large, cal_large, i), large_reps),
                'engine': (
                    lambda i: decide(
                        model, posterior, images[i % len(images)], t_probe, params, rng, cal
                    ),
                    reps,
                ),
            },
            ROUNDS,
            cfg.decision_warmup,
        )
        for n, was, want in (
            (node, before[0], reps + cfg.decision_warmup),
            (big_node, before[1], large_reps + cfg.decision_warmup),
        ):
            if n.stats.decisions - was != want:
                raise BenchError(
                    f'the node decided {n.stats.decisions - was} of {want} images; '
                    f'rejected: {n.rejections.snapshot()}'
                )
        node_small, node_large, engine = t['node'], t['node_large'], t['engine']
        floor, floor_large = t['batched'], t['batched_large']
        naive_t = time_calls(naive, cfg.naive_reps, NAIVE_WARMUP)
        naive_head = time_calls(lambda i: naive(i, True), cfg.naive_reps, NAIVE_WARMUP)
        diff = _max_abs_diff(model, posterior, z, images, depths, t_probe, cal)
    return {
        'p50_ms': node_small.p50,
        'p99_ms': node_small.p99,
        'naive_p99_ms': naive_t.p99,
        'naive_p50_ms': naive_t.p50,
        'naive_head_p99_ms': naive_head.p99,
        'cpu_p50_ms': node_small.cpu(50),
        'cpu_p99_ms': node_small.cpu(99),
        'naive_cpu_p99_ms': naive_t.cpu(99),
        'engine_p50_ms': engine.p50,
        'engine_p99_ms': engine.p99,
        'speedup_p99': naive_t.p99 / node_small.p99,
        'batched_p50_ms': floor.p50,
        'batched_p99_ms': floor.p99,
        'batched_large_p99_ms': floor_large.p99,
        'batched_ratio_p99': node_small.p99 / floor.p99,
        'large_ratio_p99': node_large.p99 / node_small.p99,
        'batched_cpu_ratio_p99': node_small.cpu(99) / floor.cpu(99),
        'large_cpu_ratio_p99': node_large.cpu(99) / node_small.cpu(99),
        'large_p50_ms': node_large.p50,
        'large_p99_ms': node_large.p99,
        'image_width': float(small[0].width),
        'image_height': float(small[0].height),
        'large_image_width': float(large[0].width),
        'large_image_height': float(large[0].height),
        'candidates': float(cfg.num_candidates),
        'reps': float(node_small.n),
        'naive_reps': float(naive_t.n),
        'threads': float(threads),
        'naive_max_abs_diff_g': diff,
        'mm_per_px': cal.mm_per_px,
        'large_mm_per_px': cal_large.mm_per_px,
        'volume': float(model.config.uses_volume),
    }


def _max_abs_diff(
    model: GraspModel,
    posterior: TrendPosterior,
    z: FloatArray,
    images: list[ImageArray],
    depths: FloatArray,
    t_s: float,
    cal: CellCalibration,
) -> float:
    """Largest difference, g, between the naive paths and the batched passes they replace."""
    worst = 0.0
    for image in images[:3]:
        feat = model.features(image[None], cal)
        pairs = (
            (
                posterior.predict(model, feat[0], depths, t_s),
                head_per_candidate(model, posterior, image, depths, t_s, cal),
            ),
            (
                model.predict(feat, z[None], depths),
                predict_per_candidate(model, image, z, depths, cal),
            ),
        )
        for (mu, sigma), (mu_n, sigma_n) in pairs:
            worst = max(
                worst,
                float(np.abs(np.ravel(mu) - mu_n).max()),
                float(np.abs(np.ravel(sigma) - sigma_n).max()),
            )
    return worst
