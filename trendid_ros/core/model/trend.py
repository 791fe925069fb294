"""The Trend state-space: constant-velocity dynamics of the Trend ID and its prior terms.

State Z_i = [z_i; zdot_i] (2d) at grasp i, time steps dt_i = max(tau_i - tau_{i-1}, min_dt) in
time units (tau = t_s / time_unit_s):

    Z_i = A(dt_i) Z_{i-1} + B eps_i,   A(dt) = [[I, dt I], [0, I]],   B = [0; I]

i.e. z_i = z_{i-1} + dt_i zdot_{i-1} and zdot_i = zdot_{i-1} + eps_i, rolled out in closed
form with two cumulative sums (no loop over grasps). Between grasps, the velocity noise is a
Wiener process of rate q = sigma_eps^2 / beta, so over a horizon tau the state's covariance
grows by

    Q(tau) = q [[tau^3 / 3 I, tau^2 / 2 I], [tau^2 / 2 I, tau I]].

Prior terms (config.TrendLossConfig): L_eps, L_v, L_p, sums over valid transitions.
"""

from __future__ import annotations

import torch

from trendid_ros.core.model.config import TrendLossConfig


def time_steps(tau: torch.Tensor, cfg: TrendLossConfig) -> torch.Tensor:
    """dt_i = max(tau_i - tau_{i-1}, min_dt), (..., N) times -> (..., N - 1) steps."""
    return (tau[..., 1:] - tau[..., :-1]).clamp_min(cfg.min_dt)


def rollout(
    state0: torch.Tensor, eps: torch.Tensor, dt: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """z, zdot (..., N, d) from Z_0 (..., 2d), eps (..., N - 1, d) and dt (..., N - 1)."""
    d = eps.shape[-1]
    z0, v0 = state0[..., :d], state0[..., d:]
    zero = torch.zeros_like(eps[..., :1, :])
    v = v0.unsqueeze(-2) + torch.cumsum(torch.cat([zero, eps], dim=-2), dim=-2)
    inc = dt.unsqueeze(-1) * v[..., :-1, :]
    z = z0.unsqueeze(-2) + torch.cumsum(torch.cat([zero, inc], dim=-2), dim=-2)
    return z, v


def safe_cos(a: torch.Tensor, b: torch.Tensor, c: float) -> torch.Tensor:
    """a.b / (sqrt(|a|^2 + c^2) sqrt(|b|^2 + c^2)) over the last axis (0 at zero velocity)."""
    na = torch.sqrt((a * a).sum(-1) + c * c)
    nb = torch.sqrt((b * b).sum(-1) + c * c)
    out: torch.Tensor = (a * b).sum(-1) / (na * nb)
    return out


def prior_terms(
    z: torch.Tensor,
    v: torch.Tensor,
    eps: torch.Tensor,
    dt: torch.Tensor,
    valid: torch.Tensor,
    cfg: TrendLossConfig,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(L_eps, L_v, L_p) summed over transitions whose mask ``valid`` (..., N - 1) is set."""
    w = valid.to(z.dtype)
    l_eps = (w * (eps * eps).sum(-1) / (cfg.sigma_eps**2 * dt)).sum()
    dz = z[..., 1:, :] - z[..., :-1, :]
    l_v = (w * (dz * dz).sum(-1) / (cfg.sigma_v**2 * dt)).sum()
    l_p = (w * (1.0 - safe_cos(v[..., 1:, :], v[..., :-1, :], cfg.cos_eps))).sum()
    return l_eps, l_v, l_p


def whitening(cfg: TrendLossConfig) -> tuple[float, float]:
    """Prior scales (s_v, s_e): zdot ~ s_v and eps_i ~ s_e sqrt(dt_i) under L_v and L_eps.

    s_v = sigma_v / sqrt(gamma), s_e = sigma_eps / sqrt(beta) (the sigma alone when its
    weight is 0).
    """
    s_v = cfg.sigma_v / cfg.gamma**0.5 if cfg.gamma > 0 else cfg.sigma_v
    s_e = cfg.sigma_eps / cfg.beta**0.5 if cfg.beta > 0 else cfg.sigma_eps
    return s_v, s_e


def transition(tau: float, d: int, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """A(tau) = [[I, tau I], [0, I]], (2d, 2d)."""
    a = torch.eye(2 * d, dtype=dtype)
    a[:d, d:] = tau * torch.eye(d, dtype=dtype)
    return a


def process_noise(
    tau: float, q: float, d: int, dtype: torch.dtype = torch.float64
) -> torch.Tensor:
    """Q(tau) = q [[tau^3/3 I, tau^2/2 I], [tau^2/2 I, tau I]], (2d, 2d)."""
    block = torch.tensor([[tau**3 / 3.0, tau**2 / 2.0], [tau**2 / 2.0, tau]], dtype=dtype)
    return q * torch.kron(block, torch.eye(d, dtype=dtype))
