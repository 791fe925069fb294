"""Head G: [f; z] -> the weight distribution N(mu(a), sigma(a)^2) at any insertion depth a.

An MLP maps [f; z] to 2 n values (u_k, s_k) at n depth knots a_0 < ... < a_{n-1} spread
evenly over [depth_min_mm, depth_max_mm]:

    mu_k    = sum_{j <= k} softplus(u_j)                       >= 0, non-decreasing in k
    sigma_k = c (sigma_min + (sigma_max - sigma_min) sigmoid(s_k))   in c (sigma_min, sigma_max)

(c = sigma_scale, the calibration set at training)

and mu(a), sigma(a) interpolate linearly between knots (a clamped to the knot range), so
mu is non-decreasing in a and sigma stays within its bounds. All in weight units
(grams / weight_scale_g). One pass gives every candidate depth.

The law head (inputs ``law``, `ModelConfig.uses_law`): the MLP gives 2 n + 2 values
(u_k, s_k, g~, c~) and

    h_k     = c (1 - exp(-v_k / c)),   v_k = cummax_j<=k (m_k + s_k' x_k)      (volume units)
    mu_k    = g sum_{j <= k} (h_j - h_{j-1}) (1 + b tanh(u_j)),   h_{-1} = 0
    g       = softplus(g~),   c = softplus(c~) + C_MIN
    sigma_k = c_s (sigma_min + LAW_REL_MAX sigmoid(s_k) mu_k)         (c_s = sigma_scale)

with x_k the (normalised) V(a_k) / s_V entries of the input, m, s' their normalisation
(buffers ``vol_mean``, ``vol_std``: 0 and 1 on raw features, the feature mean and std once
`WeightHead.normalise` folds them in), b = ``law_residual``. So mu_k is the volume law
g c (1 - exp(-V / C)) (gain g in weight units per volume unit, capacity c in volume units,
both functions of [f; z], so the Trend moves them) with each increment of the law scaled
within (1 -+ b): mu >= 0, non-decreasing in depth, within (1 -+ b) of the law's value; b = 0
is the bare law. The cummax makes v non-decreasing even where rounding is not (V(a) is).
sigma is a floor plus a share of the mean (as a scale's noise is): a Trend estimate cannot
explain heavy grasps by a low mean with a wide sigma, which a free sigma(z) allows (seen
on a held-out session: z ran to where mu was a tenth of the weights and sigma 4 g);
``sigma_max`` is unused by this head.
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
INIT_GAIN = 1.5
"""Initial gain g of the law head, weight units per volume unit (s_V is the mean V at the
deepest knot, the weight unit the mean weight)."""
INIT_CAPACITY = 1.0
"""Initial capacity c of the law head, volume units."""
C_MIN = 1e-3
"""Smallest capacity c of the law head, volume units (keeps v / c finite)."""
LAW_REL_MAX = 0.5
"""Largest share of the mean in the law head's sigma (module docstring)."""


def _inv_softplus(x: float) -> float:
    return math.log(math.expm1(x))


