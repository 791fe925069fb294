"""The naive reference path for benchmarks: one full model pass (F and G) per candidate depth.

What a regressor that takes the depth as an input would have to do; `GraspModel.predict` and
`TrendPosterior.predict` give all K candidates from one pass instead.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.model.grasp_model import GraspModel
from trendid_ros.core.session import FloatArray


def predict_per_candidate(
    model: GraspModel,
    image_mm: npt.ArrayLike,
    z: npt.ArrayLike | None,
    depths_mm: npt.ArrayLike,
    calibration: CellCalibration | None = None,
) -> tuple[FloatArray, FloatArray]:
    """mu, sigma (K,) grams for one (H, W) image, Trend z (d,) or None, depths (K,).

    ``calibration``: the image's cell calibration (`GraspModel.features`).
    """
    image = np.asarray(image_mm, dtype=np.float32)[None]
    zb = None if z is None else np.asarray(z, dtype=np.float64).reshape(1, -1)
    depths = np.asarray(depths_mm, dtype=np.float64).reshape(-1)
    mu, sigma = np.empty(len(depths)), np.empty(len(depths))
    for k, a in enumerate(depths):
        out = model.predict(model.features(image, calibration), zb, np.array([a]))
        mu[k], sigma[k] = out[0][0, 0], out[1][0, 0]
    return mu, sigma
