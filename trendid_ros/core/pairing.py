"""The grasp-cycle rule: decisions (or images), executed depths and weights -> labelled grasps.

One cycle of the cell (INTERFACE.md, "The grasp cycle"): an image arrives and a depth is
decided (time ``t_d``), the robot may report the depth it executed (time ``t_e``), the scale
reports the weight (time ``t_w``). A weight pairs with the most recent decision published at
or before its anchor time::

    anchor = t_e   if an executed depth arrived since the previous weight (the latest one)
             t_o   otherwise, for a load cell stream's settled step (its onset, when the
                   reading left the previous level: :mod:`trendid_ros.core.scale`)
             t_w   otherwise
    decision = argmax { t_d : t_d <= anchor }

The same rule holds for a camera streaming at any rate (many decisions per cycle) and for one
frame per cycle: with a streaming camera the executed depth (or the step's onset) marks which
of the cycle's decisions the grasp used.

The labelled grasp carries the executed depth when there is one (it always comes after its
decision), else the decided depth, and the time of the decision's image (its header stamp).
A decision is consumed once; a second weight for it is a duplicate. Decisions older than the
newest one at or before every possible future anchor can never pair: they are unpaired images,
handed back by :meth:`GraspPairer.drain_unpaired` so a caller can free what it keeps for them.
While a stream's step is in motion, :meth:`GraspPairer.hold` keeps the decisions since its
onset (the step's anchor is in the past when it settles).

Events must come in arrival order with non-decreasing times; anything that cannot be paired is
rejected with a :class:`Reject` reason and counted, never dropped silently. The logic is pure
and deterministic (no clocks, no threads).
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Generic, TypeVar

RefT = TypeVar('RefT')


class Reject(enum.Enum):
    """Why an input did not become (part of) a labelled grasp."""

    NO_PENDING_DECISION = 'no_pending_decision'
    """A weight with no decision at or before its anchor time."""
    DUPLICATE = 'duplicate'
    """A weight whose decision was already consumed by an earlier weight."""
    NO_DEPTH = 'no_depth'
    """A weight whose decision has no depth (a bag image) and no executed depth came."""
    TIME_BACKWARDS = 'time_backwards'
    """An event earlier than the previous event, or an image stamp earlier than the last one."""
    NOT_FINITE = 'not_finite'
    """A NaN or infinite time, depth or weight."""
    EXECUTED_SUPERSEDED = 'executed_superseded'
    """An executed depth replaced by a later one before any weight came."""


@dataclass(frozen=True)
class LabelledGrasp(Generic[RefT]):
    """A weight paired with its decision."""

    ref: RefT
    """The caller's reference to the decision's image (an index, an id, the image)."""
    depth_mm: float
    """Executed insertion depth, mm (the decided depth when no executed depth came)."""
    weight_g: float
    """Weighed result, grams."""
    t_s: float
    """Time of the grasp: the header stamp of the decision's image, seconds."""
    decided_depth_mm: float
    """Depth the decision asked for, mm (NaN for a bag image, where none is recorded)."""


@dataclass(frozen=True)
class Rejection:
    """An input that could not be paired, and why."""

    reason: Reject
    """The reason."""
    t_s: float
    """Time of the rejected event, seconds."""


PairResult = LabelledGrasp[RefT] | Rejection


@dataclass
class PairingReport:
    """Counts of what was paired and what was not."""

    paired: int = 0
    """Labelled grasps produced."""
    rejected: dict[Reject, int] = field(default_factory=lambda: dict.fromkeys(Reject, 0))
    """Rejected inputs by reason (every reason present, zero when none)."""
    unpaired_images: int = 0
    """Decisions (images) that can no longer pair with any weight."""


@dataclass
class _Decision(Generic[RefT]):
    t_s: float
    depth_mm: float
    ref: RefT
    stamp_s: float
    consumed: bool = False


