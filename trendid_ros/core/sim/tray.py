"""The tray of food: a heightmap of the bulk plus a fixed material texture.

Heights are mm above the tray floor on a grid of ``mm_per_px``. The surface is

    H(x) = max(0, B(x) + T(x) * clip(B(x) / 5 mm, 0, 1))

with B the bulk (mean layer L ~ U(layer_mm) + relief R, clipped at 0) and T the texture.
R is white noise low-passed by a Gaussian of sigma ``relief_corr_mm`` and scaled to std
``relief_std_mm`` (piles and valleys). T is a sum of piece stamps at Poisson centres
(``pieces_per_cm2``), each scaled by U(0.6, 1.4), minus its mean; a piece of radius r is

    rings (green onion):  k(rho) = h exp(-((rho - r) / w)^2)         hollow cylinders
    discs (chili):        k(rho) = h clip((r - rho) / w + 1/2, 0, 1)  flat slices

so onion texture has a hole per piece (high spatial frequency) and chili flat plateaus.
A grasp lowers B inside the footprint by the captured fraction of the material above the
insertion plane, then the bulk of the imaged window slumps toward its local mean. A refill
pours a fresh bulk (new L-level relief) on the same texture.
"""

from __future__ import annotations

import numpy as np

from trendid_ros.core.session import FloatArray
from trendid_ros.core.sim.config import MaterialSpec, SimConfig

TEXTURE_FADE_MM = 5.0
"""Bulk thickness below which the texture fades out (bare floor is flat)."""


def _gaussian_filter_fft(x: FloatArray, sigma_px: float) -> FloatArray:
    """Periodic Gaussian low-pass of a 2-D field by FFT."""
    fy = np.fft.fftfreq(x.shape[0])[:, None]
    fx = np.fft.rfftfreq(x.shape[1])[None, :]
    gain = np.exp(-2.0 * (np.pi * sigma_px) ** 2 * (fx**2 + fy**2))
    out: FloatArray = np.fft.irfft2(np.fft.rfft2(x) * gain, s=x.shape)
    return out


def smooth_field(
    shape: tuple[int, int], std: float, corr_px: float, rng: np.random.Generator
) -> FloatArray:
    """Zero-mean smooth random field with the given std and correlation length (pixels)."""
    f = _gaussian_filter_fft(rng.standard_normal(shape), corr_px)
    f -= f.mean()
    return f * (std / max(float(f.std()), 1e-12))


def _piece_kernel(spec: MaterialSpec, radius_mm: float, mm_per_px: float) -> FloatArray:
    """Height stamp of one piece of the given radius, centred in a square grid."""
    half = int(np.ceil((radius_mm + 3.0 * spec.piece_wall_mm) / mm_per_px))
    ax = np.arange(-half, half + 1, dtype=np.float64) * mm_per_px
    rho = np.hypot(ax[:, None], ax[None, :])
    h, w = spec.piece_height_mm, spec.piece_wall_mm
    if spec.texture == 'rings':
        k: FloatArray = h * np.exp(-(((rho - radius_mm) / w) ** 2))
    else:
        k = h * np.clip((radius_mm - rho) / w + 0.5, 0.0, 1.0)
    return k


def texture_field(
    shape: tuple[int, int], spec: MaterialSpec, mm_per_px: float, rng: np.random.Generator
) -> FloatArray:
    """Zero-mean material texture: piece stamps at Poisson centres (see module docstring)."""
    radii = np.linspace(spec.piece_radius_mm[0], spec.piece_radius_mm[1], 3)
    lam = spec.pieces_per_cm2 * (mm_per_px / 10.0) ** 2 / len(radii)
    spectrum = np.zeros((shape[0], shape[1] // 2 + 1), dtype=np.complex128)
    for r in radii:
        centres = rng.poisson(lam, shape) * rng.uniform(0.6, 1.4, shape)
        k = _piece_kernel(spec, float(r), mm_per_px)
        pad = np.zeros(shape)
        n = k.shape[0]
        pad[:n, :n] = k
        pad = np.roll(pad, (-(n // 2), -(n // 2)), axis=(0, 1))
        spectrum += np.fft.rfft2(centres) * np.fft.rfft2(pad)
    total: FloatArray = np.fft.irfft2(spectrum, s=shape)
    return total - float(total.mean())


class Tray:
    """Heightmap state of one tray: bulk B (changed by grasps and refills) and texture T."""

    def __init__(self, cfg: SimConfig, spec: MaterialSpec, rng: np.random.Generator) -> None:
        self._cfg = cfg
        self._rng = rng
        self.shape = (
            round(cfg.tray_mm[0] / cfg.mm_per_px),
            round(cfg.tray_mm[1] / cfg.mm_per_px),
        )
        self.level0_mm = float(rng.uniform(*cfg.layer_mm))
        """Mean layer thickness at the start (and after each refill), mm."""
        self.bulk = self._fresh_bulk(self.level0_mm)
        """(H, W) bulk thickness B, mm."""
        self.texture = texture_field(self.shape, spec, cfg.mm_per_px, rng)
        """(H, W) zero-mean texture T, mm."""

    def _fresh_bulk(self, level_mm: float) -> FloatArray:
        relief = smooth_field(
            self.shape,
            self._cfg.relief_std_mm,
            self._cfg.relief_corr_mm / self._cfg.mm_per_px,
            self._rng,
        )
        return np.maximum(level_mm + relief, 0.0)

    def level_mm(self) -> float:
        """Current mean bulk thickness, mm."""
        return float(self.bulk.mean())

    def refill(self) -> None:
        """Pour fresh material: the bulk becomes a new random pile at the initial level."""
        self.bulk = self._fresh_bulk(self.level0_mm)

    def height(self, rows: slice, cols: slice) -> FloatArray:
        """Surface height H over a window, mm above the floor (module docstring formula)."""
        b = self.bulk[rows, cols]
        fade = np.clip(b / TEXTURE_FADE_MM, 0.0, 1.0)
        out: FloatArray = np.maximum(b + self.texture[rows, cols] * fade, 0.0)
        return out

    def remove(
        self, rows: slice, cols: slice, footprint: FloatArray, removed_mm: FloatArray
    ) -> None:
        """Lower the bulk by ``removed_mm`` inside ``footprint`` (a window mask), then slump.

        The slump mixes the bulk in a window twice the footprint's size toward its 5x5 box
        mean: B <- (1 - s) B + s box(B), s = ``slump``, a crude angle-of-repose relaxation.
        """
        win = self.bulk[rows, cols]
        win -= removed_mm * footprint
        np.maximum(win, 0.0, out=win)
        pad = np.pad(win, 2, mode='edge')
        box = np.zeros_like(win)
        for dy in range(5):
            for dx in range(5):
                box += pad[dy : dy + win.shape[0], dx : dx + win.shape[1]]
        win *= 1.0 - self._cfg.slump
        win += self._cfg.slump * box / 25.0
