"""A continuous load cell's stream of readings -> the weight of each grasp: the settled step.

A scale that publishes its reading continuously (10-1000 Hz, with noise, vibration and slow
drift) gives a grasp's weight as a step between two settled levels. Samples ``(t, grams)``
come in time order (``t``: the sample's header stamp, or its arrival where it has none)::

    filtered   x_f(t) = mean of the readings in (t - filter_s, t]
    stable at t  <=>  the window [t - settle_s, t] is covered by samples (none missing for
                      longer than max_gap_s) and max x_f - min x_f <= tolerance_g in it
    level      L = mean of the readings of the stable window

The first stable window is the tare (``BASELINE``: the empty bin, whatever it weighs). While
settled, L follows the stable window, so slow drift (well under tolerance_g per settle_s)
moves the level, not a step. The reading leaves the level when ``|x_f - L| > tolerance_g``
(the onset); the step is measured from L as it was ``onset_guard_s`` before the onset (the
first instants of a rise, still within the tolerance, do not bias it). The next stable window
gives the new level L' and ``step = L' - L``:

- ``step >= min_step_g``: ``GRASP``, the weight of one grasp (the only kind that labels one);
- ``step <= -min_step_g``: ``NEGATIVE`` (material removed: the bin emptied, a piece fell off,
  the scale tared);
- otherwise ``SMALL`` (a knock that settled back);
- a motion that has not settled ``max_unsettled_s`` after its onset: ``UNSETTLED`` (once);
  the next stable level is a new ``BASELINE``, never a step (it may hold several grasps).

Every sample is counted, and every event by kind (:class:`ScaleReport`). Pure and
deterministic: no clocks, no threads, O(1) amortised per sample.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Literal

ScaleMode = Literal['per_grasp', 'stream']
"""How the scale publishes: ``per_grasp``: one message per grasp, the grasp's weight;
``stream``: its reading continuously, each grasp a settled step (:class:`SettledStepDetector`)."""

SCALE_MODES: tuple[ScaleMode, ...] = ('per_grasp', 'stream')
"""Every :data:`ScaleMode`."""


class SettleConfigError(ValueError):
    """A settle-rule setting out of range."""


@dataclass(frozen=True)
class SettleConfig:
    """The settle rule of a load cell stream (module docstring); defaults for food grasps."""

    tolerance_g: float = 0.5
    """Band the filtered reading must stay within (max - min) for it to be stable, g. Above the
    filtered noise and vibration's peak to peak (about 6 sigma of the filtered reading)."""
    settle_s: float = 0.3
    """How long the reading must stay within the band, s."""
    min_step_g: float = 1.0
    """Smallest settled change that is a grasp (or, negative, material removed), g."""
    filter_s: float = 0.05
    """Moving-average window applied before the band test, s (0: none; one sample is always
    taken, so a 10 Hz stream is not averaged with 0.05)."""
    max_unsettled_s: float = 5.0
    """A change not settled this long after its onset is ``UNSETTLED``, s."""
    onset_guard_s: float = 0.05
    """The step is measured from the level as it was this long before the onset, s."""
    max_gap_s: float = 0.5
    """Samples further apart than this break the window (no stability claimed across), s."""

    def __post_init__(self) -> None:
        checks = {
            'tolerance_g': self.tolerance_g > 0,
            'settle_s': self.settle_s > 0,
            'min_step_g': self.min_step_g > self.tolerance_g,
            'filter_s': 0 <= self.filter_s < self.settle_s,
            'max_unsettled_s': self.max_unsettled_s > self.settle_s,
            'onset_guard_s': self.onset_guard_s >= 0,
            'max_gap_s': self.max_gap_s > 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise SettleConfigError(
                    f'SettleConfig.{name} = {getattr(self, name)} out of range: need '
                    'tolerance_g > 0, settle_s > 0, min_step_g > tolerance_g, '
                    '0 <= filter_s < settle_s, max_unsettled_s > settle_s, onset_guard_s >= 0, '
                    'max_gap_s > 0'
                )


class StepKind(enum.Enum):
    """What a settled level (or a sample) turned out to be."""

    GRASP = 'grasp'
    """A positive settled step >= min_step_g: one grasp's weight."""
    BASELINE = 'baseline'
    """The tare: the first stable level, or the first after an unsettled motion."""
    NEGATIVE = 'negative'
    """A settled step <= -min_step_g: material removed (never labels a grasp)."""
    SMALL = 'small'
    """A settled change smaller than min_step_g either way."""
    UNSETTLED = 'unsettled'
    """A motion that did not settle within max_unsettled_s."""
    NOT_FINITE = 'not_finite'
    """A sample with a NaN or infinite time or reading (ignored)."""
    TIME_BACKWARDS = 'time_backwards'
    """A sample earlier than the previous one (ignored)."""


REJECTED_STEPS = (StepKind.NEGATIVE, StepKind.SMALL, StepKind.UNSETTLED)
"""Step kinds that a caller counts as a rejected weight (BASELINE is the tare, not a fault)."""


@dataclass(frozen=True)
class StepEvent:
    """A settled level, an unsettled motion, or a refused sample."""

    kind: StepKind
    """What it is."""
    t_s: float
    """Time of the sample that decided it (the step is known from then), s."""
    step_g: float
    """New level minus the level before the onset, g (NaN: BASELINE, UNSETTLED, refused)."""
    level_g: float
    """Settled level after it, g (the level before, for UNSETTLED; NaN for a refused sample)."""
    onset_s: float
    """When the reading left the previous level, s (= t_s for BASELINE and refused samples)."""


@dataclass
class ScaleReport:
    """Counts of a detector."""

    samples: int = 0
    """Samples fed."""
    events: dict[StepKind, int] = field(default_factory=lambda: dict.fromkeys(StepKind, 0))
    """Events by kind (every kind present, zero when none)."""


@dataclass
class _Sample:
    t: float
    raw: float
    filtered: float
    index: int


class SettledStepDetector:
    """The settle rule (module docstring); feed samples in time order with :meth:`add`."""

    def __init__(self, cfg: SettleConfig = SettleConfig()) -> None:
        self.cfg = cfg
        self.report = ScaleReport()
        """Running counts; read at any time."""
        self._last_t = -math.inf
        self._filter: deque[tuple[float, float]] = deque()
        self._filter_sum = 0.0
        self._window: deque[_Sample] = deque()
        self._window_sum = 0.0
        self._max: deque[_Sample] = deque()  # decreasing filtered values: front is the max
        self._min: deque[_Sample] = deque()  # increasing: front is the min
        self._count = 0
        self._level: float | None = None
        self._levels: deque[tuple[float, float]] = deque()  # (t, level) while settled
        self._onset: float | None = None
        self._from_level = math.nan
        self._unsettled = False

    @property
    def level_g(self) -> float | None:
        """The current settled level (None before the tare), g."""
        return self._level

    @property
    def onset_s(self) -> float | None:
        """Onset of the motion in progress that may still settle into a step, s.

        None while settled, before the tare, or once the motion is unsettled.
        """
        return None if self._unsettled else self._onset

    def add(self, t_s: float, grams: float) -> StepEvent | None:
        """One sample; the event it completes, if any."""
        self.report.samples += 1
        if not (math.isfinite(t_s) and math.isfinite(grams)):
            return self._event(StepKind.NOT_FINITE, t_s, math.nan, math.nan, t_s)
        if t_s < self._last_t:
            return self._event(StepKind.TIME_BACKWARDS, t_s, math.nan, math.nan, t_s)
        if t_s - self._last_t > self.cfg.max_gap_s:
            self._clear_windows()
        self._last_t = t_s
        x_f = self._filtered(t_s, grams)
        if (
            self._onset is None
            and self._level is not None
            and abs(x_f - self._level) > (self.cfg.tolerance_g)
        ):
            self._onset = t_s
            self._from_level = self._level_before(t_s - self.cfg.onset_guard_s)
            self._clear_window()
        self._push(_Sample(t_s, grams, x_f, self._count))
        self._count += 1
        if not self._stable(t_s):
            if (
                self._onset is not None
                and not self._unsettled
                and t_s - self._onset > self.cfg.max_unsettled_s
            ):
                self._unsettled = True
                return self._event(
                    StepKind.UNSETTLED, t_s, math.nan, self._from_level, self._onset
                )
            return None
        level = self._window_sum / len(self._window)
        return self._settled(t_s, level)

    def _settled(self, t_s: float, level: float) -> StepEvent | None:
        onset, previous = self._onset, self._level
        self._level = level
        self._levels.append((t_s, level))
        while len(self._levels) > 1 and self._levels[1][0] <= t_s - self.cfg.onset_guard_s:
            self._levels.popleft()
        if previous is None or self._unsettled:
            self._onset, self._unsettled = None, False
            self._levels = deque([(t_s, level)])
            return self._event(StepKind.BASELINE, t_s, math.nan, level, t_s)
        if onset is None:
            return None  # settled and still settled: the level follows slow drift
        self._onset = None
        self._levels = deque([(t_s, level)])
        step = level - self._from_level
        if step >= self.cfg.min_step_g:
            kind = StepKind.GRASP
        elif step <= -self.cfg.min_step_g:
            kind = StepKind.NEGATIVE
        else:
            kind = StepKind.SMALL
        return self._event(kind, t_s, step, level, onset)

    def _event(
        self, kind: StepKind, t_s: float, step: float, level: float, onset: float
    ) -> StepEvent:
        self.report.events[kind] += 1
        return StepEvent(kind, t_s, step, level, onset)

    def _level_before(self, t_s: float) -> float:
        """The settled level as it was at t_s (the oldest kept if none that old)."""
        best = self._levels[0][1] if self._levels else self._level
        for t, level in self._levels:
            if t > t_s:
                break
            best = level
        return best if best is not None else math.nan

    def _filtered(self, t_s: float, grams: float) -> float:
        self._filter.append((t_s, grams))
        self._filter_sum += grams
        while len(self._filter) > 1 and self._filter[0][0] <= t_s - self.cfg.filter_s:
            self._filter_sum -= self._filter.popleft()[1]
        if len(self._filter) == 1:
            self._filter_sum = grams  # no rounding residue carried over
        return self._filter_sum / len(self._filter)

    def _push(self, s: _Sample) -> None:
        self._window.append(s)
        self._window_sum += s.raw
        while self._max and self._max[-1].filtered <= s.filtered:
            self._max.pop()
        self._max.append(s)
        while self._min and self._min[-1].filtered >= s.filtered:
            self._min.pop()
        self._min.append(s)
        # Keep the newest sample at or before t - settle_s as the window's start.
        while len(self._window) > 1 and self._window[1].t <= s.t - self.cfg.settle_s:
            old = self._window.popleft()
            self._window_sum -= old.raw
            if self._max[0].index == old.index:
                self._max.popleft()
            if self._min[0].index == old.index:
                self._min.popleft()

    def _stable(self, t_s: float) -> bool:
        return (
            self._window[0].t <= t_s - self.cfg.settle_s
            and self._max[0].filtered - self._min[0].filtered <= self.cfg.tolerance_g
        )

    def _clear_window(self) -> None:
        self._window.clear()
        self._max.clear()
        self._min.clear()
        self._window_sum = 0.0

    def _clear_windows(self) -> None:
        self._clear_window()
        self._filter.clear()
        self._filter_sum = 0.0