class GraspPairer(Generic[RefT]):
    """State machine of the grasp cycle; feed events in arrival order."""

    def __init__(self) -> None:
        self._decisions: deque[_Decision[RefT]] = deque()
        self._executed: tuple[float, float] | None = None
        self._last_t = -math.inf
        self._last_stamp = -math.inf
        self._unpaired: list[RefT] = []
        self._hold = math.inf
        self.report = PairingReport()
        """Running counts; read at any time."""

    @property
    def pending(self) -> int:
        """Decisions a future weight may still select (at most 1 right after a weight)."""
        return len(self._decisions)

    def on_decision(
        self, t_s: float, depth_mm: float, ref: RefT, stamp_s: float
    ) -> Rejection | None:
        """A decision on an image was published at ``t_s`` (image header stamp ``stamp_s``)."""
        if not (math.isfinite(t_s) and math.isfinite(depth_mm) and math.isfinite(stamp_s)):
            return self._reject_decision(Reject.NOT_FINITE, t_s, ref)
        return self._add_decision(t_s, depth_mm, ref, stamp_s)

    def on_image(self, t_s: float, ref: RefT, stamp_s: float) -> Rejection | None:
        """An image was recorded at ``t_s`` in a bag: it is the decision of its cycle."""
        if not (math.isfinite(t_s) and math.isfinite(stamp_s)):
            return self._reject_decision(Reject.NOT_FINITE, t_s, ref)
        return self._add_decision(t_s, math.nan, ref, stamp_s)

    def on_executed_depth(self, t_s: float, depth_mm: float) -> Rejection | None:
        """The robot reports the depth it executed."""
        if not (math.isfinite(t_s) and math.isfinite(depth_mm)):
            return self._reject(Reject.NOT_FINITE, t_s)
        if t_s < self._last_t:
            return self._reject(Reject.TIME_BACKWARDS, t_s)
        self._last_t = t_s
        superseded = self._executed
        self._executed = (t_s, depth_mm)
        self._prune()
        if superseded is not None:
            return self._reject(Reject.EXECUTED_SUPERSEDED, superseded[0])
        return None

    def hold(self, onset_s: float | None) -> None:
        """Keep the decisions a weight measured since onset_s may pair with; None: none.

        A stream's step in motion (:mod:`trendid_ros.core.scale_feed`): its anchor is its onset,
        in the past when it settles. Cleared by the next weight.
        """
        self._hold = math.inf if onset_s is None or not math.isfinite(onset_s) else onset_s

    def on_weight(
        self, t_s: float, weight_g: float, onset_s: float | None = None
    ) -> PairResult[RefT]:
        """The scale reports a weight: pair it with its decision, or say why not.

        ``onset_s``: when the weight began to come (a stream step's onset, <= t_s), the anchor
        when no executed depth came (module docstring); None: t_s.
        """
        if not (math.isfinite(t_s) and math.isfinite(weight_g)):
            return self._reject(Reject.NOT_FINITE, t_s)
        if t_s < self._last_t:
            return self._reject(Reject.TIME_BACKWARDS, t_s)
        self._last_t = t_s
        self._hold = math.inf
        executed, self._executed = self._executed, None
        late = t_s if onset_s is None or not math.isfinite(onset_s) else min(onset_s, t_s)
        anchor = executed[0] if executed is not None else late
        decision = self._latest_at_or_before(anchor)
        result: PairResult[RefT]
        if decision is None:
            result = self._reject(Reject.NO_PENDING_DECISION, t_s)
        elif decision.consumed:
            result = self._reject(Reject.DUPLICATE, t_s)
        else:
            depth = executed[1] if executed is not None else decision.depth_mm
            if math.isnan(depth):
                result = self._reject(Reject.NO_DEPTH, t_s)
            else:
                result = LabelledGrasp(
                    decision.ref, depth, weight_g, decision.stamp_s, decision.depth_mm
                )
                self.report.paired += 1
            decision.consumed = True
            if isinstance(result, Rejection):
                self._unpair(decision.ref)
        self._prune()
        return result

    def drain_unpaired(self) -> list[RefT]:
        """References of images that can no longer pair, since the last call (then forgotten)."""
        out, self._unpaired = self._unpaired, []
        return out

    def finish(self) -> list[RefT]:
        """End of the stream: every pending decision is unpaired; returns all undrained refs."""
        while self._decisions:
            d = self._decisions.popleft()
            if not d.consumed:
                self._unpair(d.ref)
        self._executed = None
        self._hold = math.inf
        return self.drain_unpaired()

    def _add_decision(
        self, t_s: float, depth_mm: float, ref: RefT, stamp_s: float
    ) -> Rejection | None:
        if t_s < self._last_t or stamp_s < self._last_stamp:
            return self._reject_decision(Reject.TIME_BACKWARDS, t_s, ref)
        self._last_t = t_s
        self._last_stamp = stamp_s
        self._decisions.append(_Decision(t_s, depth_mm, ref, stamp_s))
        self._prune()
        return None

    def _latest_at_or_before(self, t_s: float) -> _Decision[RefT] | None:
        for d in reversed(self._decisions):
            if d.t_s <= t_s:
                return d
        return None

    def _prune(self) -> None:
        """Forget decisions no future anchor (>= pending executed time, held onset) selects."""
        floor = self._executed[0] if self._executed is not None else self._last_t
        floor = min(floor, self._hold)
        while len(self._decisions) >= 2 and self._decisions[1].t_s <= floor:
            d = self._decisions.popleft()
            if not d.consumed:
                self._unpair(d.ref)

    def _unpair(self, ref: RefT) -> None:
        self._unpaired.append(ref)
        self.report.unpaired_images += 1

    def _reject_decision(self, reason: Reject, t_s: float, ref: RefT) -> Rejection:
        self._unpair(ref)
        return self._reject(reason, t_s)

    def _reject(self, reason: Reject, t_s: float) -> Rejection:
        self.report.rejected[reason] += 1
        return Rejection(reason, t_s)
