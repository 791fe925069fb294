"""Depth choice from the predicted weight distribution N(mu_k, sigma_k^2) at K candidate depths.

``max_in_tolerance``: the candidate most likely to land within tolerance of the target,

    k* = argmax_k P_k,  P_k = P(|w - target| <= tol) = Phi(b_k) - Phi(a_k),
    a_k = (target - tol - mu_k) / sigma_k,  b_k = (target + tol - mu_k) / sigma_k

(computed from the tail on the far side, so P_k stays exact far from the target); ties,
such as every P_k underflowing to 0, go to the smallest |mu_k - target| / sigma_k, then to the
first candidate. ``explore``: a uniformly random candidate, for collecting training data.

``average_quantity`` (the average-quantity system, :mod:`trendid_ros.core.average_quantity`):
the candidate of least expected weight (least give-away) that meets a :class:`QuantityAim`.
For a grasp that ends a pack (no top-up can follow)

    k* = argmin_k mu_k  s.t.  mu_k >= need,  P(w_k < floor) = Q((mu_k - floor) / sigma_k) <= bound

(``need``: the running-mean controller's aim for this grasp, ``floor``: Qn - T1 less what the
pack already holds). None feasible: the candidate of largest (mu_k - floor) / sigma_k (the
least likely to fall short; without a floor the largest mu_k), ties to the first.

A grasp that a top-up may follow (the grasp weighs below ``topup_below``: the pack is under
the top-up threshold) is chosen by what the pack will weigh, the grasp and its top-up together:

    E_k = mu_k + p_k T_k,  p_k = P(w_k < topup_below) = Q((mu_k - topup_below) / sigma_k)
    k* = argmin_k E_k  s.t.  E_k >= need,  p_k <= topup_probability

with T_k the expected weight of the top-up given w_k < topup_below: the candidate the rule
above picks for a top-up of need - w (floor ``topup_floor`` - w) among this image's
candidates (the next image's are not known yet; their spread is alike), averaged over
`TOPUP_POINTS` quantiles of w_k below ``topup_below``. Aiming a little under Qn with a small
top-up to rescue the light packs gives away less than aiming well above Qn; where the lightest
top-up is heavy, E_k makes the first grasp aim higher instead. ``topup_probability`` bounds
the grasps a pack. None feasible: of those with E_k >= need the least p_k, else the largest
E_k. The tail is the top-up's to guard (its own floor). N(mu_k, sigma_k^2) is the node's
predictive distribution: the Trend posterior is already marginalised in it
(`TrendPosterior.predict`: sigma points of the state's covariance, moments matched), so the
tail includes the Trend's own uncertainty.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np
import numpy.typing as npt

from trendid_ros.core.session import FloatArray

POLICIES = ('max_in_tolerance', 'explore', 'average_quantity')
"""Known policy names."""

TOPUP_POINTS = 16
"""Quantiles of a grasp's weight below the top-up threshold that its top-up is averaged over."""

_SQRT2 = math.sqrt(2.0)
_ERFC = np.frompyfunc(math.erfc, 1, 1)
_NORMAL = NormalDist()
_PPF = np.frompyfunc(_NORMAL.inv_cdf, 1, 1)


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
    topup_below_g: float = -math.inf
    """A top-up follows when this grasp weighs less than this, grams (-inf: none can)."""
    topup_floor_g: float = -math.inf
    """The top-up's floor before this grasp's weight is taken off, grams (-inf: a further
    top-up could follow it)."""
    topup_probability: float = 1.0
    """The largest accepted P(w < topup_below_g)."""


def shortfall_probability(mu: npt.ArrayLike, sigma: npt.ArrayLike, floor_g: float) -> FloatArray:
    """P(w < floor) for w ~ N(mu, sigma^2), elementwise (0 for floor -inf)."""
    m = np.asarray(mu, dtype=np.float64)
    s = np.asarray(sigma, dtype=np.float64)
    if floor_g == -math.inf:
        return np.zeros_like(m)
    return _upper_tail((m - floor_g) / s)


def _final_pick(
    mu: FloatArray, sigma: FloatArray, need: FloatArray, floor: FloatArray, bound: float
) -> npt.NDArray[np.intp]:
    """The rule for a grasp that ends a pack (module docstring), for every (need, floor).

    ``need``, ``floor``: (...) arrays; returns (...) candidate indices.
    """
    z = _NORMAL.inv_cdf(1.0 - bound)  # Q((mu - floor) / sigma) <= bound
    n, f = need[..., None], floor[..., None]
    ok = (mu >= n) & (mu - z * sigma >= f)
    light = np.argmin(np.where(ok, mu, np.inf), axis=-1)
    safety = np.where(np.isneginf(f), mu, (mu - f) / sigma)
    out: npt.NDArray[np.intp] = np.where(ok.any(axis=-1), light, np.argmax(safety, axis=-1))
    return out


def expected_with_topup(mu: FloatArray, sigma: FloatArray, aim: QuantityAim) -> FloatArray:
    """(E_k, p_k) of the module docstring: (2, K), the grasp with its top-up and P(top-up)."""
    p = _upper_tail((mu - aim.topup_below_g) / sigma)
    u = (np.arange(TOPUP_POINTS) + 0.5) / TOPUP_POINTS
    q = np.clip(p[:, None] * u[None, :], 1e-12, 1.0 - 1e-12)
    w = mu[:, None] + sigma[:, None] * np.asarray(_PPF(q), dtype=np.float64)  # (K, G)
    k = _final_pick(mu, sigma, aim.need_g - w, aim.topup_floor_g - w, aim.tail_bound)
    out: FloatArray = np.stack([mu + p * mu[k].mean(axis=1), p])
    return out


def choose_average_quantity(mu: FloatArray, sigma: FloatArray, aim: QuantityAim) -> int:
    """The average-quantity choice (module docstring) for checked (K,) arrays."""
    if aim.topup_below_g == -math.inf:
        need, floor = np.array(aim.need_g), np.array(aim.floor_g)
        return int(_final_pick(mu, sigma, need, floor, aim.tail_bound))
    e, p = expected_with_topup(mu, sigma, aim)
    enough = e >= aim.need_g
    ok = enough & (p <= aim.topup_probability)
    if ok.any():
        return int(np.lexsort((p, np.where(ok, e, np.inf)))[0])
    if enough.any():
        return int(np.argmin(np.where(enough, p, np.inf)))
    return int(np.argmax(e))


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
        for bound in (aim.floor_g, aim.topup_below_g, aim.topup_floor_g):
            if math.isnan(bound) or bound == math.inf:
                raise PolicyError(f'floors and thresholds must be finite or -inf, got {aim}')
        if not 0 < aim.topup_probability <= 1:
            raise PolicyError(f'the top-up probability must be in (0, 1], got {aim}')
        return choose_average_quantity(m, s, aim)
    if not (math.isfinite(target_g) and math.isfinite(tol_g) and tol_g > 0):
        raise PolicyError(f'need a finite target and a tolerance > 0, got {target_g}, {tol_g}')
    p = in_tolerance_probability(m, s, target_g, tol_g)
    closeness = np.abs(m - target_g) / s
    return int(np.lexsort((np.arange(len(a)), closeness, -p))[0])
