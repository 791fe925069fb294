"""The node's half of the grasp cycle: its decisions, executed depths and weights paired.

:class:`~trendid_ros.core.pairing.GraspPairer` pairs them (INTERFACE.md, "The grasp cycle";
event time = when the node's callback runs). :class:`GraspCycle` keeps what a decision needs
until its weight comes (the image and its features), frees it when the decision can no
longer pair, counts what cannot be paired under ``image_<reason>``,
``executed_depth_<reason>`` and ``weight_<reason>`` (the pairer's reasons), and makes the
labelled grasp for the Trend worker. A lot change starts a new cycle.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from trendid_ros.core.pairing import GraspPairer, Rejection
from trendid_ros.core.session import ImageArray
from trendid_ros.nodes.engine import Decision, FeatArray, LabelledItem


@dataclass(frozen=True)
class _Pending:
    """What a decision keeps until its weight comes: the image and its features."""

    image_mm: ImageArray
    feat: FeatArray


class GraspCycle:
    """Decisions, executed depths and weights -> labelled grasps (module docstring)."""

    def __init__(self, reject: Callable[[str, str], None]) -> None:
        """``reject(reason, detail)`` counts what cannot be paired."""
        self._reject = reject
        self._pairer: GraspPairer[_Pending] = GraspPairer()
        self.last_stamp_s = -math.inf
        """Stamp of the newest image decided on, s (an older one is refused)."""

    def decided(self, t_s: float, d: Decision, image_mm: ImageArray, stamp_s: float) -> None:
        """A decision published at ``t_s`` for the image ``image_mm`` stamped ``stamp_s``."""
        self.last_stamp_s = stamp_s
        rejected = self._pairer.on_decision(t_s, d.depth_mm, _Pending(image_mm, d.feat), stamp_s)
        self._pairer.drain_unpaired()
        if rejected is not None:
            self._reject(f'image_{rejected.reason.value}', 'cannot pair this image')

    def executed(self, t_s: float, depth_mm: float) -> None:
        """The robot executed ``depth_mm`` (reported at ``t_s``)."""
        rejected = self._pairer.on_executed_depth(t_s, depth_mm)
        if rejected is not None:
            self._reject(
                f'executed_depth_{rejected.reason.value}', f'executed depth {depth_mm} mm'
            )

    def weighed(self, t_s: float, grams: float) -> LabelledItem | None:
        """The labelled grasp this weight completes (None: it cannot be paired, counted)."""
        result = self._pairer.on_weight(t_s, grams)
        self._pairer.drain_unpaired()
        if isinstance(result, Rejection):
            self._reject(f'weight_{result.reason.value}', f'weight {grams} g')
            return None
        kept = result.ref
        return LabelledItem(
            kept.feat,
            result.depth_mm,
            result.weight_g,
            result.t_s,
            kept.image_mm,
            result.decided_depth_mm,
        )
