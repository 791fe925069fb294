"""The plant's autotune done honestly: weight = density x footprint volume, density from the scale.

What a food plant runs without any learnt model: the material volume under the gripper's
footprint from the depth image and the cell calibration (`core.volume`, V(a) in cm^3), times
a bulk density rho (g/cm^3) corrected from the scale after every pick. Two shapes of the
volume response:

    volume_density      w = rho x(a),  x = V(a)
    volume_density_sat  w = rho x(a),  x = C (1 - exp(-V(a) / C))    (gripper capacity C, cm^3)

The saturating form is the first-order law of a gripper that holds at most about rho C: small
bites are taken whole, deep ones spill (dx/dV = exp(-V/C) falls from 1). C is one number per
evaluation, fitted on the training sessions (`fit_density_prior`): with every training
session's own density profiled out (least squares through the origin, rho_s = sum y x /
sum x^2), C minimises the pooled squared error over a log grid of `CAPACITY_GRID_CM3`.

rho of one environment is a scalar Kalman filter with a random walk (dt in time units, capped
at ``max_dt``) on the scale residuals:

    prior       rho ~ N(rho_pop, P_pop)     (mean and variance of the training sessions' rho_s)
    propagate   P <- P + q rho_pop^2 dt
    predict     mean = rho x,   var = s^2 (x^2 P + R(mean)),   R(m) = (r_0 + r_1 m)^2
    update      S = x^2 P + R(rho x),  e = y - rho x,  K = P x / S,
                rho <- max(rho + K e, rho_min),  P <- P - K x P
    residuals   n <- lambda n + 1,  s^2 <- s^2 + (e^2 / S - s^2) / n   (s^2 = 1, n = 2 at first)

q, r_0 and r_1 are picked on held-out training sessions (`tuning`); sigma scales with the
forgetting mean s^2 of the squared standardised innovations, so it follows the method's own
residuals (as ``rls_affine`` does).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.metrics import FloatArray
from trendid_ros.core.session import Grasp, ImageArray, Session
from trendid_ros.core.volume import footprint_volumes
from trendid_ros.evaluation.prequential import Query, Unlabelled

SHAPES = ('linear', 'saturating')
"""Volume responses: ``volume_density`` (linear) and ``volume_density_sat`` (saturating)."""
METHOD_SHAPES = {'volume_density': 'linear', 'volume_density_sat': 'saturating'}
"""The evaluation's method names and their volume responses."""
CAPACITY_GRID_CM3 = tuple(float(c) for c in np.geomspace(5.0, 2000.0, 121))
"""Gripper capacities C tried by `fit_density_prior` (log grid, 5% apart), cm^3."""
MM3_PER_CM3 = 1000.0
RHO_MIN = 1e-4
"""Floor of the density estimate, g/cm^3 (a density cannot be driven to nothing)."""


class VolumeDensityError(ValueError):
    """Sessions the volume x density method cannot use (no calibration, no volume)."""


@dataclass(frozen=True)
class DensityConfig:
    """Noise of the density filter (module formulas; picked on training sessions)."""

    q: float = 1e-3
    """Random-walk rate of rho, per time unit, relative to rho_pop^2."""
    noise_abs_g: float = 0.3
    """r_0: the scale residual's std at zero weight, g."""
    noise_rel: float = 0.1
    """r_1: its growth per gram of predicted weight."""
    forgetting: float = 0.95
    """lambda of the residual scale s^2 (weight of a residual k grasps old: lambda^k)."""
    max_dt: float = 10.0
    """Longest step of the random walk, time units (a long pause is not extrapolated further)."""

    def __post_init__(self) -> None:
        if (
            self.q < 0
            or self.noise_abs_g <= 0
            or self.noise_rel < 0
            or not 0.0 < self.forgetting <= 1.0
            or self.max_dt <= 0
        ):
            raise ValueError(
                'volume_density: need q, noise_rel >= 0, noise_abs_g, max_dt > 0 and '
                'forgetting in (0, 1]'
            )


@dataclass(frozen=True)
class DensityPrior:
    """The training population's density (and capacity) for one volume response."""

    shape: str
    """``linear`` or ``saturating``."""
    rho_g_cm3: float
    """rho_pop: mean of the training sessions' densities, g/cm^3."""
    var: float
    """P_pop: their variance, (g/cm^3)^2."""
    capacity_cm3: float
    """C, cm^3 (inf for the linear response)."""
    sessions: int
    """Training sessions it was fitted on."""

    def regressor(self, volume_mm3: FloatArray) -> FloatArray:
        """x(a) (cm^3) of the volumes V(a) (mm^3)."""
        v = np.asarray(volume_mm3, dtype=np.float64) / MM3_PER_CM3
        if self.shape == 'linear':
            return v
        c = self.capacity_cm3
        out: FloatArray = -c * np.expm1(-v / c)
        return out

    def describe(self) -> dict[str, float]:
        """Plain numbers for the report (``capacity_cm3`` for the saturating response)."""
        out = {
            'prior_rho_g_cm3': self.rho_g_cm3,
            'prior_rho_std_g_cm3': math.sqrt(self.var),
            'prior_sessions': float(self.sessions),
        }
        if self.shape == 'saturating':
            out['capacity_cm3'] = self.capacity_cm3
        return out


def calibration_of(name: str, cal: CellCalibration | None) -> CellCalibration:
    """The session's cell calibration, or VolumeDensityError naming the session."""
    if cal is None:
        raise VolumeDensityError(
            f'session {name} has no cell calibration: volume x density needs the camera '
            'scale, the tray floor and the gripper footprint'
        )
    return cal


