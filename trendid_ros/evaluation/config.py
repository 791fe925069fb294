"""Configuration of `trendid evaluate`: dataset, splits, shots, methods, closed loop.

Defaults reproduce the paper's experiment on the simulator (20 sessions x 45 grasps,
18 train / 2 unseen per split, M = 5 shots, sweep M in {1, 3, 5, 10}) at a size that runs in
well under 20 minutes on 2 CPU cores; `EvalConfig.quick` is the smoke-test variant.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

from trendid_ros.core.average_quantity import tolerable_negative_error
from trendid_ros.core.model import TrackerConfig, TrainConfig, TrendLossConfig
from trendid_ros.core.model.config import INPUT_CHOICES
from trendid_ros.core.packs import PackConfig
from trendid_ros.core.sim import SimConfig
from trendid_ros.evaluation.adapters import FinetuneConfig


class EvalConfigError(ValueError):
    """An evaluation option is out of range."""


def _loss(tc: TrainConfig, **changes: float) -> TrainConfig:
    """The training config with some Trend loss weights changed."""
    loss: TrendLossConfig = replace(tc.model.trend_loss, **changes)
    return replace(tc, model=replace(tc.model, trend_loss=loss))


ABLATIONS: dict[str, Callable[[TrainConfig], TrainConfig]] = {
    'per_sample_ids': lambda tc: replace(
        _loss(tc, beta=0.0, gamma=0.0, zeta=0.0), z_noise_std=0.0
    ),
    'no_beta': lambda tc: _loss(tc, beta=0.0),
    'no_gamma': lambda tc: _loss(tc, gamma=0.0),
    'no_zeta': lambda tc: _loss(tc, zeta=0.0),
    'no_z_noise': lambda tc: replace(tc, z_noise_std=0.0),
    'law_no_residual': lambda tc: replace(
        tc, model=replace(tc.model, inputs='law', law_residual=0.0)
    ),
    'law_no_trend_in_c': lambda tc: replace(
        tc, model=replace(tc.model, inputs='law', law_capacity_trend=False)
    ),
}
"""The paper's ID-leak ablation: per-sample Trend IDs with no regularisation (beta = gamma =
zeta = 0, no z noise), and each loss term (or the z noise) switched off alone; and the law
head without its residual (``law_residual`` b = 0: mu is the bare volume law, its gain and
capacity functions of [f; z]) and with a capacity that does not see z
(``law_capacity_trend`` off), whatever inputs the main model has."""


@dataclass(frozen=True)
class EvalConfig:
    """Every option of the evaluation."""

    sim: SimConfig = field(default_factory=SimConfig)
    """The simulated dataset (default: 20 sessions x 45 grasps) and closed-loop cells."""
    train: TrainConfig = field(default_factory=TrainConfig)
    """Training of the Trend model (the no-trend base model reuses its F; seed per split)."""
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    """Online Trend tracker of `trend` (and, static, of `static_trend`)."""
    finetune: FinetuneConfig = field(default_factory=lambda: FinetuneConfig(0.001, 60, 5))
    """Fine-tuning of the base model's head (the `finetune` baseline)."""
    splits: int = 5
    """Held-out splits (each trains its own models with its own seed)."""
    unseen_per_split: int = 2
    """Unseen sessions per split (the rest train)."""
    seed: int = 0
    """Seed of the split assignment and the per-split training seeds."""
    shots: int = 5
    """M: labelled grasps of an unseen session before its first scored prediction."""
    shots_sweep: tuple[int, ...] = (1, 3, 5, 10)
    """Shot counts of the adaptation curve."""
    ablations: tuple[str, ...] = tuple(ABLATIONS)
    """Ablation models trained per split (keys of `ABLATIONS`)."""
    inputs_ablation: tuple[str, ...] = INPUT_CHOICES
    """Model inputs of the ``inputs`` ablation (`ModelConfig.inputs`): on the first
    `ablation_splits` splits, a Trend model per value (the main model where it has the same
    inputs, e.g. ``auto``: the inputs picked on the split's training sessions; else one
    trained with only ``inputs`` changed) scored online (``trend``) and in hindsight at
    M = shots."""
    tune_unseen: int = 4
    """Training sessions held out per split to pick the competitors' hyperparameters (`tuning`;
    the inner models train on the rest)."""
    ablation_splits: int = 3
    """Ablations are trained on the first this many splits only (each costs a full training)."""
    num_candidates: int = 9
    """K candidate depths, evenly spaced over the simulator's depth range."""
    closed_loop_grasps: int = 45
    """Grasps per closed-loop run (one run per unseen environment and policy)."""
    lot_packs: int = 40
    """Packs of one lot (one per unseen environment) under the ``average_quantity`` policy
    (counted after the ``shots`` warm-up grasps; a lot of 40 may have one pack below Qn - T1)."""
    pack_topups: int = 2
    """Top-ups allowed per pack in the packs' ``topup`` mode (``no_topup``: none)."""
    pack_candidates: int = 64
    """K candidate depths of the packs' runs: the node's default ``num_candidates``."""
    closed_loop_splits: int | None = None
    """Splits that also run the closed loop, the first this many (None: every split; 0: none,
    prequential only). A world whose grasps cost seconds (the MuJoCo world) runs it on fewer;
    the report says how many."""
    closed_loop_policies: tuple[str, ...] | None = None
    """Policies the closed loop runs (`experiment.POLICIES` names; None: every one); the
    others are null in the report."""
    target_g: float | None = None
    """Closed-loop target weight, g (None: the simulator's recommended target)."""
    tol_g: float | None = None
    """Closed-loop tolerance, g (None: the simulator's recommended tolerance)."""
    smoke: bool = False
    """A smoke run (`quick`): says so in its output and report; its figures are not results."""

    def __post_init__(self) -> None:
        n = len(self.sim.materials) * self.sim.sessions_per_material
        if not 0 < self.unseen_per_split < n:
            raise EvalConfigError(f'unseen sessions per split must be 1..{n - 1}')
        if self.splits < 1 or self.ablation_splits < 0:
            raise EvalConfigError('need splits >= 1 and ablation_splits >= 0')
        longest = max((self.shots, *self.shots_sweep))
        if min((self.shots, *self.shots_sweep)) < 1 or longest >= self.sim.grasps_per_session:
            raise EvalConfigError(
                f'shots must be 1..{self.sim.grasps_per_session - 1} '
                f'(sessions have {self.sim.grasps_per_session} grasps), got {longest}'
            )
        unknown = sorted(set(self.ablations) - set(ABLATIONS))
        if unknown:
            raise EvalConfigError(f'unknown ablations {unknown}; known: {sorted(ABLATIONS)}')
        bad = sorted(set(self.inputs_ablation) - set(INPUT_CHOICES))
        if bad:
            raise EvalConfigError(f'unknown model inputs {bad}; known: {list(INPUT_CHOICES)}')
        if self.num_candidates < 2 or self.closed_loop_grasps <= self.shots:
            raise EvalConfigError('need num_candidates >= 2 and closed_loop_grasps > shots')
        if self.lot_packs < 1 or self.pack_topups < 1 or self.pack_candidates < 2:
            raise EvalConfigError('need lot_packs >= 1, pack_topups >= 1, pack_candidates >= 2')
        if self.closed_loop_splits is not None and self.closed_loop_splits < 0:
            raise EvalConfigError(
                f'closed-loop splits must be >= 0, got {self.closed_loop_splits}'
            )
        if self.tol_g is not None and self.tol_g <= 0:
            raise EvalConfigError(f'tolerance must be > 0 g, got {self.tol_g}')

    @property
    def target(self) -> float:
        """Closed-loop target weight, g."""
        return self.sim.target_weight_g if self.target_g is None else self.target_g

    @property
    def tolerance(self) -> float:
        """Closed-loop tolerance, g."""
        return self.sim.tolerance_g if self.tol_g is None else self.tol_g

    def pack_config(self, topups: bool) -> PackConfig:
        """The node's pack rule at Qn = ``target`` (its defaults: T1 by Annex I, the tail bound).

        ``topups``: `pack_topups` top-ups a pack; else one grasp a pack.
        """
        return PackConfig(
            tolerable_negative_error(self.target), max_topups=self.pack_topups if topups else 0
        )

    @property
    def sweep(self) -> tuple[int, ...]:
        """Every shot count evaluated: the sweep plus M, ascending."""
        return tuple(sorted({self.shots, *self.shots_sweep}))

    def quick(self) -> EvalConfig:
        """A small, fast variant (8 sessions x 25 grasps, one split, short training)."""
        return replace(
            self,
            sim=replace(self.sim, sessions_per_material=4, grasps_per_session=25),
            train=self.train.quick(),
            finetune=replace(self.finetune, shot_steps=20, update_steps=2),
            splits=1,
            tune_unseen=2,
            ablation_splits=min(self.ablation_splits, 1),
            closed_loop_grasps=25,
            lot_packs=12,
            smoke=True,
        )
