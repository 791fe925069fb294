"""The prequential protocol never uses a label before predicting it; model-free baselines."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from trendid_ros.core.metrics import FloatArray
from trendid_ros.core.session import Grasp, Session
from trendid_ros.core.sim import SimConfig, generate_dataset, noise_std_g, session_cell
from trendid_ros.evaluation.baselines import CellOracle, SessionOracle, best_fixed_depth
from trendid_ros.evaluation.closed_loop import (
    FixedDepthPolicy,
    PredictivePolicy,
    run_closed_loop,
)
from trendid_ros.evaluation.prequential import (
    MethodFactory,
    Predictions,
    Query,
    Unlabelled,
    run_hindsight,
    run_prequential,
)

CFG = SimConfig(seed=5, sessions_per_material=2, grasps_per_session=30)


@pytest.fixture(scope='module')
def sessions() -> list[Session]:
    return generate_dataset(CFG)


class RunningMean:
    """Predicts the mean of the labels learned so far (std of them + 1)."""

    def __init__(self, inputs: Unlabelled) -> None:
        self._seen: list[float] = []

    def predict(self, query: Query) -> tuple[FloatArray, FloatArray]:
        m = float(np.mean(self._seen)) if self._seen else 0.0
        s = float(np.std(self._seen)) + 1.0 if self._seen else 1.0
        return np.full(len(query.depths_mm), m), np.full(len(query.depths_mm), s)

    def learn(self, grasps: Sequence[Grasp]) -> None:
        self._seen.extend(g.weight_g for g in grasps)


def leaky_factory(session: Session) -> MethodFactory:
    """A cheat: peeks at the current label through a closure over the full session."""

    class Leaky(RunningMean):
        def predict(self, query: Query) -> tuple[FloatArray, FloatArray]:
            mu, s = super().predict(query)
            return mu + 1e-3 * session.weights_g[query.index], s

    return Leaky


def with_labels_from(session: Session, k: int, rng: np.random.Generator) -> Session:
    """The session with the labels of grasps k.. replaced by random values."""
    w = session.weights_g.copy()
    w[k:] = rng.uniform(0.0, 20.0, size=len(w) - k)
    return Session(session.name, session.images_mm, session.depths_mm, w, session.times_s)


def label_leaks(make: MethodFactory | None, session: Session, shots: int) -> bool:
    """True if some prediction i changes when labels i.. are changed (it used a label >= i)."""
    rng = np.random.default_rng(0)
    for k in range(shots, len(session)):
        changed = with_labels_from(session, k, rng)
        a = run_prequential(make or leaky_factory(session), session, shots)
        b = run_prequential(make or leaky_factory(changed), changed, shots)
        j = k - shots
        if not (np.array_equal(a.mu[: j + 1], b.mu[: j + 1])):
            return True
        if not np.array_equal(a.sigma[: j + 1], b.sigma[: j + 1]):
            return True
    return False


def test_prequential_predicts_before_learning(sessions: list[Session]) -> None:
    s = sessions[0]
    p = run_prequential(RunningMean, s, shots=5)
    assert list(p.index) == list(range(5, len(s)))
    np.testing.assert_array_equal(p.y, s.weights_g[5:])
    # prediction of grasp i is the mean of labels 0..i-1, exactly
    for j, i in enumerate(p.index):
        assert p.mu[j] == pytest.approx(np.mean(s.weights_g[:i]), abs=1e-12)


def test_leak_check_passes_honest_and_catches_a_cheat(sessions: list[Session]) -> None:
    s = sessions[1]
    assert not label_leaks(RunningMean, s, shots=3)
    assert label_leaks(None, s, shots=3)


def test_hindsight_learns_everything_first(sessions: list[Session]) -> None:
    s = sessions[0]
    p = run_hindsight(RunningMean, s, shots=5)
    np.testing.assert_allclose(p.mu, np.mean(s.weights_g), rtol=0, atol=1e-12)


def test_bad_shots_is_a_clear_error(sessions: list[Session]) -> None:
    with pytest.raises(ValueError, match='cannot score after 30 shots'):
        run_prequential(RunningMean, sessions[0], shots=30)


def test_physics_oracle_has_nominal_coverage() -> None:
    data = generate_dataset(SimConfig(seed=11, grasps_per_session=60))  # 1200 grasps
    parts = [
        run_prequential(lambda u: SessionOracle(u, lambda e: noise_std_g(e, CFG)), s, 0)
        for s in data
    ]
    scores = Predictions.concat(parts).scores()
    # binomial std of a 90% coverage over 1200 grasps: 0.0087; the sim clips w >= 0
    assert 0.87 <= scores.coverage90 <= 0.93, scores
    # MAE of a Gaussian with the true std: E|e| = sqrt(2/pi) sigma
    sig = np.concatenate(
        [noise_std_g(s.expected_g, CFG) for s in data if s.expected_g is not None]
    )
    assert scores.mae_g == pytest.approx(np.sqrt(2 / np.pi) * sig.mean(), rel=0.08)


def test_closed_loop_oracle_beats_a_bad_fixed_depth(sessions: list[Session]) -> None:
    candidates = np.linspace(CFG.depth_min_mm, CFG.depth_max_mm, 9)
    target, tol = CFG.target_weight_g, CFG.tolerance_g

    def choose(depths: FloatArray, mu: FloatArray, sigma: FloatArray) -> int:
        return int(np.argmin(np.abs(mu - target) / sigma))

    cell = session_cell(CFG, 1)  # an environment that reaches the target (max 14 g)
    oracle = run_closed_loop(
        cell, PredictivePolicy(CellOracle(cell), choose), candidates, 30, target, tol, warmup=2
    )
    shallow = run_closed_loop(
        session_cell(CFG, 0), FixedDepthPolicy(0), candidates, 30, target, tol, warmup=2
    )
    assert np.all(shallow.depths_mm == candidates[0])
    assert oracle.success_rate >= shallow.success_rate + 0.3
    assert len(oracle.weights_g) == 30
    k = best_fixed_depth(sessions, candidates, target, tol, min_count=2)
    assert 0 <= k < len(candidates)
