"""Not a mirror of our own simulator: does the volume-aware model generalise? (issue 19, 5).

Every row trains on some sessions and scores held-out ones with the prequential protocol at
M = ``shots`` (`prequential.run_prequential`), pooled over the held-out sessions:

- ``trend``: the Trend model with the configured inputs (default ``auto``: volume or both,
  picked on the training sessions), online (`adapters.TrendAdapter`);
- ``trend_cnn``: the same training with inputs ``cnn`` (the model that does not see V);
- ``volume_density_sat``: the plant's volume x density with gripper capacity
  (`volume_density`), its population prior fitted on the training sessions and its filter
  noise picked on ``tune_unseen`` of them held out (`tuning.pick_density`).

Sections (each a function of this module):

1. `physics_variants`: per `SimConfig.physics_variant`, a dataset of that physics, one split
   of ``unseen_sessions``; ``trend_over_cnn_mae`` = MAE(trend) / MAE(trend_cnn).
2. `held_out`: leave-one-factory-out (train on the other factories' sessions, score the
   left-out factory's) and leave-one-condition-out (condition c of every material held out),
   pooled over folds, beside an in-distribution split that holds out as many random
   sessions as the mean fold: ``trend_over_in_distribution_mae`` (target <= 1.2).
3. `calibration_error`: one trained model, the unseen sessions' calibration perturbed:
   footprint length and width x (1 -+ e), and the floor moved by -+ e x the layer thickness
   (floor_mm - the session's median image depth, the material height the volume integrates;
   e of the whole 400 mm camera distance would put the floor above the surface). ``mae_change``
   = MAE(perturbed) / MAE(true calibration) - 1 (target |.| <= 0.10).
4. `data_scaling`: one fixed set of unseen sessions, nested training sets of each size in
   ``scaling_sessions`` (a seeded order of the other sessions), trend and trend_cnn.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import TextIO

import numpy as np

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.model import GraspModel, TrackerConfig, TrainConfig
from trendid_ros.core.model.errors import ModelInputError
from trendid_ros.core.session import Session
from trendid_ros.core.sim import PHYSICS_VARIANTS, SimConfig
from trendid_ros.evaluation.adapters import FeatureCache, TrendAdapter
from trendid_ros.evaluation.harness import Fold, Harness, Split, make_splits
from trendid_ros.evaluation.prequential import Predictions, run_prequential
from trendid_ros.evaluation.report import JsonValue, Table, machine_info
from trendid_ros.evaluation.tuning import inner_split, pick_density
from trendid_ros.evaluation.volume_density import (
    DensityConfig,
    DensityPrior,
    VolumeDensityAdapter,
    fit_density_prior,
)

METHODS = ('trend', 'trend_cnn', 'volume_density_sat')
"""The methods of every row (module docstring)."""
SHORT = {'trend': 'trend', 'trend_cnn': 'cnn', 'volume_density_sat': 'vd_sat'}
"""Column labels of the printed tables."""
DENSITY_SHAPE = 'saturating'
"""The volume response of ``volume_density_sat``."""
LOFO_TARGET = 1.2
"""Leave-one-factory-out online MAE / in-distribution, at most (issue 19)."""
CALIBRATION_TARGET = 0.10
"""|MAE change| under a calibration off by `GeneralisationConfig.calibration_error`, at most."""


class GeneralisationConfigError(ValueError):
    """A generalisation option is out of range."""


@dataclass(frozen=True)
class GeneralisationConfig:
    """Every option of `trendid evaluate-generalisation`."""

    sim: SimConfig = field(default_factory=SimConfig)
    """The base dataset (default 20 sessions x 45 grasps, 3 factories, 2 materials)."""
    train: TrainConfig = field(default_factory=TrainConfig)
    """Training of the ``trend`` model (``trend_cnn``: the same with inputs ``cnn``)."""
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    """Online Trend tracker."""
    shots: int = 5
    """M: labelled grasps of a held-out session before its first scored prediction."""
    seed: int = 0
    """Seed of the splits and of the scaling section's session order."""
    unseen_sessions: int = 4
    """Held-out sessions of the physics-variant and calibration splits."""
    variants: tuple[str, ...] = PHYSICS_VARIANTS
    """Physics variants of section 1 (`SimConfig.physics_variant`)."""
    calibration_error: float = 0.2
    """e of section 3: the relative calibration error (0.2: +-20 %)."""
    scaling_sessions: tuple[int, ...] = (6, 12, 18, 36, 72)
    """Training-set sizes of section 4 (a dataset of max + ``scaling_unseen`` sessions)."""
    scaling_unseen: int = 4
    """Held-out sessions of section 4."""
    tune_unseen: int = 2
    """Training sessions held out to pick ``volume_density_sat``'s filter noise."""
    smoke: bool = False
    """A smoke run (`quick`): says so in its report; its figures are not results."""

    def __post_init__(self) -> None:
        n = len(self.sim.materials) * self.sim.sessions_per_material
        if not 0 < self.unseen_sessions < n - 1:
            raise GeneralisationConfigError(f'unseen_sessions must be 1..{n - 2}, got {n}')
        if not 1 <= self.shots < self.sim.grasps_per_session:
            raise GeneralisationConfigError(
                f'shots must be 1..{self.sim.grasps_per_session - 1}, got {self.shots}'
            )
        unknown = sorted(set(self.variants) - set(PHYSICS_VARIANTS))
        if unknown:
            raise GeneralisationConfigError(
                f'unknown physics variants {unknown}; known: {list(PHYSICS_VARIANTS)}'
            )
        if not 0.0 < self.calibration_error < 1.0:
            raise GeneralisationConfigError(
                f'calibration_error must be in (0, 1), got {self.calibration_error}'
            )
        if not self.scaling_sessions or min(self.scaling_sessions) < 2:
            raise GeneralisationConfigError('scaling_sessions must be >= 2 each')
        if self.scaling_unseen < 1 or self.tune_unseen < 1:
            raise GeneralisationConfigError('scaling_unseen and tune_unseen must be >= 1')

    @property
    def perturbations(self) -> dict[str, tuple[float, float]]:
        """Name -> (footprint scale, floor shift in layer thicknesses) of section 3."""
        e = self.calibration_error
        pct = round(100 * e)
        return {
            f'footprint_x{1 - e:g}': (1.0 - e, 0.0),
            f'footprint_x{1 + e:g}': (1.0 + e, 0.0),
            f'floor_-{pct}pct': (1.0, -e),
            f'floor_+{pct}pct': (1.0, e),
        }

    def quick(self) -> GeneralisationConfig:
        """A smoke variant (8 sessions x 25 grasps, short training, inputs both)."""
        return replace(
            self,
            sim=replace(self.sim, sessions_per_material=4, grasps_per_session=25),
            train=replace(self.train.quick(), model=replace(self.train.model, inputs='both')),
            unseen_sessions=2,
            scaling_sessions=(4, 6),
            scaling_unseen=2,
            smoke=True,
        )


