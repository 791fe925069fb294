"""The settle rule of a continuous load cell, against the simulated load cell's ground truth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trendid_ros.core.scale import (
    SettleConfig,
    SettleConfigError,
    SettledStepDetector,
    StepEvent,
    StepKind,
)
from trendid_ros.core.sim.load_cell import LoadCell, LoadCellConfig

STEP_TOLERANCE_G = 0.3
"""Largest error of a detected grasp weight against the simulated mass (the residual
ring-down and noise inside the settle band; measured up to 0.22 g at 10 Hz)."""


def _run(cell: LoadCell, det: SettledStepDetector, until_s: float) -> list[StepEvent]:
    events = []
    for t, g in zip(*cell.read_until(until_s), strict=True):
        e = det.add(float(t), float(g))
        if e is not None:
            events.append(e)
    return events


def _simulate(
    cfg: LoadCellConfig, grasps: int, seed: int, empty_every: int = 0
) -> tuple[LoadCell, list[StepEvent]]:
    """Grasps of 5-30 g every 3 s + Exp(1 s), the bin emptied after every empty_every-th."""
    cell = LoadCell(cfg, seed=seed)
    rng = np.random.default_rng(seed + 1)
    det = SettledStepDetector()
    events: list[StepEvent] = []
    t = 1.0
    for i in range(grasps):
        cell.place(t, float(rng.uniform(5.0, 30.0)))
        if empty_every and i % empty_every == empty_every - 1:
            cell.place(t + 2.5, -cell.content_g())
            t += 3.0  # emptying a full bin rings for longer
        t += 3.0 + float(rng.exponential(1.0))
        events += _run(cell, det, t - 0.01)
    assert det.report.samples == math.floor((t - 0.01) * cfg.rate_hz) + 1  # every sample
    return cell, events


@pytest.mark.parametrize(
    ('rate_hz', 'noise_g', 'drift_g_per_s', 'grasps'),
    [(10.0, 0.03, 0.002, 120), (100.0, 0.03, 0.05, 120), (1000.0, 0.3, 0.02, 40)],
)
def test_detector_recovers_the_simulated_grasp_weights(
    rate_hz: float, noise_g: float, drift_g_per_s: float, grasps: int
) -> None:
    """10-1000 Hz, noise, vibration, overshoot and drift: each grasp's mass, once, within 0.3 g."""
    cfg = LoadCellConfig(rate_hz=rate_hz, noise_g=noise_g, drift_g_per_s=drift_g_per_s)
    cell, events = _simulate(cfg, grasps, seed=int(rate_hz), empty_every=25)
    placed = [p for p in cell.placements if p.grams > 0]
    found = [e for e in events if e.kind is StepKind.GRASP]
    assert len(found) == len(placed) == grasps
    for e, p in zip(found, placed, strict=True):
        assert p.t_s <= e.onset_s < p.t_s + 0.2  # the onset is the placement
        assert abs(e.step_g - p.grams) <= STEP_TOLERANCE_G, (e, p)
    emptied = [p for p in cell.placements if p.grams < 0]
    negatives = [e for e in events if e.kind is StepKind.NEGATIVE]
    assert len(negatives) == len(emptied) == grasps // 25
    for e, p in zip(negatives, emptied, strict=True):
        assert e.step_g == pytest.approx(p.grams, abs=STEP_TOLERANCE_G)
    counts = {k: n for k, n in cell_counts(events).items() if n}
    assert counts == {'baseline': 1, 'grasp': grasps, 'negative': grasps // 25}
    # The first level is the tare (the empty bin), not a grasp.
    assert events[0].kind is StepKind.BASELINE
    assert events[0].level_g == pytest.approx(cfg.tare_g, abs=0.1)


def cell_counts(events: list[StepEvent]) -> dict[str, int]:
    out = dict.fromkeys((k.value for k in StepKind), 0)
    for e in events:
        out[e.kind.value] += 1
    return out


def test_unsettled_and_negative_steps_are_counted_and_never_label_a_grasp() -> None:
    """A knock that rings past max_unsettled_s: counted once, and what lands meanwhile is lost.

    Timeline (100 Hz): tare, grasp 12 g; a 2 g burst for 8 s, during which 9 g land (the
    reading never settles: unsettled, then a new baseline, never a 9 g step); a grasp of
    15 g; half the bin taken off (negative); a grasp of 20 g.
    """
    cfg = LoadCellConfig(rate_hz=100.0)
    cell = LoadCell(cfg, seed=7)
    det = SettledStepDetector()
    events = _run(cell, det, 2.0)
    cell.place(2.0, 12.0)
    events += _run(cell, det, 6.0)
    cell.disturb(6.0, 8.0, 2.0)
    cell.place(7.0, 9.0)
    events += _run(cell, det, 17.0)
    cell.place(17.0, 15.0)
    events += _run(cell, det, 21.0)
    cell.place(21.0, -18.0)
    events += _run(cell, det, 25.0)
    cell.place(25.0, 20.0)
    events += _run(cell, det, 29.0)
    kinds = [e.kind for e in events]
    assert kinds == [
        StepKind.BASELINE,
        StepKind.GRASP,
        StepKind.UNSETTLED,
        StepKind.BASELINE,
        StepKind.GRASP,
        StepKind.NEGATIVE,
        StepKind.GRASP,
    ]
    grasps = [e.step_g for e in events if e.kind is StepKind.GRASP]
    np.testing.assert_allclose(grasps, [12.0, 15.0, 20.0], atol=STEP_TOLERANCE_G)
    unsettled = events[2]
    assert unsettled.onset_s == pytest.approx(6.0, abs=0.1)
    assert unsettled.t_s - unsettled.onset_s == pytest.approx(5.0, abs=0.02)  # max_unsettled_s
    assert events[5].step_g == pytest.approx(-18.0, abs=STEP_TOLERANCE_G)
    assert det.report.events[StepKind.UNSETTLED] == 1
    assert det.report.events[StepKind.NEGATIVE] == 1


def test_slow_drift_moves_the_level_not_a_step() -> None:
    """An hour's idle drift of 36 g (10 mg/s) at 50 Hz: no event but the tare; level follows."""
    cfg = LoadCellConfig(rate_hz=50.0, drift_g_per_s=0.01)
    cell = LoadCell(cfg, seed=3)
    det = SettledStepDetector()
    events = _run(cell, det, 3600.0)
    assert [e.kind for e in events] == [StepKind.BASELINE]
    assert det.level_g == pytest.approx(cfg.tare_g + 36.0, abs=0.1)
    cell.place(3600.5, 10.0)
    (step,) = _run(cell, det, 3605.0)
    assert step.kind is StepKind.GRASP and step.step_g == pytest.approx(10.0, abs=0.3)


def test_refused_samples_are_counted() -> None:
    det = SettledStepDetector()
    assert det.add(0.0, 5.0) is None
    nan = det.add(0.01, math.nan)
    back = det.add(-1.0, 5.0)
    assert nan is not None and nan.kind is StepKind.NOT_FINITE
    assert back is not None and back.kind is StepKind.TIME_BACKWARDS
    assert det.report.samples == 3
    events = det.report.events
    assert events[StepKind.NOT_FINITE] == events[StepKind.TIME_BACKWARDS] == 1


@pytest.mark.parametrize(
    ('field', 'value'),
    [('tolerance_g', 0.0), ('min_step_g', 0.4), ('filter_s', 0.3), ('max_unsettled_s', 0.2)],
)
def test_settle_config_is_checked(field: str, value: float) -> None:
    with pytest.raises(SettleConfigError, match=field):
        SettleConfig(**{field: value})


steps = st.lists(
    st.tuples(
        st.floats(1.5, 200.0) | st.floats(-200.0, -1.5),  # step, g (|step| >= min_step + margin)
        st.floats(0.0, 3.0),  # extra time on the new level, s
    ),
    max_size=12,
)


@settings(max_examples=150, deadline=None)
@given(steps, st.floats(10.0, 1000.0), st.floats(0.0, 0.2), st.floats(0.0, 1000.0), st.integers())
def test_bounded_noise_steps_are_each_found_once_within_the_noise(
    plan: list[tuple[float, float]], rate_hz: float, noise_g: float, tare_g: float, seed: int
) -> None:
    """Ideal steps with uniform noise within +-noise_g (2 noise_g < tolerance), any rate.

    Each level lasts settle_s + filter_s + 3 samples + extra: every step is found exactly once,
    of its sign's kind, its size within 2 noise_g, its onset within filter_s and a sample of
    the jump.
    """
    cfg = SettleConfig()
    rng = np.random.default_rng(seed % 2**32)
    dt = 1.0 / rate_hz
    hold = cfg.settle_s + cfg.filter_s + 3 * dt
    det = SettledStepDetector(cfg)
    t, level = 0.0, tare_g
    events: list[StepEvent] = []
    jumps: list[float] = []
    n = 0
    for step, extra in [(0.0, 0.0), *plan]:
        level += step
        jumps.append(t)
        end = t + hold + extra
        while t < end:
            e = det.add(t, level + float(rng.uniform(-noise_g, noise_g)))
            if e is not None:
                events.append(e)
            t += dt
            n += 1
    assert events[0].kind is StepKind.BASELINE
    assert events[0].level_g == pytest.approx(tare_g, abs=noise_g + 1e-9)
    rest = events[1:]
    assert [e.kind for e in rest] == [
        StepKind.GRASP if s > 0 else StepKind.NEGATIVE for s, _ in plan
    ]
    for e, (s, _), jump in zip(rest, plan, jumps[1:], strict=True):
        assert abs(e.step_g - s) <= 2 * noise_g + 1e-9
        assert jump <= e.onset_s <= jump + cfg.filter_s + dt + 1e-9
    assert det.report.samples == n
