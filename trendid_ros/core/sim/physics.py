"""Grasp physics: the weight held by the gripper after inserting it a mm into the food.

The robot lowers the open gripper until its tips reach the surface reference s (mean of H
over a small central patch, as its own depth reading would give), inserts it by a, and
closes. Material in the footprint F above the tip plane p = max(s - a, 0) (never below the
floor) is the visible volume

    V(a) = sum_{x in F} max(H(x) - p, 0) * dA                              [mm^3]

non-decreasing in a. Unseen effects of the latent state (m moisture, phi packing,
d particle size) and of the factory gripper (eta_f, C_f) act through two numbers,
a gain and a capacity:

    rho   = rho_p * phi * (1 + m)                  bulk density (water adds mass)  [g/mm^3]
    eta   = min(1, eta_f * (0.7 + 1.2 m) * (d0 / d)^0.15)    capture efficiency (sticky)
    C     = C_f * (1 + 2 m) * (d0 / d)^0.8         soft capacity of the closed jaws [mm^3]
    E[w]  = rho * eta * C * (1 - exp(-V(a) / C))   expected weight (saturating, spills) [g]

E[w] is non-decreasing in a since V is. Per moment the unseen part is two numbers (the gain
rho eta and the capacity C, a depth-response shape); another footprint's V is nearly a scaled
V, so a 2-D latent can absorb the factory too. The weighed result is

    w = max(0, E[w] + (sigma_0 + k E[w]) eps),  eps ~ N(0, 1)

with sigma_0 = ``noise_floor_g`` and k = ``noise_rel`` (E[w] is the mean before the clip at
0, which matters only below ~0.5 g). The fraction min(1, w / (rho V)) of the material above
the plane leaves the tray; the rest falls back. With the defaults E[w] is typically 1-8 g
at 10-15 mm and 5.5-17 g at 45-50 mm (5-95 % of the dataset's grasps).

Physics variants (`SimConfig.physics_variant`): cells that differ from what the cell
calibration (`SimConfig.calibration`: a length x width rectangle, depth from the patch mean)
says, so that a volume feature computed from that calibration is an approximation, as on a
real cell. Everything else is as above; ``base`` is the model above, bit for bit.

- ``round_jaws``: the jaws are rounded, their footprint the ellipse inscribed in the
  rectangle, F = {(x, y): (2x / L)^2 + (2y / W)^2 <= 1} (pi / 4 of its area); material is
  taken (and removed) only there;
- ``compaction``: the closing jaws compact the material, so the volume the grasp law sees
  grows sub-linearly with the visible one, V_eff = V_c (V / V_c)^kappa with kappa =
  `COMPACTION_EXPONENT` (0.8) and V_c = `COMPACTION_REF_MM3` (10 cm^3, mid-range of the
  dataset's volumes): E[w] = rho eta C (1 - exp(-V_eff / C));
- ``surface_max``: the robot references its depth from the highest point of the centre patch,
  s = max_{x in patch} H(x), instead of its mean (the tip plane sits higher by the patch's
  relief, which varies with the texture from grasp to grasp).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from trendid_ros.core.session import FloatArray
from trendid_ros.core.sim.config import GripperSpec, MaterialSpec, SimConfig


@dataclass(frozen=True)
class GraspLaw:
    """Gain and capacity of one grasp: E[w] = gain * C * (1 - exp(-V / C))."""

    density_g_mm3: float
    """Bulk density rho, g/mm^3."""
    efficiency: float
    """Capture efficiency eta."""
    capacity_mm3: float
    """Soft capacity C, mm^3."""

    def expected_g(self, volume_mm3: FloatArray) -> FloatArray:
        """Expected grasped weight for the visible volumes, g."""
        c = self.capacity_mm3
        out: FloatArray = self.density_g_mm3 * self.efficiency * c * -np.expm1(-volume_mm3 / c)
        return out


def grasp_law(latent: FloatArray, material: MaterialSpec, gripper: GripperSpec) -> GraspLaw:
    """Gain and capacity from the latent state (m, phi, d) and the gripper (module formulas)."""
    m, phi, d = (float(v) for v in latent)
    size = material.particle_ref_mm / d
    return GraspLaw(
        density_g_mm3=material.particle_density_g_mm3 * phi * (1.0 + m),
        efficiency=min(1.0, gripper.efficiency * (0.7 + 1.2 * m) * size**0.15),
        capacity_mm3=gripper.capacity_mm3 * (1.0 + 2.0 * m) * size**0.8,
    )


COMPACTION_EXPONENT = 0.8
"""kappa of the ``compaction`` variant."""
COMPACTION_REF_MM3 = 1.0e4
"""V_c of the ``compaction`` variant, mm^3."""


def footprint_mask(cfg: SimConfig, gripper: GripperSpec) -> npt.NDArray[np.bool_]:
    """(image_px, image_px) mask of the gripper footprint, centred in the image.

    A length x width rectangle; the inscribed ellipse for ``round_jaws`` (module docstring).
    """
    n = cfg.image_px
    ax = (np.arange(n) - (n - 1) / 2.0) * cfg.mm_per_px
    out: npt.NDArray[np.bool_]
    if cfg.physics_variant == 'round_jaws':
        u = (2.0 * ax / gripper.length_mm)[None, :]
        v = (2.0 * ax / gripper.width_mm)[:, None]
        out = u * u + v * v <= 1.0
        return out
    inside_y = np.abs(ax)[:, None] <= gripper.width_mm / 2.0
    inside_x = np.abs(ax)[None, :] <= gripper.length_mm / 2.0
    out = inside_y & inside_x
    return out


def surface_ref_mm(height_mm: FloatArray, cfg: SimConfig) -> float:
    """Surface reference s: mean height over the central patch of half-side surface_ref_mm.

    The patch's highest point for ``surface_max`` (module docstring).
    """
    n = height_mm.shape[0]
    half = max(1, round(cfg.surface_ref_mm / cfg.mm_per_px))
    c = n // 2
    patch = height_mm[c - half : c + half, c - half : c + half]
    if cfg.physics_variant == 'surface_max':
        return float(patch.max())
    return float(patch.mean())


def captured_volume(volume_mm3: FloatArray, cfg: SimConfig) -> FloatArray:
    """The volume the grasp law sees: V, or V_eff of the ``compaction`` variant, mm^3."""
    if cfg.physics_variant != 'compaction':
        return volume_mm3
    v = np.maximum(np.asarray(volume_mm3, dtype=np.float64), 0.0)
    out: FloatArray = COMPACTION_REF_MM3 * (v / COMPACTION_REF_MM3) ** COMPACTION_EXPONENT
    return out


def visible_volume(
    height_mm: FloatArray,
    mask: npt.NDArray[np.bool_],
    depths_mm: FloatArray,
    cfg: SimConfig,
) -> FloatArray:
    """V(a) for each depth a: material in the footprint above the tip plane, mm^3."""
    plane = np.maximum(surface_ref_mm(height_mm, cfg) - depths_mm, 0.0)
    h = height_mm[mask]
    above = np.maximum(h[None, :] - plane[:, None], 0.0)
    out: FloatArray = above.sum(axis=1) * cfg.mm_per_px**2
    return out


def noise_std_g(expected_g: FloatArray, cfg: SimConfig) -> FloatArray:
    """Weight noise std: noise_floor_g + noise_rel * expected, g."""
    out: FloatArray = cfg.noise_floor_g + cfg.noise_rel * np.asarray(expected_g)
    return out
