"""Depth choice from the predicted weight distribution N(mu_k, sigma_k^2) at K candidate depths.

``max_in_tolerance``: the candidate most likely to land within tolerance of the target,

    k* = argmax_k P_k,  P_k = P(|w - target| <= tol) = Phi(b_k) - Phi(a_k),
    a_k = (target - tol - mu_k) / sigma_k,  b_k = (target + tol - mu_k) / sigma_k

(computed from the tail on the far side, so P_k stays exact far from the target); ties,
such as every P_k underflowing to 0, go to the smallest |mu_k - target| / sigma_k, then to the
first candidate. ``explore``: a uniformly random candidate, for collecting training data.

``average_quantity`` (the average-quantity system, :mod:`trendid_ros.core.average_quantity`):
the candidate of least expected weight (least give-away) among those that meet a
:class:`QuantityAim`,

    k* = argmin_k mu_k  s.t.  mu_k >= need,  P(w_k < floor) = Q((mu_k - floor) / sigma_k) <= bound

(``need``: the running-mean controller's aim for this grasp, ``floor``: Qn - T1 less what the
pack already holds; floor -inf: no tail constraint, a top-up is still allowed to rescue the
pack; :mod:`trendid_ros.core.packs` makes the aim). None feasible: the candidate of largest
(mu_k - floor) / sigma_k (the least likely to fall short; without a floor the largest mu_k),
ties to the first. N(mu_k, sigma_k^2) is the node's predictive distribution: the Trend
posterior is already marginalised in it (`TrendPosterior.predict`: sigma points of the
state's covariance, moments matched), so the tail includes the Trend's own uncertainty.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from trendid_ros.core.session import FloatArray

POLICIES = ('max_in_tolerance', 'explore', 'average_quantity')
"""Known policy names."""

_SQRT2 = math.sqrt(2.0)
_ERFC = np.frompyfunc(math.erfc, 1, 1)


class PolicyError(ValueError):
    """Bad inputs to a depth choice: unknown policy, mismatched or non-finite arrays."""


def _upper_tail(x: FloatArray) -> FloatArray:
    """Q(x) = 1 - Phi(x) = erfc(x / sqrt 2) / 2, exact in the far tail."""
    out: FloatArray = 0.5 * np.asarray(_ERFC(x / _SQRT2), dtype=np.float64)
    return out


@dataclass(frozen=True)
class QuantityAim:
    """What one grasp of the average-quantity policy must meet (module docstring)."""

    need_g: float
    """Smallest accepted predicted mean of this grasp's weight, grams."""
    floor_g: float = -math.inf
    """The weight this grasp may fall below with probability at most ``tail_bound``, grams
    (-inf: no tail constraint)."""
    tail_bound: float = 0.005
    """The bound on P(w < floor_g)."""


def shortfall_probability(mu: npt.ArrayLike, sigma: npt.ArrayLike, floor_g: float) -> FloatArray:
    """P(w < floor) for w ~ N(mu, sigma^2), elementwise (0 for floor -inf)."""
    m = np.asarray(mu, dtype=np.float64)
    s = np.asarray(sigma, dtype=np.float64)
    if floor_g == -math.inf:
        return np.zeros_like(m)
    return _upper_tail((m - floor_g) / s)


def choose_average_quantity(mu: FloatArray, sigma: FloatArray, aim: QuantityAim) -> int:
    """The average-quantity choice (module docstring) for checked (K,) arrays."""
    ok = (mu >= aim.need_g) & (shortfall_probability(mu, sigma, aim.floor_g) <= aim.tail_bound)
    if ok.any():
        return int(np.argmin(np.where(ok, mu, np.inf)))
    safety = mu if aim.floor_g == -math.inf else (mu - aim.floor_g) / sigma
    return int(np.argmax(safety))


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
    aim: QuantityAim | None = None,
) -> int:
    """Index of the chosen candidate depth (module docstring); PolicyError on bad input.

    ``aim``: what an ``average_quantity`` grasp must meet (required by that policy only).
    """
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
    if policy == 'average_quantity':
        if aim is None:
            raise PolicyError('the average_quantity policy needs a QuantityAim')
        if not (math.isfinite(aim.need_g) and 0 < aim.tail_bound < 1):
            raise PolicyError(f'need a finite aim and a tail bound in (0, 1), got {aim}')
        if math.isnan(aim.floor_g) or aim.floor_g == math.inf:
            raise PolicyError(f'the floor must be finite or -inf, got {aim.floor_g}')
        return choose_average_quantity(m, s, aim)
    if not (math.isfinite(target_g) and math.isfinite(tol_g) and tol_g > 0):
        raise PolicyError(f'need a finite target and a tolerance > 0, got {target_g}, {tol_g}')
    p = in_tolerance_probability(m, s, target_g, tol_g)
    closeness = np.abs(m - target_g) / s
    return int(np.lexsort((np.arange(len(a)), closeness, -p))[0])
