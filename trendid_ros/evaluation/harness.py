"""The experiment harness: a world's sessions, held-out splits x trained models x scenarios.

Every experiment runs over `Fold` s: one split's training and unseen sessions and its trained
models, each training (config, base model, sessions) run once per fold and kept (`Fold.model`:
the one place the evaluation trains). `Harness.splits` gives the held-out splits of
`trendid evaluate`, which every simulated experiment shares; `Harness.fold` any other split
of a dataset (the generalisation's folds, the shape test's whole dataset). Split s of
`make_splits` holds out the sessions ``perm[s * u : (s + 1) * u]`` of one seeded permutation
of the session indices (u = unseen per split), so the unseen sets of different splits are
disjoint while there are enough sessions; beyond that the permutation is redrawn.
The scenarios over the folds: ``prequential`` and ``closed_loop`` (`experiment`,
`trendid evaluate`), ``lot_changes`` (`lot_changes`), ``fleet_cold_start``
(`fleet_cold_start`), ``generalisation`` (`generalisation`), ``spread`` (`spread`), and
``promotion`` (`promotion`: recorded lots, two given checkpoints, no split).

The world (`World`) says which simulator builds the datasets, which environment a dataset
session is, and the cells a closed loop grasps in: the one seam for another world with
`core.sim.SimCell`'s cycle (observe an image, grasp at a depth, weigh): the MuJoCo world's is
`evaluation.world_backend.mujoco_world`. A world without a closed-form oracle (``no_oracle``)
scores no ``physics_oracle`` (NaN in the tables, null in the report, the reason beside).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from trendid_ros.core.model import GraspModel, TrainConfig, select_and_train
from trendid_ros.core.session import Session
from trendid_ros.core.sim import LATENT_NAMES, SimConfig, generate_dataset, session_plans
from trendid_ros.evaluation.baselines import OracleCell
from trendid_ros.evaluation.closed_loop import Cell
from trendid_ros.evaluation.config import EvalConfig
from trendid_ros.evaluation.lot_envs import Environment, plan_environment
from trendid_ros.evaluation.report import JsonValue
from trendid_ros.evaluation.tuning import inner_split


@dataclass(frozen=True)
class Split:
    """One held-out split of a dataset's sessions."""

    index: int
    """Position of this split in the experiment (0-based)."""
    train: tuple[int, ...]
    """Indices of the training sessions, ascending."""
    unseen: tuple[int, ...]
    """Indices of the held-out (unseen) sessions, ascending."""
    seed: int
    """Seed of everything random in this split (training, estimation, closed loop)."""


def make_splits(n_sessions: int, n_unseen: int, n_splits: int, seed: int) -> list[Split]:
    """`n_splits` held-out splits with `n_unseen` unseen sessions each, disjoint where possible."""
    if not 0 < n_unseen < n_sessions:
        raise ValueError(
            f'need 0 < unseen sessions per split < sessions, got {n_unseen} of {n_sessions}'
        )
    if n_splits < 1:
        raise ValueError(f'need at least one split, got {n_splits}')
    rng = np.random.default_rng(seed)
    per_perm = n_sessions // n_unseen
    splits: list[Split] = []
    perm = rng.permutation(n_sessions)
    for s in range(n_splits):
        k = s % per_perm
        if s > 0 and k == 0:
            perm = rng.permutation(n_sessions)
        unseen = sorted(int(i) for i in perm[k * n_unseen : (k + 1) * n_unseen])
        train = tuple(i for i in range(n_sessions) if i not in unseen)
        splits.append(Split(s, train, tuple(unseen), seed * 1000 + s))
    return splits


class WorldCell(Cell, OracleCell, Protocol):
    """A world's cell: the closed loop's cycle (observe, grasp) and the physics oracle's view."""


def _sim_cell(env: Environment, sim: SimConfig) -> WorldCell:
    return env.cell(sim)


def _sim_environment(sim: SimConfig, index: int) -> Environment:
    return plan_environment(session_plans(sim)[index])


