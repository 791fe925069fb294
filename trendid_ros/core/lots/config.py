"""`LotConfig`: the lot-change detector and the library mixture prior of `LotTracker`."""

from __future__ import annotations

from dataclasses import dataclass


class LotConfigError(ValueError):
    """A lot option is out of range."""


@dataclass(frozen=True)
class LotConfig:
    """Options of lot-change detection and of the library mixture prior (`tracker`)."""

    detect: bool = True
    """Watch the predictive log-likelihood ratio (`detector`) for lot changes."""
    threshold: float = 8.0
    """CUSUM threshold h on sum_i log [p_new(w_i) / p_cur(w_i)] (nats). The node's
    ``lot_sensitivity`` maps to it; lower = earlier detection and more false alarms."""
    step_cap: float = 5.0
    """Largest contribution of one grasp to the CUSUM, nats: below ``threshold`` a single
    outlying weight cannot fire it alone (two grasps that agree are needed)."""
    min_grasps: int = 3
    """No detection before the current lot has this many grasps (its Trend is still the
    prior and cannot be told from a new lot's)."""
    max_onset: int = 8
    """Most grasps at the end of the CUSUM's run that move into the new lot on a detection."""
    library: bool = True
    """Start a new lot from the mixture over the library and the population prior."""
    select_grasps: int = 3
    """The component is chosen again after each of a new lot's first this many grasps, then
    kept (the tracker goes on from its refit)."""
    population_weight: float = 0.2
    """Prior weight of the population component; the library's lots share the rest equally."""
    component_scale: float = 0.1
    """Covariance of a library component: this times the population covariance S_0 of the
    training sessions' start states (a lot's spread around the lot it repeats)."""

    def __post_init__(self) -> None:
        if not (self.threshold > 0 and self.step_cap > 0 and self.component_scale > 0):
            raise LotConfigError('need threshold, step_cap and component_scale > 0')
        if self.min_grasps < 1 or self.max_onset < 1 or self.select_grasps < 0:
            raise LotConfigError('need min_grasps, max_onset >= 1 and select_grasps >= 0')
        if not 0 < self.population_weight <= 1:
            raise LotConfigError(
                f'population_weight must be in (0, 1], got {self.population_weight}'
            )
