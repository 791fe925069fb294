"""The mixture prior of a new lot: the population plus every library lot, as Gaussians of Z_0.

Components c = 0 (population: N(m, S_0 / eta), the tracker's own cold-start prior) and
c = 1..C (library lot c: N(Z_start,c, k S_0), k = `LotConfig.component_scale`), with prior
weights pi_0 = `population_weight` and pi_c = (1 - pi_0) / C. Each grasp j of the new lot has
under component c the predictive N(w_j; mu_c,j, sigma_c,j^2), moment-matched over the 2d sigma
points of the component's z-covariance (as `TrendPosterior.predict`), so

    log p(c | w_1..n) = log pi_c + sum_j log N(w_j; mu_c,j, sigma_c,j^2) + const

and the MAP component becomes the tracker's prior. The same per-grasp likelihoods give the
detector its alternative hypothesis p_new(w) = sum_c p(c | lot so far) N(w; mu_c, sigma_c^2)
(`tracker`). One batched pass of G over C x 2d inputs per grasp (C ~ 100: well under a
millisecond).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from trendid_ros.core.lots.config import LotConfig
from trendid_ros.core.lots.library import LotRecord
from trendid_ros.core.model.estimation import LOG_2PI
from trendid_ros.core.model.grasp_model import GraspModel, readonly
from trendid_ros.core.model.head import interp_weights
from trendid_ros.core.session import FloatArray

POPULATION = 'population'
"""Name of the population component (`LotStep.component`)."""


@dataclass(frozen=True)
class Components:
    """The mixture's Gaussian components of Z_0 (row 0 is the population)."""

    names: tuple[str, ...]
    """'population', then the library's lot_ids."""
    means: FloatArray
    """(C + 1, 2d) means."""
    covs: FloatArray
    """(C + 1, 2d, 2d) covariances."""
    log_weights: FloatArray
    """(C + 1,) log prior weights (sum of weights 1)."""
    offsets: FloatArray
    """(C + 1, 2d, d) sigma-point offsets +- sqrt(d) columns of C_z^(1/2)."""
    batches: tuple[str, ...] = ()
    """The records' batch codes, '' for the population (aligned with ``names``)."""

    def announced(self, batch: str, weight: float) -> FloatArray:
        """(C + 1,) log prior weights of a lot announced with ``batch``.

        The components of that batch share ``weight``; the rest keep 1 - weight in their
        proportions. Unchanged when ``batch`` is '' or no component has it.
        """
        match = np.array([b == batch for b in self.batches]) if batch else np.zeros(0, bool)
        if not match.any() or weight <= 0:
            return self.log_weights
        w = np.exp(self.log_weights)
        out = np.where(match, weight / match.sum(), (1.0 - weight) * w / w[~match].sum())
        return readonly(np.log(out))

    def precision(self, c: int) -> FloatArray:
        """(2d, 2d) precision of component c."""
        return readonly(np.linalg.inv(self.covs[c]))

    @staticmethod
    def of(model: GraspModel, records: Sequence[LotRecord], cfg: LotConfig) -> Components:
        """Population + one component per record (its start state), newest ones only.

        At most ``cfg.max_components`` records, the last ones of ``records``.
        """
        records = records[max(0, len(records) - cfg.max_components) :]
        d = model.trend_dim
        eta = max(model.config.trend_loss.eta, 1e-12)
        s0 = np.asarray(model.prior.cov, dtype=np.float64)
        names = (POPULATION, *(r.lot_id for r in records))
        means = np.stack([model.prior.mean, *(r.start_state for r in records)])
        covs = np.stack([s0 / eta, *([cfg.component_scale * s0] * len(records))])
        if records:
            rest = np.full(len(records), np.log((1.0 - cfg.population_weight) / len(records)))
            logw = np.concatenate([[np.log(cfg.population_weight)], rest])
        else:
            logw = np.zeros(1)
        lam, vec = np.linalg.eigh(covs[:, :d, :d])
        root = vec * np.sqrt(np.maximum(lam, 0.0) * d)[:, None, :]
        offsets = np.concatenate([root, -root], axis=2).transpose(0, 2, 1)
        batches = ('', *(r.batch for r in records))
        return Components(
            names, readonly(means), readonly(covs), readonly(logw), readonly(offsets), batches
        )

    def __len__(self) -> int:
        return len(self.names)

    def log_likelihoods(
        self, model: GraspModel, feat: npt.ArrayLike, depth_mm: float, weight_g: float
    ) -> FloatArray:
        """(C + 1,) log N(w; mu_c, sigma_c^2) (grams) of one grasp under every component."""
        d = model.trend_dim
        f = np.asarray(feat, dtype=np.float64).reshape(1, -1)
        n = len(self.names)
        points = (self.means[:, None, :d] + self.offsets).reshape(n * 2 * d, d)
        inputs = np.concatenate([np.repeat(f, len(points), axis=0), points], axis=1)
        mu_k, sigma_k = model.head_arrays.curves(inputs)
        w = interp_weights(np.array([depth_mm]), model.config)[0]
        mu_p = (mu_k @ w).reshape(n, 2 * d)
        var_p = ((sigma_k @ w) ** 2).reshape(n, 2 * d)
        mu = mu_p.mean(axis=1)
        sigma = np.sqrt((var_p + (mu_p - mu[:, None]) ** 2).mean(axis=1))
        scale = model.config.weight_scale_g
        return log_normal(weight_g, mu * scale, sigma * scale)


def log_normal(w: float | FloatArray, mu: FloatArray, sigma: FloatArray) -> FloatArray:
    """The log density log N(w; mu, sigma^2), elementwise."""
    r = (w - mu) / sigma
    out: FloatArray = -0.5 * (r * r + LOG_2PI) - np.log(sigma)
    return out


def log_sum_exp(x: FloatArray) -> float:
    """The stable log(sum(exp(x))) of a vector."""
    m = float(np.max(x))
    return m + float(np.log(np.exp(x - m).sum()))