def grasp_volumes_mm3(session: Session) -> FloatArray:
    """(N,) V at each grasp's executed depth, mm^3, from the session's own calibration."""
    cal = calibration_of(session.name, session.calibration)
    return np.array(
        [
            footprint_volumes(im, cal, [a]).volume_mm3[0]
            for im, a in zip(session.images_mm, session.depths_mm, strict=True)
        ]
    )


def _profiled_sse(xs: Sequence[FloatArray], ys: Sequence[FloatArray]) -> tuple[float, FloatArray]:
    """Pooled squared error with each session's own rho_s = sum y x / sum x^2, and the rho_s."""
    rho = np.array([float(y @ x) / max(float(x @ x), 1e-12) for x, y in zip(xs, ys, strict=True)])
    sse = sum(float(((y - r * x) ** 2).sum()) for r, x, y in zip(rho, xs, ys, strict=True))
    return sse, rho


def fit_density_prior(sessions: Sequence[Session], shape: str) -> DensityPrior:
    """rho_pop, P_pop (and C for ``saturating``) from labelled training sessions."""
    if shape not in SHAPES:
        raise ValueError(f'volume_density: shape must be one of {SHAPES}, got {shape!r}')
    if len(sessions) < 2:
        raise VolumeDensityError(
            f'volume_density: a population density needs >= 2 sessions, got {len(sessions)}'
        )
    volumes = [grasp_volumes_mm3(s) for s in sessions]
    ys = [np.asarray(s.weights_g, dtype=np.float64) for s in sessions]
    capacity = math.inf
    if shape == 'saturating':
        fits = []
        for c in CAPACITY_GRID_CM3:
            probe = DensityPrior(shape, 1.0, 1.0, c, len(sessions))
            fits.append(_profiled_sse([probe.regressor(v) for v in volumes], ys)[0])
        capacity = CAPACITY_GRID_CM3[int(np.argmin(fits))]
    probe = DensityPrior(shape, 1.0, 1.0, capacity, len(sessions))
    _, rho = _profiled_sse([probe.regressor(v) for v in volumes], ys)
    mean = float(rho.mean())
    var = max(float(rho.var(ddof=1)), (0.01 * mean) ** 2)
    return DensityPrior(shape, mean, var, capacity, len(sessions))


class VolumeDensityAdapter:
    """rho x(V(a)) with rho from the scale by a scalar Kalman filter (module docstring)."""

    def __init__(
        self,
        calibration: CellCalibration,
        prior: DensityPrior,
        cfg: DensityConfig,
        time_unit_s: float,
    ) -> None:
        if time_unit_s <= 0:
            raise ValueError(f'volume_density: time unit must be > 0 s, got {time_unit_s}')
        self._cal = calibration
        self._prior = prior
        self._cfg = cfg
        self._unit = time_unit_s
        self.rho = prior.rho_g_cm3
        """Density estimate after the last update, g/cm^3."""
        self.var = prior.var
        """Its variance."""
        self.t_s = math.nan
        """Time of the last update, s (NaN before any)."""
        self.scale2 = 1.0
        """s^2: forgetting mean of the squared standardised innovations."""
        self._n = 2.0

    @staticmethod
    def for_inputs(
        inputs: Unlabelled, prior: DensityPrior, cfg: DensityConfig, time_unit_s: float
    ) -> VolumeDensityAdapter:
        """The adapter of one environment, with its calibration (VolumeDensityError if none)."""
        cal = calibration_of(inputs.name, inputs.calibration)
        return VolumeDensityAdapter(cal, prior, cfg, time_unit_s)

    def _x(self, image_mm: ImageArray, depths_mm: FloatArray) -> FloatArray:
        return self._prior.regressor(footprint_volumes(image_mm, self._cal, depths_mm).volume_mm3)

    def _var_at(self, t_s: float) -> float:
        if math.isnan(self.t_s):
            return self.var
        dt = min(max(t_s - self.t_s, 0.0) / self._unit, self._cfg.max_dt)
        return self.var + self._cfg.q * self._prior.rho_g_cm3**2 * dt

    def _noise(self, mean: FloatArray) -> FloatArray:
        out: FloatArray = (self._cfg.noise_abs_g + self._cfg.noise_rel * mean) ** 2
        return out

    def predict(self, query: Query) -> tuple[FloatArray, FloatArray]:
        """N(rho x, s^2 (x^2 P + R)) at the query's depths (module formulas)."""
        x = self._x(query.image_mm, np.asarray(query.depths_mm, dtype=np.float64))
        p = self._var_at(query.t_s)
        mean = self.rho * x
        var = self.scale2 * (x * x * p + self._noise(mean))
        return mean, np.sqrt(var)

    def learn(self, grasps: Sequence[Grasp]) -> None:
        """One Kalman step per weighed grasp, in time order."""
        for g in grasps:
            x = float(self._x(g.image_mm, np.array([g.depth_mm]))[0])
            p = self._var_at(g.t_s)
            mean = self.rho * x
            s = x * x * p + float(self._noise(np.array([mean]))[0])
            e = g.weight_g - mean
            k = p * x / s
            self.rho = max(self.rho + k * e, RHO_MIN)
            self.var = max(p - k * x * p, 0.0)
            self.t_s = g.t_s
            self._n = self._cfg.forgetting * self._n + 1.0
            self.scale2 += (e * e / s - self.scale2) / self._n