@dataclass
class Fitted:
    """The models and the density filter trained on one set of sessions."""

    trend: GraspModel
    """The ``trend`` model."""
    cnn: GraspModel | None
    """The ``trend_cnn`` model (None: not trained for this row)."""
    prior: DensityPrior
    """``volume_density_sat``'s population density and capacity."""
    density: DensityConfig
    """Its filter noise."""
    seconds: float
    """Wall time of the fit, s."""


def fit(cfg: GeneralisationConfig, fold: Fold, cnn: bool = True) -> Fitted:
    """Train ``trend`` (and ``trend_cnn``), fit ``volume_density_sat``: on the fold's training."""
    t0 = time.perf_counter()
    train = fold.train
    model = fold.model(cfg.train)
    cnn_model = None
    if cnn:
        cnn_model = fold.model(replace(cfg.train, model=replace(cfg.train.model, inputs='cnn')))
    unit = model.config.time_unit_s
    density = DensityConfig()
    if len(train) >= cfg.tune_unseen + 2:
        inner, held = inner_split(len(train), cfg.tune_unseen, cfg.seed)
        density, _ = pick_density(
            [train[i] for i in inner], [train[i] for i in held], DENSITY_SHAPE, cfg.shots, unit
        )
    prior = fit_density_prior(train, DENSITY_SHAPE)
    return Fitted(model, cnn_model, prior, density, time.perf_counter() - t0)


