"""Depth choice from the predicted weight distribution N(mu_k, sigma_k^2) at K candidate depths.

``max_in_tolerance``: the candidate most likely to land within tolerance of the target,

    k* = argmax_k P_k,  P_k = P(|w - target| <= tol) = Phi(b_k) - Phi(a_k),
    a_k = (target - tol - mu_k) / sigma_k,  b_k = (target + tol - mu_k) / sigma_k

(computed from the tail on the far side, so P_k stays exact far from the target); ties,
such as every P_k underflowing to 0, go to the smallest |mu_k - target| / sigma_k, then to the
first candidate. ``explore``: a uniformly random candidate, for collecting training data.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from trendid_ros.core.session import FloatArray

POLICIES = ('max_in_tolerance', 'explore')
"""Known policy names."""

_SQRT2 = math.sqrt(2.0)
_ERFC = np.frompyfunc(math.erfc, 1, 1)


class PolicyError(ValueError):
    """Bad inputs to a depth choice: unknown policy, mismatched or non-finite arrays."""


def _upper_tail(x: FloatArray) -> FloatArray:
    """Q(x) = 1 - Phi(x) = erfc(x / sqrt 2) / 2, exact in the far tail."""
    out: FloatArray = 0.5 * np.asarray(_ERFC(x / _SQRT2), dtype=np.float64)
    return out


def in_tolerance_probability(
    mu: npt.ArrayLike, sigma: npt.ArrayLike, target_g: float, tol_g: float
) -> FloatArray:
    """P(|w - target| <= tol) for w ~ N(mu, sigma^2), elementwise (module formula)."""
    m = np.asarray(mu, dtype=np.float64)
    s = np.asarray(sigma, dtype=np.float64)
    a = (target_g - tol_g - m) / s
    b = (target_g + tol_g - m) / s
    # a > 0: both bounds above the mean, P = Q(a) - Q(b); else P = Q(-b) - Q(-a).
    out: FloatArray = np.where(
        a > 0, _upper_tail(a) - _upper_tail(b), _upper_tail(-b) - _upper_tail(-a)
    )
    return np.maximum(out, 0.0)


def choose_depth(
    depths_mm: npt.ArrayLike,
    mu: npt.ArrayLike,
    sigma: npt.ArrayLike,
    target_g: float,
    tol_g: float,
    policy: str = 'max_in_tolerance',
    rng: np.random.Generator | None = None,
) -> int:
    """Index of the chosen candidate depth (module docstring); PolicyError on bad input."""
    a = np.asarray(depths_mm, dtype=np.float64)
    m = np.asarray(mu, dtype=np.float64)
    s = np.asarray(sigma, dtype=np.float64)
    if a.ndim != 1 or len(a) < 1 or m.shape != a.shape or s.shape != a.shape:
        raise PolicyError(
            f'depths, mu and sigma must be (K,) with K >= 1: got {a.shape}, {m.shape}, {s.shape}'
        )
    if policy not in POLICIES:
        raise PolicyError(f'unknown policy {policy!r}; known: {", ".join(POLICIES)}')
    if policy == 'explore':
        return int((rng or np.random.default_rng()).integers(len(a)))
    if not (np.isfinite(a).all() and np.isfinite(m).all() and np.isfinite(s).all()):
        raise PolicyError('depths, mu and sigma must be finite')
    if not np.all(s > 0):
        raise PolicyError('sigma must be positive')
    if not (math.isfinite(target_g) and math.isfinite(tol_g) and tol_g > 0):
        raise PolicyError(f'need a finite target and a tolerance > 0, got {target_g}, {tol_g}')
    p = in_tolerance_probability(m, s, target_g, tol_g)
    closeness = np.abs(m - target_g) / s
    return int(np.lexsort((np.arange(len(a)), closeness, -p))[0])
