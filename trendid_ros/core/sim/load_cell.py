"""A simulated continuous load cell under the cell's output bin: what a real scale streams.

The reading at time t (s, on the scale's own clock) is::

    y(t) = tare_g + drift_g_per_s * t + sum_k m_k h(t - t_k)
           + vibration_g sin(2 pi vibration_hz t + phase) + sum_j burst_j(t) + noise_g N(0, 1)

with m_k the mass placed at t_k (negative: removed, e.g. the bin emptied) and h the unit step
response of a second-order system (the pan and its load: natural frequency natural_hz,
damping ratio damping < 1, so it overshoots and rings down)::

    h(tau) = 1 - exp(-zeta w tau) (cos(w_d tau) + zeta / sqrt(1 - zeta^2) sin(w_d tau)),
    w = 2 pi natural_hz, w_d = w sqrt(1 - zeta^2), h = 0 for tau < 0

A burst (a knock, a conveyor starting) is ``amplitude_g sin(2 pi burst_hz (t - t_j))`` for
``duration_s``: a reading that moves for that long, so a detector cannot call it settled.
Samples come every 1 / rate_hz s from the start; noise and the vibration phase derive from the
seed, so a run is reproducible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trendid_ros.core.session import FloatArray
from trendid_ros.core.sim.config import SimConfigError


@dataclass(frozen=True)
class LoadCellConfig:
    """A load cell's dynamics and disturbances (module docstring)."""

    rate_hz: float = 100.0
    """Samples per second."""
    natural_hz: float = 3.0
    """Natural frequency of the pan with its load, Hz."""
    damping: float = 0.35
    """Damping ratio (0 < damping < 1: it rings down)."""
    noise_g: float = 0.03
    """Standard deviation of the white noise of each sample, g."""
    vibration_g: float = 0.04
    """Amplitude of the machine's steady vibration felt by the scale, g."""
    vibration_hz: float = 17.0
    """Frequency of that vibration, Hz."""
    drift_g_per_s: float = 0.002
    """Slow drift of the zero (temperature), g/s (7.2 g/h)."""
    tare_g: float = 180.0
    """Reading with the empty bin, g."""
    burst_hz: float = 1.5
    """Frequency of a burst's oscillation, Hz (slow enough that a filter does not remove it)."""

    def __post_init__(self) -> None:
        if not (
            self.rate_hz > 0
            and self.natural_hz > 0
            and 0 < self.damping < 1
            and self.noise_g >= 0
            and self.vibration_g >= 0
            and self.vibration_hz > 0
            and self.burst_hz > 0
        ):
            raise SimConfigError(
                f'LoadCellConfig out of range: {self} (need rate_hz, natural_hz, vibration_hz, '
                'burst_hz > 0, 0 < damping < 1, noise_g, vibration_g >= 0)'
            )


@dataclass(frozen=True)
class Placement:
    """Mass put on (or taken off) the scale."""

    t_s: float
    """When, s."""
    grams: float
    """How much (negative: removed), g."""


@dataclass(frozen=True)
class _Burst:
    t_s: float
    duration_s: float
    amplitude_g: float


class LoadCell:
    """The reading of one simulated load cell (module docstring)."""

    def __init__(self, cfg: LoadCellConfig, seed: int, t0_s: float = 0.0) -> None:
        """A scale whose first sample is at t0_s."""
        self.cfg = cfg
        self._rng = np.random.default_rng(seed)
        self._phase = float(self._rng.uniform(0, 2 * math.pi))
        self._t0 = t0_s
        self._n = 0  # samples read so far
        self._settled_g = 0.0  # placements whose ring-down is over: counted as their mass
        self._active: list[Placement] = []
        self._bursts: list[_Burst] = []
        self.placements: list[Placement] = []
        """Every placement so far (the ground truth of the steps)."""
        zeta, w = cfg.damping, 2 * math.pi * cfg.natural_hz
        self._decay = zeta * w
        self._wd = w * math.sqrt(1 - zeta * zeta)
        self._k = zeta / math.sqrt(1 - zeta * zeta)
        self._ring_s = 40.0 / self._decay  # exp(-40): below any float's resolution

    @property
    def next_t_s(self) -> float:
        """Time of the next sample, s."""
        return self._t0 + self._n / self.cfg.rate_hz

    def content_g(self) -> float:
        """Mass on the scale now (placements summed), g."""
        return sum(p.grams for p in self.placements)

    def place(self, t_s: float, grams: float) -> None:
        """Put grams on the scale at t_s (negative: take it off), not before the last sample."""
        last = self.next_t_s - 1.0 / self.cfg.rate_hz
        if self._n and t_s < last:  # h(0) = 0: a placement at the last sample changed nothing
            raise ValueError(f'placement at {t_s} s is before the last sample read ({last} s)')
        p = Placement(t_s, grams)
        self.placements.append(p)
        self._active.append(p)

    def disturb(self, t_s: float, duration_s: float, amplitude_g: float) -> None:
        """A burst of oscillation of amplitude_g for duration_s from t_s (module docstring)."""
        self._bursts.append(_Burst(t_s, duration_s, amplitude_g))

    def read_until(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """(times, grams) of every sample due up to t_s (inclusive) not read yet."""
        cfg = self.cfg
        n_end = math.floor((t_s - self._t0) * cfg.rate_hz + 1e-9) + 1
        if n_end <= self._n:
            return np.zeros(0), np.zeros(0)
        t = self._t0 + np.arange(self._n, n_end, dtype=np.float64) / cfg.rate_hz
        self._n = n_end
        y = cfg.tare_g + cfg.drift_g_per_s * (t - self._t0) + self._settled_g
        y = y + cfg.vibration_g * np.sin(2 * math.pi * cfg.vibration_hz * t + self._phase)
        for p in self._active:
            tau = t - p.t_s
            ring = np.exp(-self._decay * np.maximum(tau, 0.0)) * (
                np.cos(self._wd * tau) + self._k * np.sin(self._wd * tau)
            )
            y = y + np.where(tau >= 0, p.grams * (1.0 - ring), 0.0)
        for b in self._bursts:
            tau = t - b.t_s
            on = (tau >= 0) & (tau < b.duration_s)
            y = y + np.where(on, b.amplitude_g * np.sin(2 * math.pi * cfg.burst_hz * tau), 0.0)
        y = y + cfg.noise_g * self._rng.standard_normal(len(t))
        last = float(t[-1])
        done = [p for p in self._active if last - p.t_s > self._ring_s]
        for p in done:
            self._settled_g += p.grams
        self._active = [p for p in self._active if last - p.t_s <= self._ring_s]
        self._bursts = [b for b in self._bursts if b.t_s + b.duration_s > last]
        return t, y