def _trend(model: GraspModel, cfg: GeneralisationConfig, unseen: Sequence[Session]) -> Predictions:
    cache = FeatureCache.of(model, unseen)
    return Predictions.concat(
        [
            run_prequential(lambda _u: TrendAdapter(cache, cfg.tracker), s, cfg.shots)
            for s in unseen
        ]
    )


def predictions(
    fitted: Fitted, cfg: GeneralisationConfig, unseen: Sequence[Session]
) -> dict[str, Predictions]:
    """Pooled prequential predictions of every method of `fitted` on the unseen sessions."""
    unit = fitted.trend.config.time_unit_s
    out = {'trend': _trend(fitted.trend, cfg, unseen)}
    if fitted.cnn is not None:
        out['trend_cnn'] = _trend(fitted.cnn, cfg, unseen)
    out['volume_density_sat'] = Predictions.concat(
        [
            run_prequential(
                lambda u: VolumeDensityAdapter.for_inputs(u, fitted.prior, fitted.density, unit),
                s,
                cfg.shots,
            )
            for s in unseen
        ]
    )
    return out


def _scores(preds: dict[str, Predictions]) -> dict[str, JsonValue]:
    return {name: asdict(p.scores()) for name, p in preds.items()}


def number(tree: JsonValue, *keys: str) -> float:
    """The number at ``tree[k0][k1]...`` of a report tree (TypeError if it is not one)."""
    for k in keys:
        if not isinstance(tree, dict):
            raise TypeError(f'report: {k!r} is not under a mapping')
        tree = tree[k]
    if not isinstance(tree, (int, float)):
        raise TypeError(f'report: {keys} is not a number')
    return float(tree)


def _mae(row: dict[str, JsonValue], method: str) -> float:
    return number(row, method, 'mae_g')


def _print_rows(title: str, rows: dict[str, dict[str, JsonValue]], out: TextIO) -> None:
    """One table: a row per entry, MAE / NLL / coverage90 of each method it has."""
    cols = [f'{SHORT[m]} {k}' for m in METHODS for k in ('MAE', 'NLL', 'c90')]
    table = Table(f'{title} ({", ".join(f"{v}: {k}" for k, v in SHORT.items())})', cols, out, 11)
    for name, row in rows.items():
        cells = []
        for m in METHODS:
            got = row.get(m)
            for k in ('mae_g', 'nll', 'coverage90'):
                cells.append(f'{got[k]:.3f}' if isinstance(got, dict) else '-')
        table.row(name, cells)


def split_of(cfg: GeneralisationConfig, harness: Harness, sim: SimConfig, unseen: int) -> Fold:
    """The section's one random split of the dataset ``sim``."""
    n = len(harness.dataset(sim))
    return harness.fold(sim, make_splits(n, unseen, 1, cfg.seed)[0])


def physics_variants(
    cfg: GeneralisationConfig, out: TextIO, harness: Harness
) -> dict[str, JsonValue]:
    """Section 1: each physics variant's own dataset, trend vs trend_cnn vs volume x density."""
    rows: dict[str, dict[str, JsonValue]] = {}
    for variant in cfg.variants:
        sim = replace(cfg.sim, physics_variant=variant)
        fold = split_of(cfg, harness, sim, cfg.unseen_sessions)
        fitted = fit(cfg, fold)
        row = _scores(predictions(fitted, cfg, fold.unseen))
        row['trend_over_cnn_mae'] = _mae(row, 'trend') / _mae(row, 'trend_cnn')
        row['inputs'] = fitted.trend.config.inputs
        row['train_sessions'] = len(fold.train)
        row['unseen_sessions'] = len(fold.unseen)
        row['seconds'] = fitted.seconds
        rows[variant] = row
        print(f'  physics {variant}: {fitted.seconds:.1f} s', file=out, flush=True)
    _print_rows('physics variants (trend: inputs as configured), M = shots', rows, out)
    return dict(rows)


