"""The prequential protocol: every scored grasp is predicted before its label is seen.

A method is a factory ``Unlabelled -> Adapter``: it sees a session without its weights and
learns labels only through ``Adapter.learn``. On an unseen session of N grasps with M shots:

1. ``learn(grasps[0:M])`` (the few-shot fit),
2. for i = M..N-1: ``predict(query_i)`` is recorded, then ``learn([grasp_i])`` (online update).

`frozen` turns a method into its pure few-shot form (it ignores every grasp after the shots).

The hindsight floor instead learns all N grasps first and then predicts i = M..N-1.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.metrics import FloatArray, Scores
from trendid_ros.core.session import Grasp, ImageArray, Session


@dataclass(frozen=True)
class Query:
    """The inputs of one upcoming grasp: everything known before it is weighed."""

    index: int
    """Position of the grasp in its session (or closed-loop run)."""
    image_mm: ImageArray
    """(H, W) depth image of the grasp region, mm, NaN = invalid."""
    t_s: float
    """Time of the grasp, seconds."""
    depths_mm: FloatArray
    """(K,) insertion depths to predict for, mm (prequential: the executed depth alone)."""


class Adapter(Protocol):
    """A method's state in one environment: predicts grasps, learns from labelled ones."""

    def predict(self, query: Query) -> tuple[FloatArray, FloatArray]:
        """Mean and std (K,) of the grasped weight, grams, at ``query.depths_mm``."""
        ...

    def learn(self, grasps: Sequence[Grasp]) -> None:
        """Take labelled grasps in time order (several at once: a few-shot batch)."""
        ...


@dataclass(frozen=True)
class Unlabelled:
    """A session without its weights: all a method may know before any grasp is weighed."""

    name: str
    """Session name."""
    facts: dict[str, str]
    """Session facts (factory, material, date, seed)."""
    images_mm: ImageArray
    """(N, H, W) depth images, mm."""
    depths_mm: FloatArray
    """(N,) executed insertion depths, mm."""
    times_s: FloatArray
    """(N,) grasp times, seconds."""
    latent: FloatArray | None
    """(N, L) true latent state (simulated sessions; the physics oracle's input)."""
    expected_g: FloatArray | None
    """(N,) physically expected weight at the executed depth (the physics oracle's mean)."""
    calibration: CellCalibration | None = None
    """The environment's cell calibration (what a cell knows before its first grasp)."""

    @staticmethod
    def of(session: Session) -> Unlabelled:
        """The session with its weights left out."""
        return Unlabelled(
            session.name,
            dict(session.facts),
            session.images_mm,
            session.depths_mm,
            session.times_s,
            session.latent,
            session.expected_g,
            session.calibration,
        )

    def query(self, i: int) -> Query:
        """Query of grasp i at its executed depth."""
        return Query(i, self.images_mm[i], float(self.times_s[i]), self.depths_mm[i : i + 1])


IntArray = npt.NDArray[np.int64]

MethodFactory = Callable[[Unlabelled], Adapter]
"""Builds a method's adapter for one environment."""


class FrozenAfterShots:
    """An adapter that learns its first batch (the shots) and nothing after: pure few-shot."""

    def __init__(self, adapter: Adapter) -> None:
        self._adapter = adapter
        self._learned = False

    def predict(self, query: Query) -> tuple[FloatArray, FloatArray]:
        """The wrapped adapter's prediction."""
        return self._adapter.predict(query)

    def learn(self, grasps: Sequence[Grasp]) -> None:
        """Pass on the first batch only."""
        if not self._learned:
            self._adapter.learn(grasps)
            self._learned = True


def frozen(factory: MethodFactory) -> MethodFactory:
    """The method adapted on the shots only (`FrozenAfterShots`)."""
    return lambda inputs: FrozenAfterShots(factory(inputs))


@dataclass(frozen=True)
class Predictions:
    """Scored predictions of one method on one session."""

    index: IntArray
    """(n,) grasp indices that were scored."""
    y: FloatArray
    """(n,) labels, grams."""
    mu: FloatArray
    """(n,) predicted means, grams."""
    sigma: FloatArray
    """(n,) predicted standard deviations, grams."""

    def scores(self) -> Scores:
        """MAE, NLL and 90% coverage of these predictions."""
        return Scores.of(self.y, self.mu, self.sigma)

    @staticmethod
    def concat(parts: Sequence[Predictions]) -> Predictions:
        """All grasps of several sessions pooled."""
        return Predictions(
            np.concatenate([p.index for p in parts]),
            np.concatenate([p.y for p in parts]),
            np.concatenate([p.mu for p in parts]),
            np.concatenate([p.sigma for p in parts]),
        )


def _check_shots(session: Session, shots: int) -> None:
    if not 0 <= shots < len(session):
        raise ValueError(
            f'session {session.name} has {len(session)} grasps: cannot score after {shots} shots'
        )


def _one(query: Query, out: tuple[FloatArray, FloatArray]) -> tuple[float, float]:
    mu, sigma = (np.asarray(a, dtype=np.float64).reshape(-1) for a in out)
    if mu.shape != (1,) or sigma.shape != (1,):
        raise ValueError(f'adapter returned {mu.shape}/{sigma.shape} for one depth')
    return float(mu[0]), float(sigma[0])


def run_prequential(factory: MethodFactory, session: Session, shots: int) -> Predictions:
    """Few-shot fit on grasps 0..M-1, then predict-then-learn each grasp M..N-1."""
    return _predictions(factory, session, shots, online=True)


def run_hindsight(factory: MethodFactory, session: Session, shots: int) -> Predictions:
    """Learn the whole session first, then predict grasps M..N-1 (the method's floor)."""
    return _predictions(factory, session, shots, online=False)


def _predictions(
    factory: MethodFactory, session: Session, shots: int, online: bool
) -> Predictions:
    """Grasps M..N-1 predicted: ``online`` after M, each learnt once predicted; else after all."""
    _check_shots(session, shots)
    inputs = Unlabelled.of(session)
    adapter = factory(inputs)
    first = shots if online else len(session)
    if first:
        adapter.learn([session.grasp(i) for i in range(first)])
    n = len(session) - shots
    mu, sigma = np.empty(n), np.empty(n)
    for j, i in enumerate(range(shots, len(session))):
        q = inputs.query(i)
        mu[j], sigma[j] = _one(q, adapter.predict(q))
        if online:
            adapter.learn([session.grasp(i)])
    index = np.arange(shots, len(session))
    return Predictions(index, session.weights_g[shots:].astype(np.float64), mu, sigma)
