"""Scale messages -> weights for the grasp-cycle rule, per ``scale_mode`` (one rule everywhere).

The node, the bag reader (``trendid train``) and ``trendid replay`` give every message of the
scale topic to :meth:`ScaleFeed.on_scale` with the pairer they pair decisions with:

- ``per_grasp``: the message is the grasp's weight: ``pairer.on_weight(t_s, grams)``;
- ``stream``: the message is one sample of a continuous reading. It goes to the
  :class:`~trendid_ros.core.scale.SettledStepDetector` at the sample's own time (its header
  stamp, else its arrival); while a step is in motion the pairer holds the decisions since
  its onset, and a ``GRASP`` step is the weight, anchored at its onset::

      pairer.on_weight(t_s, step_g, onset_s = t_s - (sample_t_s - step.onset_s))

  (the onset moved onto the pairer's clock). A step during which an executed depth was
  superseded (a second grasp came before the first one settled: the step may hold both)
  never labels a grasp (``step_overlapped``); nor does a negative, small or unsettled one.

Times: ``t_s`` is the pairer's clock (the node: arrival, ``time.monotonic()``; a bag: log
time), ``sample_t_s`` the scale's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Generic

from trendid_ros.core.pairing import GraspPairer, PairResult, RefT, Reject, Rejection
from trendid_ros.core.scale import (
    REJECTED_STEPS,
    ScaleMode,
    SettleConfig,
    SettledStepDetector,
    StepEvent,
    StepKind,
)


@dataclass(frozen=True)
class ScaleOutcome(Generic[RefT]):
    """What one scale message came to."""

    step: StepEvent | None
    """The detector's event for this sample (stream mode; None: none, or per_grasp)."""
    paired: PairResult[RefT] | None
    """The pairer's answer to the weight it made (None: no weight from this message)."""
    overlapped: bool = False
    """A grasp step refused because a second grasp came before it settled."""

    @property
    def reason(self) -> str | None:
        """Why this message labels no grasp, to count; None: it labels one, or is a sample.

        ``step_<kind>`` (negative, small, unsettled, not_finite, time_backwards),
        ``step_overlapped``, or a pairing reason (:class:`trendid_ros.core.pairing.Reject`).
        """
        if self.overlapped:
            return 'step_overlapped'
        if self.step is not None and (
            self.step.kind in REJECTED_STEPS
            or self.step.kind in (StepKind.NOT_FINITE, StepKind.TIME_BACKWARDS)
        ):
            return f'step_{self.step.kind.value}'
        if isinstance(self.paired, Rejection):
            return self.paired.reason.value
        return None


class ScaleFeed:
    """The scale side of the grasp cycle (module docstring); one per scale topic."""

    def __init__(
        self,
        mode: ScaleMode = 'per_grasp',
        settle: SettleConfig = SettleConfig(),  # noqa: B008 (frozen, immutable default)
    ) -> None:
        if mode not in ('per_grasp', 'stream'):
            raise ValueError(f'scale mode {mode!r}: per_grasp or stream')
        self.mode: ScaleMode = mode
        self.detector = SettledStepDetector(settle) if mode == 'stream' else None
        """The stream's detector (None in per_grasp mode); its ``report`` counts steps."""
        self._mark: tuple[int, int] | None = None  # (pairer id, superseded count) at onset

    def on_scale(
        self,
        pairer: GraspPairer[RefT],
        t_s: float,
        grams: float,
        sample_t_s: float | None = None,
    ) -> ScaleOutcome[RefT]:
        """One scale message at t_s (pairer clock); sample_t_s: its own time (None: t_s)."""
        if self.detector is None:
            return ScaleOutcome(None, pairer.on_weight(t_s, grams))
        st = t_s if sample_t_s is None else sample_t_s
        step = self.detector.add(st, grams)
        onset = self.detector.onset_s
        superseded = pairer.report.rejected[Reject.EXECUTED_SUPERSEDED]
        mark = self._mark
        if onset is None:
            self._mark = None
        elif mark is None:
            self._mark = (id(pairer), superseded)
        pairer.hold(None if onset is None else t_s - (st - onset))
        if step is None or step.kind is not StepKind.GRASP:
            return ScaleOutcome(step, None)
        if mark is not None and mark[0] == id(pairer) and superseded > mark[1]:
            return ScaleOutcome(step, None, overlapped=True)
        return ScaleOutcome(step, pairer.on_weight(t_s, step.step_g, t_s - (st - step.onset_s)))
