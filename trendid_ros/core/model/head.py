"""Head G: [f; z] -> the weight distribution N(mu(a), sigma(a)^2) at any insertion depth a.

An MLP maps [f; z] to 2 n values (u_k, s_k) at n depth knots a_0 < ... < a_{n-1} spread
evenly over [depth_min_mm, depth_max_mm]:

    mu_k    = sum_{j <= k} softplus(u_j)                       >= 0, non-decreasing in k
    sigma_k = c (sigma_min + (sigma_max - sigma_min) sigmoid(s_k))   in c (sigma_min, sigma_max)

(c = sigma_scale, the calibration set at training)

and mu(a), sigma(a) interpolate linearly between knots (a clamped to the knot range), so
mu is non-decreasing in a and sigma stays within its bounds. All in weight units
(grams / weight_scale_g). One pass gives every candidate depth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch
import torch.nn.functional as nnf
from torch import nn

from trendid_ros.core.model.config import ModelConfig
from trendid_ros.core.session import FloatArray

INIT_SIGMA = 0.3
"""Initial sigma in weight units (bias of the s outputs)."""


class WeightHead(nn.Module):
    """G: (B, in_dim) inputs -> knot curves (mu_k, sigma_k), each (B, knots)."""

    def __init__(self, cfg: ModelConfig, in_dim: int) -> None:
        super().__init__()
        self.cfg = cfg
        self.mlp = nn.Sequential(
            nn.Linear(in_dim, cfg.hidden),
            nn.SiLU(),
            nn.Linear(cfg.hidden, cfg.hidden),
            nn.SiLU(),
            nn.Linear(cfg.hidden, 2 * cfg.knots),
        )
        last = self.mlp[-1]
        assert isinstance(last, nn.Linear)
        with torch.no_grad():
            last.weight.mul_(0.1)
            step = 2.0 / cfg.knots
            frac = (INIT_SIGMA - cfg.sigma_min) / (cfg.sigma_max - cfg.sigma_min)
            last.bias[: cfg.knots] = math.log(math.expm1(step))
            last.bias[cfg.knots :] = math.log(frac / (1.0 - frac))
        self.register_buffer(
            'knot_mm', torch.linspace(cfg.depth_min_mm, cfg.depth_max_mm, cfg.knots)
        )

    def knots(self, inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(mu_k, sigma_k), each (B, knots), from inputs (B, in_dim) (module formulas)."""
        u, s = self.mlp(inputs).split(self.cfg.knots, dim=-1)
        mu = torch.cumsum(nnf.softplus(u), dim=-1)
        cfg = self.cfg
        sigma = cfg.sigma_scale * (
            cfg.sigma_min + (cfg.sigma_max - cfg.sigma_min) * torch.sigmoid(s)
        )
        return mu, sigma

    def forward(
        self, inputs: torch.Tensor, depths_mm: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """mu(a), sigma(a), each (B, K), for depths (K,) or (B, K), weight units."""
        w = interp_weights(depths_mm.detach().double().numpy(), self.cfg)
        return self.at(inputs, torch.from_numpy(w).to(inputs.dtype))

    def at(self, inputs: torch.Tensor, weights: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """mu, sigma (B, K) with precomputed interpolation weights (K, n) or (B, K, n)."""
        mu_k, sigma_k = self.knots(inputs)
        if weights.ndim == 2:
            return mu_k @ weights.T, sigma_k @ weights.T
        return (
            (weights @ mu_k[:, :, None])[..., 0],
            (weights @ sigma_k[:, :, None])[..., 0],
        )


def interp_weights(depths_mm: npt.ArrayLike, cfg: ModelConfig) -> FloatArray:
    """Interpolation weights (..., K, n) of the n knots at depths (..., K).

    w_k = max(0, 1 - |p(a) - k|), p(a) = (n - 1) (a - depth_min) / (depth_max - depth_min),
    a clamped to the knot range.
    """
    n = cfg.knots
    a = np.clip(np.asarray(depths_mm, dtype=np.float64), cfg.depth_min_mm, cfg.depth_max_mm)
    pos = (a - cfg.depth_min_mm) * ((n - 1) / (cfg.depth_max_mm - cfg.depth_min_mm))
    out: FloatArray = np.maximum(1.0 - np.abs(pos[..., None] - np.arange(n)), 0.0)
    return out


def _sigmoid(x: FloatArray) -> FloatArray:
    out: FloatArray = 1.0 / (1.0 + np.exp(-np.maximum(x, -700.0)))
    return out


@dataclass(frozen=True)
class HeadArrays:
    """G in float64 numpy with its Jacobian in z: the fast path of Trend estimation.

    Same function as `WeightHead` (a test holds them equal); Jacobians by hand:
    d mu / d u_j = sigmoid(u_j) sum_{k >= j} w_k and d sigma / d s_j = c (sigma_max -
    sigma_min) sigmoid'(s_j) w_j for interpolation weights w, then back through the MLP
    (silu'(x) = sigmoid(x) (1 + x (1 - sigmoid(x)))).
    """

    layers: tuple[tuple[FloatArray, FloatArray], ...]
    """(weight (out, in), bias (out,)) of the three linear layers."""
    knots: int
    """Number of knots n."""
    sigma_min: float
    """Lower bound of sigma, c sigma_min."""
    sigma_span: float
    """c (sigma_max - sigma_min)."""

    @staticmethod
    def of(head: WeightHead) -> HeadArrays:
        """Read-only float64 copies of a head's weights."""
        layers = []
        for m in head.mlp:
            if isinstance(m, nn.Linear):
                w = m.weight.detach().double().numpy().copy()
                b = m.bias.detach().double().numpy().copy()
                w.setflags(write=False)
                b.setflags(write=False)
                layers.append((w, b))
        cfg = head.cfg
        c = cfg.sigma_scale
        return HeadArrays(
            tuple(layers), cfg.knots, c * cfg.sigma_min, c * (cfg.sigma_max - cfg.sigma_min)
        )

    def _hidden(
        self, inputs: FloatArray
    ) -> tuple[list[tuple[FloatArray, FloatArray]], FloatArray]:
        """Pre-activations with their sigmoids per hidden layer, and the output."""
        pre, h = [], inputs
        for w, b in self.layers[:-1]:
            x = h @ w.T + b
            sx = _sigmoid(x)
            pre.append((x, sx))
            h = x * sx
        w, b = self.layers[-1]
        return pre, h @ w.T + b

    def curves(self, inputs: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Knot curves (mu_k, sigma_k), each (B, n), of inputs (B, in_dim)."""
        _, out = self._hidden(inputs)
        u, s = out[:, : self.knots], out[:, self.knots :]
        mu_k: FloatArray = np.cumsum(np.logaddexp(0.0, u), axis=1)
        return mu_k, self.sigma_min + self.sigma_span * _sigmoid(s)

    def with_jacobian(
        self, inputs: FloatArray, weights: FloatArray, d: int
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """mu, sigma (B,) at one depth per row (weights (B, n)) and their z-Jacobians (B, d).

        z is the last d inputs.
        """
        pre, out = self._hidden(inputs)
        n = self.knots
        u, s = out[:, :n], out[:, n:]
        mu = (np.cumsum(np.logaddexp(0.0, u), axis=1) * weights).sum(1)
        sg = _sigmoid(s)
        sigma = ((self.sigma_min + self.sigma_span * sg) * weights).sum(1)
        tail = np.cumsum(weights[:, ::-1], axis=1)[:, ::-1]
        g_out = np.zeros((2, len(inputs), 2 * n))
        g_out[0, :, :n] = _sigmoid(u) * tail
        g_out[1, :, n:] = self.sigma_span * sg * (1.0 - sg) * weights
        g = g_out @ self.layers[-1][0]
        for k in range(len(pre) - 1, -1, -1):
            x, sx = pre[k]
            g = g * (sx * (1.0 + x * (1.0 - sx)))
            w = self.layers[k][0]
            g = g @ (w if k else w[:, w.shape[1] - d :])
        return mu, sigma, g[0], g[1]
