"""Prequential metrics of a Gaussian weight prediction, and summaries across splits.

For labels y_i and predictions N(mu_i, sigma_i^2), i = 1..n:

- MAE (g): (1/n) sum |y_i - mu_i|
- Gaussian NLL (nats/grasp): (1/n) sum [(y_i - mu_i)^2 / (2 sigma_i^2) + log(2 pi sigma_i^2) / 2]
- coverage at level p: (1/n) sum 1[|y_i - mu_i| <= q sigma_i], q = Phi^-1((1 + p) / 2)
  (q = 1.6449 for the 90% central interval).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

COVERAGE_LEVEL = 0.9
"""Level of the central prediction interval whose coverage is reported."""


def _check(y: FloatArray, mu: FloatArray, sigma: FloatArray | None = None) -> None:
    if y.shape != mu.shape or (sigma is not None and sigma.shape != y.shape):
        raise ValueError(
            f'metric inputs differ in shape: y {y.shape}, mu {mu.shape}, '
            f'sigma {None if sigma is None else sigma.shape}'
        )
    if y.size == 0:
        raise ValueError('metric of an empty set of predictions')
    if sigma is not None and not np.all(sigma > 0):
        raise ValueError('sigma must be positive')


def mae(y: FloatArray, mu: FloatArray) -> float:
    """Mean absolute error (1/n) sum |y_i - mu_i|."""
    _check(y, mu)
    return float(np.mean(np.abs(y - mu)))


def gaussian_nll(y: FloatArray, mu: FloatArray, sigma: FloatArray) -> float:
    """Mean Gaussian NLL (1/n) sum [(y - mu)^2 / (2 sigma^2) + log(2 pi sigma^2) / 2]."""
    _check(y, mu, sigma)
    r = (y - mu) / sigma
    return float(np.mean(0.5 * r * r + np.log(sigma) + 0.5 * math.log(2.0 * math.pi)))


def interval_halfwidth(level: float = COVERAGE_LEVEL) -> float:
    """Half-width q = Phi^-1((1 + level) / 2) of the central interval mu +- q sigma."""
    if not 0.0 < level < 1.0:
        raise ValueError(f'coverage level must be in (0, 1), got {level}')
    return NormalDist().inv_cdf(0.5 * (1.0 + level))


def coverage(
    y: FloatArray, mu: FloatArray, sigma: FloatArray, level: float = COVERAGE_LEVEL
) -> float:
    """Fraction of labels inside the central interval: (1/n) sum 1[|y - mu| <= q sigma]."""
    _check(y, mu, sigma)
    return float(np.mean(np.abs(y - mu) <= interval_halfwidth(level) * sigma))


@dataclass(frozen=True)
class Scores:
    """The three prequential scores of one method on one set of predictions."""

    mae_g: float
    """Mean absolute error, grams."""
    nll: float
    """Mean Gaussian negative log-likelihood, nats per grasp."""
    coverage90: float
    """Fraction of labels inside the predicted 90% central interval."""

    @staticmethod
    def of(y: FloatArray, mu: FloatArray, sigma: FloatArray) -> Scores:
        """Scores of predictions N(mu, sigma^2) for labels y."""
        return Scores(mae(y, mu), gaussian_nll(y, mu, sigma), coverage(y, mu, sigma))

    def as_dict(self) -> dict[str, float]:
        """``{mae_g, nll, coverage90}`` as plain floats."""
        return {'mae_g': self.mae_g, 'nll': self.nll, 'coverage90': self.coverage90}


def mean_std(values: list[float]) -> tuple[float, float]:
    """Mean and population standard deviation (0 for a single value) of a list."""
    if not values:
        raise ValueError('mean of an empty list')
    a = np.asarray(values, dtype=np.float64)
    return float(a.mean()), float(a.std())


def linear_r2(x: FloatArray, y: FloatArray) -> FloatArray:
    """R^2 of the least-squares affine map y ~ x W + b, one value per column of y.

    R^2_j = 1 - sum_i (y_ij - yhat_ij)^2 / sum_i (y_ij - mean_j)^2; x (n, d), y (n, L).
    """
    w = fit_affine(x, y)
    return r2_of(apply_affine(w, x), y)


def fit_affine(x: FloatArray, y: FloatArray) -> FloatArray:
    """Least-squares [W; b] ((d + 1), L) of y ~ x W + b."""
    if x.ndim != 2 or y.ndim != 2 or len(x) != len(y):
        raise ValueError(f'affine fit needs x (n, d) and y (n, L), got {x.shape}, {y.shape}')
    design = np.hstack([x, np.ones((len(x), 1))])
    w, *_ = np.linalg.lstsq(design, y, rcond=None)
    return np.asarray(w, dtype=np.float64)


def apply_affine(w: FloatArray, x: FloatArray) -> FloatArray:
    """Affine image x W + b for [W; b] from `fit_affine`."""
    return np.asarray(x @ w[:-1] + w[-1], dtype=np.float64)


def r2_of(pred: FloatArray, y: FloatArray) -> FloatArray:
    """Per-column R^2 = 1 - SS_res / SS_tot (negative out of sample is possible; nan: y const)."""
    ss_res = np.sum((y - pred) ** 2, axis=0)
    ss_tot = np.sum((y - y.mean(axis=0)) ** 2, axis=0)
    with np.errstate(divide='ignore', invalid='ignore'):
        return np.asarray(np.where(ss_tot > 0, 1.0 - ss_res / ss_tot, np.nan), dtype=np.float64)