def folds_of(data: Sequence[Session], key: str) -> dict[str, tuple[list[int], list[int]]]:
    """Value of a session fact (``factory``, ``condition``) -> (train, held-out) indices.

    The held-out sessions are those with that value, the training ones all others.
    """
    values = sorted({s.facts[key] for s in data})
    return {
        v: (
            [i for i, s in enumerate(data) if s.facts[key] != v],
            [i for i, s in enumerate(data) if s.facts[key] == v],
        )
        for v in values
    }


def _leave_one_out(
    cfg: GeneralisationConfig, harness: Harness, key: str, out: TextIO
) -> dict[str, JsonValue]:
    folds = folds_of(harness.dataset(cfg.sim), key)
    per_fold: dict[str, dict[str, JsonValue]] = {}
    pooled: dict[str, list[Predictions]] = {}
    for k, (value, (train_i, held)) in enumerate(folds.items()):
        fold = harness.fold(cfg.sim, Split(k, tuple(train_i), tuple(held), cfg.seed))
        fitted = fit(cfg, fold)
        preds = predictions(fitted, cfg, fold.unseen)
        for m, p in preds.items():
            pooled.setdefault(m, []).append(p)
        per_fold[f'{key}_{value}'] = {
            **_scores(preds),
            'train_sessions': len(fold.train),
            'unseen_sessions': len(held),
        }
        print(f'  leave out {key} {value}: {fitted.seconds:.1f} s', file=out, flush=True)
    size = max(1, round(float(np.mean([len(h) for _, h in folds.values()]))))
    inner = split_of(cfg, harness, cfg.sim, size)
    inside = _scores(predictions(fit(cfg, inner), cfg, inner.unseen))
    everything = _scores({m: Predictions.concat(ps) for m, ps in pooled.items()})
    _print_rows(
        f'leave one {key} out, M = shots',
        {**per_fold, 'pooled': everything, 'in_distribution': inside},
        out,
    )
    return {
        'folds': dict(per_fold),
        'pooled': everything,
        'in_distribution': {**inside, 'unseen_sessions': len(inner.unseen)},
        'trend_over_in_distribution_mae': _mae(everything, 'trend') / _mae(inside, 'trend'),
    }


def held_out(cfg: GeneralisationConfig, out: TextIO, harness: Harness) -> dict[str, JsonValue]:
    """Section 2: leave-one-factory-out and leave-one-condition-out beside in-distribution."""
    return {
        'factory': _leave_one_out(cfg, harness, 'factory', out),
        'condition': _leave_one_out(cfg, harness, 'condition', out),
    }


def layer_mm(session: Session) -> float:
    """floor_mm - median valid image depth: the material height the volume integrates, mm."""
    cal = session.calibration
    if cal is None:
        raise ValueError(f'session {session.name} has no cell calibration')
    return cal.floor_mm - float(np.nanmedian(session.images_mm))


def perturbed(session: Session, footprint: float, floor_layers: float) -> Session:
    """The session with its footprint scaled and its floor moved by layers x `layer_mm`."""
    cal = session.calibration
    if cal is None:
        raise ValueError(f'session {session.name} has no cell calibration')
    bad: CellCalibration = replace(
        cal,
        footprint_length_mm=cal.footprint_length_mm * footprint,
        footprint_width_mm=cal.footprint_width_mm * footprint,
        floor_mm=cal.floor_mm + floor_layers * layer_mm(session),
    )
    return replace(session, calibration=bad)