class WeightHead(nn.Module):
    """G: (B, in_dim) inputs -> knot curves (mu_k, sigma_k), each (B, knots)."""

    vol_mean: torch.Tensor
    """(n,) law head: m of the volume read-out v = m + s' x (module docstring)."""
    vol_std: torch.Tensor
    """(n,) law head: s' of the volume read-out."""

    def __init__(self, cfg: ModelConfig, in_dim: int) -> None:
        super().__init__()
        self.cfg = cfg
        self.law = cfg.uses_law
        """Whether this is the law head (module docstring)."""
        n = cfg.knots
        self.mlp = nn.Sequential(
            nn.Linear(in_dim, cfg.hidden),
            nn.SiLU(),
            nn.Linear(cfg.hidden, cfg.hidden),
            nn.SiLU(),
            nn.Linear(cfg.hidden, 2 * n + (2 if self.law else 0)),
        )
        last = self.mlp[-1]
        assert isinstance(last, nn.Linear)
        with torch.no_grad():
            last.weight.mul_(0.1)
            frac = (INIT_SIGMA - cfg.sigma_min) / (cfg.sigma_max - cfg.sigma_min)
            last.bias[:n] = 0.0 if self.law else _inv_softplus(2.0 / n)
            if self.law:  # sigma ~ 10% of the mean at first
                frac = 0.1 / LAW_REL_MAX
            last.bias[n : 2 * n] = math.log(frac / (1.0 - frac))
            if self.law:
                last.bias[2 * n] = _inv_softplus(INIT_GAIN)
                last.bias[2 * n + 1] = _inv_softplus(INIT_CAPACITY - C_MIN)
        self.register_buffer('knot_mm', torch.linspace(cfg.depth_min_mm, cfg.depth_max_mm, n))
        self.vol_start = cfg.feature_size - 2 * n if self.law else 0
        """Index of V(a_0) / s_V in the input (law head)."""
        if self.law:
            self.register_buffer('vol_mean', torch.zeros(n))
            self.register_buffer('vol_std', torch.ones(n))

    def normalise(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Take inputs (raw - mean) / std (mean, std (Df,)) where it took raw ones.

        Only the law head's volume read-out (``vol_mean``, ``vol_std``) changes; the MLP's
        first layer is the caller's (`training`). A no-op for the other heads.
        """
        if not self.law:
            return
        sl = slice(self.vol_start, self.vol_start + self.cfg.knots)
        with torch.no_grad():
            m, s = self.vol_mean.clone(), self.vol_std.clone()
            self.vol_mean.copy_(m + s * mean[sl].to(m.dtype))
            self.vol_std.copy_(s * std[sl].to(s.dtype))

    def law_volumes(self, inputs: torch.Tensor) -> torch.Tensor:
        """(B, n) raw knot volumes v_k of the law head (module docstring)."""
        x = inputs[:, self.vol_start : self.vol_start + self.cfg.knots]
        return torch.cummax(self.vol_mean + self.vol_std * x, dim=-1).values

    def knots(self, inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(mu_k, sigma_k), each (B, knots), from inputs (B, in_dim) (module formulas)."""
        cfg, n = self.cfg, self.cfg.knots
        out = self.mlp(inputs)
        u, s = out[:, :n], out[:, n : 2 * n]
        if self.law:
            g = nnf.softplus(out[:, 2 * n : 2 * n + 1])
            cap = out
            d = cfg.trend_dim
            if not cfg.law_capacity_trend and d > 0:  # c of [f; 0]: z does not move it
                zero = torch.zeros_like(inputs[:, -d:])
                cap = self.mlp(torch.cat([inputs[:, :-d], zero], dim=1))
            c = nnf.softplus(cap[:, 2 * n + 1 : 2 * n + 2]) + C_MIN
            h = c * -torch.expm1(-self.law_volumes(inputs) / c)
            dh = torch.diff(h, dim=-1, prepend=torch.zeros_like(h[:, :1]))
            mu = g * torch.cumsum(dh * (1.0 + cfg.law_residual * torch.tanh(u)), dim=-1)
            share = LAW_REL_MAX * torch.sigmoid(s) * mu
            return mu, cfg.sigma_scale * (cfg.sigma_min + share)
        mu = torch.cumsum(nnf.softplus(u), dim=-1)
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
    (silu'(x) = sigmoid(x) (1 + x (1 - sigmoid(x)))). The law head (module docstring), with
    W_j = sum_{k >= j} w_k, t_j = 1 + b tanh(u_j), dh_j = h_j - h_{j-1}:

        mu = g sum_j dh_j t_j W_j,   d mu / d u_j = g dh_j b (1 - tanh^2 u_j) W_j,
        d mu / d g~ = sigmoid(g~) sum_j dh_j t_j W_j,
        d mu / d c~ = sigmoid(c~) g sum_j (dh/dc)_j t_j W_j,
        d h_k / d c = 1 - e_k - (v_k / c) e_k,   e_k = exp(-v_k / c).
    """

    layers: tuple[tuple[FloatArray, FloatArray], ...]
    """(weight (out, in), bias (out,)) of the three linear layers."""
    knots: int
    """Number of knots n."""
    sigma_min: float
    """Lower bound of sigma, c sigma_min."""
    sigma_span: float
    """c (sigma_max - sigma_min)."""
    law: tuple[int, float, FloatArray, FloatArray, float] | None = None
    """The law head's (vol_start, b, vol_mean, vol_std, c_s LAW_REL_MAX) (module docstring);
    None: the knot head."""
    capacity_zero_z: int = 0
    """Law head with ``law_capacity_trend`` off: the capacity is read from the MLP at [f; 0]
    with these last d inputs zeroed (its z-Jacobian is 0); 0: from the inputs themselves."""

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
        law = None
        if head.law:
            mean = head.vol_mean.detach().double().numpy().copy()
            std = head.vol_std.detach().double().numpy().copy()
            mean.setflags(write=False)
            std.setflags(write=False)
            law = (head.vol_start, cfg.law_residual, mean, std, c * LAW_REL_MAX)
        fixed = cfg.trend_dim if head.law and not cfg.law_capacity_trend else 0
        return HeadArrays(
            tuple(layers),
            cfg.knots,
            c * cfg.sigma_min,
            c * (cfg.sigma_max - cfg.sigma_min),
            law,
            fixed,
        )

    def _law(
        self, inputs: FloatArray, out: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """The law head's g, c (B, 1), v, h (B, n) and tanh(u) (B, n)."""
        assert self.law is not None
        start, _, mean, std, _ = self.law
        n = self.knots
        v = np.maximum.accumulate(mean + std * inputs[:, start : start + n], axis=1)
        g = np.logaddexp(0.0, out[:, 2 * n : 2 * n + 1])
        cap, d = out, self.capacity_zero_z
        if d > 0:  # c of [f; 0] (`capacity_zero_z`)
            zeroed = inputs.copy()
            zeroed[:, -d:] = 0.0
            cap = self._hidden(zeroed)[1]
        c = np.logaddexp(0.0, cap[:, 2 * n + 1 : 2 * n + 2]) + C_MIN
        h = -c * np.expm1(-v / c)
        return g, c, v, h, np.tanh(out[:, :n])

    def _law_jacobian(
        self, inputs: FloatArray, out: FloatArray, weights: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The law head's mu (B,), mu_k (B, n) and the output gradients (2, B, 2n+2).

        The gradients of sum_k weights_k mu_k and of sum_k weights_k sigmoid(s_k) mu_k
        (class docstring).
        """
        assert self.law is not None
        n, b = self.knots, self.law[1]
        g, c, v, h, th = self._law(inputs, out)
        e = np.exp(-v / c)
        dh = np.diff(h, axis=1, prepend=0.0)
        dhc = np.diff(1.0 - e - (v / c) * e, axis=1, prepend=0.0)
        t = 1.0 + b * th
        mu_k = g * np.cumsum(dh * t, axis=1)
        both = np.stack([weights, weights * _sigmoid(out[:, n : 2 * n])])
        tail = np.cumsum(both[:, :, ::-1], axis=2)[:, :, ::-1]
        tw = t * tail
        grad = np.zeros((2, *out.shape))
        grad[:, :, :n] = g * dh * b * (1.0 - th * th) * tail
        grad[:, :, 2 * n] = _sigmoid(out[:, 2 * n]) * (dh * tw).sum(2)
        if not self.capacity_zero_z:  # else c does not depend on z: no gradient through it
            grad[:, :, 2 * n + 1] = _sigmoid(out[:, 2 * n + 1]) * g[:, 0] * (dhc * tw).sum(2)
        return (mu_k * weights).sum(1), mu_k, grad

    def _mu_knots(self, inputs: FloatArray, out: FloatArray) -> FloatArray:
        """(B, n) mu_k of the MLP outputs (module formulas)."""
        if self.law is None:
            mu_k: FloatArray = np.cumsum(np.logaddexp(0.0, out[:, : self.knots]), axis=1)
            return mu_k
        g, _, _, h, th = self._law(inputs, out)
        dh = np.diff(h, axis=1, prepend=0.0)
        law_k: FloatArray = g * np.cumsum(dh * (1.0 + self.law[1] * th), axis=1)
        return law_k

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
        s = out[:, self.knots : 2 * self.knots]
        mu_k = self._mu_knots(inputs, out)
        if self.law is not None:
            return mu_k, self.sigma_min + self.law[4] * _sigmoid(s) * mu_k
        return mu_k, self.sigma_min + self.sigma_span * _sigmoid(s)

    def with_jacobian(
        self, inputs: FloatArray, weights: FloatArray, d: int
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """mu, sigma (B,) at one depth per row (weights (B, n)) and their z-Jacobians (B, d).

        z is the last d inputs.
        """
        pre, out = self._hidden(inputs)
        n = self.knots
        u, s = out[:, :n], out[:, n : 2 * n]
        sg = _sigmoid(s)
        tail = np.cumsum(weights[:, ::-1], axis=1)[:, ::-1]
        if self.law is None:
            g_out = np.zeros((2, len(inputs), out.shape[1]))
            sigma = ((self.sigma_min + self.sigma_span * sg) * weights).sum(1)
            g_out[1, :, n : 2 * n] = self.sigma_span * sg * (1.0 - sg) * weights
            mu = (np.cumsum(np.logaddexp(0.0, u), axis=1) * weights).sum(1)
            g_out[0, :, :n] = _sigmoid(u) * tail
        else:  # sigma = sigma_min + r sum_k w_k sg_k mu_k: mu's Jacobian at weights w sg
            r = self.law[4]
            mu, mu_k, g_out = self._law_jacobian(inputs, out, weights)
            sigma = self.sigma_min + r * (sg * mu_k * weights).sum(1)
            g_out[1] *= r
            g_out[1, :, n : 2 * n] += r * sg * (1.0 - sg) * mu_k * weights
        g = g_out @ self.layers[-1][0]
        for k in range(len(pre) - 1, -1, -1):
            x, sx = pre[k]
            g = g * (sx * (1.0 + x * (1.0 - sx)))
            w = self.layers[k][0]
            g = g @ (w if k else w[:, w.shape[1] - d :])
        return mu, sigma, g[0], g[1]
