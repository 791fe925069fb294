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
    """CUSUM threshold h on sum_i log [p_new(w_i) / p_cur(w_i)] (nats); lower = earlier
    detection and more false alarms (the node's sensitivity maps to it). 8 is the smallest of
    4, 5, 6, 8 with no false alarm on the development set (`trendid evaluate-lots` protocol on
    simulator seed 1, 3 splits: 1620 grasps of ordinary drift), never on the reported seed,
    for the shipped volume-aware model (the CNN-only model's rule gave 6; at 6 this model
    raised 1 alarm there)."""
    step_cap: float = 5.0
    """Largest contribution of one grasp to the CUSUM, nats: below ``threshold`` a single
    outlying weight cannot fire it alone (two grasps that agree are needed)."""
    max_gap_s: float = 8 * 3600.0
    """A grasp more than this after the lot's last one starts a new lot (a detection with
    onset 1): the constant-velocity Trend must not be extrapolated over a night or a weekend.
    inf = never."""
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
    max_components: int = 40
    """The mixture holds the population and the newest this many library lots (local and fleet
    lots are added after the training seeds): each grasp scores every component (4 passes of
    G per component for d = 2), so this bounds the update time."""
    population_weight: float = 0.2
    """Prior weight of the population component; the library's lots share the rest equally."""
    batch_weight: float = 0.5
    """Prior weight that the library lots with the new lot's batch code share (when it was
    announced with one); the population and the other lots keep the rest in their
    proportions. Above ``population_weight`` x (1 - batch_weight), so a lot announced with a
    batch that one record has starts from that record before its first grasp. Set on
    principle (the announcement is strong evidence, the weights may still overrule it), not
    tuned."""
    component_scale: float = 0.1
    """Covariance of a library component: this times the population covariance S_0 of the
    training sessions' start states (a lot's spread around the lot it repeats)."""

    def __post_init__(self) -> None:
        if not (self.threshold > 0 and self.step_cap > 0 and self.component_scale > 0):
            raise LotConfigError('need threshold, step_cap and component_scale > 0')
        if not self.max_gap_s > 0:
            raise LotConfigError(f'need max_gap_s > 0, got {self.max_gap_s}')
        if self.min_grasps < 1 or self.max_onset < 1 or self.select_grasps < 0:
            raise LotConfigError('need min_grasps, max_onset >= 1 and select_grasps >= 0')
        if self.max_components < 0:
            raise LotConfigError(f'need max_components >= 0, got {self.max_components}')
        if not 0 <= self.batch_weight < 1:
            raise LotConfigError(f'batch_weight must be in [0, 1), got {self.batch_weight}')
        if not 0 < self.population_weight <= 1:
            raise LotConfigError(
                f'population_weight must be in (0, 1], got {self.population_weight}'
            )