def calibration_error(
    cfg: GeneralisationConfig, out: TextIO, harness: Harness
) -> dict[str, JsonValue]:
    """Section 3: one model, the unseen sessions' calibration off by the configured error.

    A perturbation under which some image has no footprint volume (a floor set nearer than
    the surface) is refused as the node refuses such images (``image_volume``): its row holds
    the reason (``refused``) instead of scores, and it counts in no MAE change.
    """
    fold = split_of(cfg, harness, cfg.sim, cfg.unseen_sessions)
    fitted = fit(cfg, fold, cnn=False)
    unseen = fold.unseen
    reference = _scores(predictions(fitted, cfg, unseen))
    rows: dict[str, dict[str, JsonValue]] = {}
    refused: dict[str, JsonValue] = {}
    for name, (footprint, floor) in cfg.perturbations.items():
        try:
            shifted = [perturbed(s, footprint, floor) for s in unseen]
            row = _scores(predictions(fitted, cfg, shifted))
        except ModelInputError as e:
            refused[name] = {'refused': str(e)}
            print(f'  calibration {name}: refused, as the node refuses the images: {e}', file=out)
            continue
        for m in ('trend', 'volume_density_sat'):
            row[f'{m}_mae_change'] = _mae(row, m) / _mae(reference, m) - 1.0
        rows[name] = row
    _print_rows(
        f'calibration off by {cfg.calibration_error:g}, M = shots',
        {'true_calibration': reference, **rows},
        out,
    )
    worst = max((abs(number(r, 'trend_mae_change')) for r in rows.values()), default=math.nan)
    return {
        'reference': reference,
        'perturbed': {**rows, **refused},
        'max_abs_trend_mae_change': worst,
        'mean_layer_mm': float(np.mean([layer_mm(s) for s in unseen])),
    }


def data_scaling(cfg: GeneralisationConfig, out: TextIO, harness: Harness) -> dict[str, JsonValue]:
    """Section 4: online MAE against the number of training sessions, with and without V."""
    need = max(cfg.scaling_sessions) + cfg.scaling_unseen
    per_material = math.ceil(need / len(cfg.sim.materials))
    sim = replace(cfg.sim, sessions_per_material=per_material)
    split = split_of(cfg, harness, sim, cfg.scaling_unseen).split
    rest = split.train
    order = [rest[i] for i in np.random.default_rng(cfg.seed + 17).permutation(len(rest))]
    rows: dict[str, dict[str, JsonValue]] = {}
    for k in sorted(cfg.scaling_sessions):
        fold = harness.fold(sim, Split(k, tuple(order[:k]), split.unseen, cfg.seed))
        fitted = fit(cfg, fold)
        unseen = fold.unseen
        rows[str(k)] = {
            **_scores(predictions(fitted, cfg, unseen)),
            'inputs': fitted.trend.config.inputs,
            'seconds': fitted.seconds,
        }
        print(f'  scaling {k} sessions: {fitted.seconds:.1f} s', file=out, flush=True)
    _print_rows('data scaling (rows: training sessions), M = shots', rows, out)
    return {'rows': dict(rows), 'unseen_sessions': len(unseen)}


def _target(value: float, at_most: float) -> dict[str, JsonValue]:
    return {'value': value, 'at_most': at_most, 'met': bool(value <= at_most)}


def run_generalisation(
    cfg: GeneralisationConfig, out: TextIO, harness: Harness | None = None
) -> dict[str, JsonValue]:
    """Every section; the JSON report (keys in docs/INTERFACE.md, "Reports")."""
    harness = harness or Harness()
    if cfg.smoke:
        print('SMOKE RUN (--quick): checks that it runs; its figures are not results', file=out)
    timings: dict[str, float] = {}
    report: dict[str, JsonValue] = {'smoke_run': cfg.smoke, 'shots': cfg.shots}
    sections = (
        ('physics_variants', physics_variants),
        ('held_out', held_out),
        ('calibration', calibration_error),
        ('data_scaling', data_scaling),
    )
    start = time.perf_counter()
    for name, section in sections:
        t0 = time.perf_counter()
        report[name] = section(cfg, out, harness)
        timings[f'{name}_s'] = time.perf_counter() - t0
    timings['total_s'] = time.perf_counter() - start
    targets: dict[str, JsonValue] = {
        f'trend_over_cnn_mae.{v}': _target(
            number(report, 'physics_variants', v, 'trend_over_cnn_mae'), 1.0
        )
        for v in cfg.variants
    }
    targets['lofo_over_in_distribution_mae'] = _target(
        number(report, 'held_out', 'factory', 'trend_over_in_distribution_mae'), LOFO_TARGET
    )
    targets['calibration_max_abs_mae_change'] = _target(
        number(report, 'calibration', 'max_abs_trend_mae_change'), CALIBRATION_TARGET
    )
    report['targets'] = targets
    report['timings'] = dict(timings)
    report['machine'] = machine_info()
    report['config'] = asdict(cfg)
    return report