@dataclass(frozen=True)
class World:
    """Which simulator builds the experiments' datasets and closed-loop cells."""

    dataset: Callable[[SimConfig], list[Session]] = generate_dataset
    """The recorded sessions of a dataset config."""
    cell: Callable[[Environment, SimConfig], Cell] = _sim_cell
    """A fresh cell of an environment (a lot), its first grasp next; an `OracleCell` too
    unless ``no_oracle``."""
    environment: Callable[[SimConfig, int], Environment] = _sim_environment
    """The environment (factory, material, condition, seed, date) of the dataset's session i."""
    latent_names: tuple[str, ...] = LATENT_NAMES
    """Names of the sessions' true latent factors, in column order (the report's
    ``latent_r2`` keys)."""
    name: str = 'closed-form simulator (core.sim)'
    """What the world is, for the report (a world file: its name, path and digest)."""
    no_oracle: str = ''
    """Why this world has no physics oracle (no closed-form E[w] and noise); '': it has one."""
    noise_floor: Callable[[Sequence[Session]], dict[str, JsonValue]] | None = None
    """The measured noise floor on these (unseen) sessions, where there is no oracle (the
    report's ``world.noise_floor``); None: not measured."""


SIMULATOR = World()
"""The project's simulator (`core.sim`)."""


class Fold:
    """One split's sessions and the models trained on them, each training run once."""

    def __init__(
        self, world: World, split: Split, data: Sequence[Session], progress: bool = False
    ) -> None:
        self.world = world
        """The world the sessions come from."""
        self.split = split
        """Which sessions train and which stay unseen; its seed."""
        self.train = [data[i] for i in split.train]
        """The training sessions."""
        self.unseen = [data[i] for i in split.unseen]
        """The unseen sessions."""
        self._progress = progress
        self._models: dict[tuple[TrainConfig, int, tuple[int, ...] | None], GraspModel] = {}

    def model(
        self,
        tc: TrainConfig,
        base: GraspModel | None = None,
        sessions: Sequence[int] | None = None,
    ) -> GraspModel:
        """`select_and_train` on the training sessions (or those indices), once per fold."""
        key = (tc, id(base), None if sessions is None else tuple(sessions))
        if key not in self._models:
            train = self.train if sessions is None else [self.train[i] for i in sessions]
            self._models[key] = select_and_train(train, tc, base=base, progress=self._progress)
        return self._models[key]

    def trend(self, tc: TrainConfig) -> GraspModel:
        """The fold's Trend model: ``tc`` with the split's seed."""
        return self.model(replace(tc, seed=self.split.seed))

    def base(
        self, tc: TrainConfig, model: GraspModel, sessions: Sequence[int] | None = None
    ) -> GraspModel:
        """The no-trend base model (trend_dim = 0) over ``model``'s frozen F."""
        return self.model(replace(tc, model=replace(tc.model, trend_dim=0)), model, sessions)

    def inner(
        self, tc: TrainConfig, held_out: int, with_base: bool = True
    ) -> tuple[GraspModel, GraspModel | None, list[Session], list[Session]]:
        """Models for picking hyperparameters: trained on an inner split of the training sessions.

        (Trend model, its base or None, the inner training sessions, the held-out ones); the
        inner split and training seeded by the split's seed (training: seed + 1000).
        """
        inner, held = inner_split(len(self.train), held_out, self.split.seed)
        itc = replace(tc, seed=self.split.seed + 1000)
        model = self.model(itc, sessions=inner)
        base = self.base(itc, model, inner) if with_base else None
        return model, base, [self.train[i] for i in inner], [self.train[i] for i in held]

    def cell(self, env: Environment, sim: SimConfig) -> Cell:
        """A fresh cell of the environment in this fold's world."""
        return self.world.cell(env, sim)


class Harness:
    """Datasets and folds of one run, each built once (module docstring)."""

    def __init__(self, world: World = SIMULATOR, progress: bool = False) -> None:
        self.world = world
        """Where the sessions and cells come from."""
        self._progress = progress
        self._data: dict[SimConfig, list[Session]] = {}
        self._folds: dict[tuple[SimConfig, Split], Fold] = {}

    def dataset(self, sim: SimConfig) -> list[Session]:
        """The world's sessions of a dataset config."""
        if sim not in self._data:
            self._data[sim] = self.world.dataset(sim)
        return self._data[sim]

    def fold(self, sim: SimConfig, split: Split) -> Fold:
        """A split of the dataset ``sim``, with its models."""
        key = (sim, split)
        if key not in self._folds:
            self._folds[key] = Fold(self.world, split, self.dataset(sim), self._progress)
        return self._folds[key]

    def splits(self, ec: EvalConfig, count: int | None = None) -> list[Fold]:
        """The held-out splits of `trendid evaluate` (the first ``count``): the split loop."""
        n = len(self.dataset(ec.sim))
        splits = make_splits(n, ec.unseen_per_split, ec.splits, ec.seed)
        return [self.fold(ec.sim, s) for s in splits[:count]]
