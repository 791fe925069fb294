"""The node's half of the grasp cycle: its decisions, executed depths and weights paired.

:class:`~trendid_ros.core.pairing.GraspPairer` pairs them (INTERFACE.md, "The grasp cycle";
event time = when the node's callback runs). :class:`GraspCycle` keeps what a decision needs
until its weight comes (the image and its features), frees it when the decision can no
longer pair, counts what cannot be paired under ``image_<reason>``,
``executed_depth_<reason>`` and ``weight_<reason>`` (the pairer's reasons), and makes the
labelled grasp for the Trend worker. A lot change starts a new cycle.

Weights come through the one scale rule of the node, ``trendid train`` and ``trendid replay``
(:class:`~trendid_ros.core.scale_feed.ScaleFeed`): per grasp, each message is a weight; in
``stream`` mode each is a sample of the load cell's reading and a grasp's weight is its
settled step, anchored at the step's onset. A step that labels no grasp is counted under
``weight_step_<kind>`` (negative, small, unsettled, not_finite, time_backwards, overlapped).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.model import GraspModel
from trendid_ros.core.pairing import GraspPairer, LabelledGrasp
from trendid_ros.core.scale import ScaleMode
from trendid_ros.core.scale_feed import ScaleFeed
from trendid_ros.core.session import ImageArray
from trendid_ros.nodes.engine import Decision, FeatArray, LabelledItem
from trendid_ros.nodes.params import NodeParams, settle_config


@dataclass(frozen=True)
class _Pending:
    """What a decision keeps until its weight comes: the image, its features, their model.

    A model swap between the decision and its weight recomputes the features.
    """

    image_mm: ImageArray
    feat: FeatArray
    model: GraspModel | None
    calibration: CellCalibration | None


class GraspCycle:
    """Decisions, executed depths and weights -> labelled grasps (module docstring)."""

    def __init__(self, reject: Callable[[str, str], None], scale: ScaleFeed) -> None:
        """``reject(reason, detail)`` counts what cannot be paired; ``scale``: the scale rule."""
        self._reject = reject
        self._scale = scale
        self._pairer: GraspPairer[_Pending] = GraspPairer()
        self.last_stamp_s = -math.inf
        """Stamp of the newest image decided on, s (an older one is refused)."""

    @classmethod
    def of(cls, p: NodeParams, reject: Callable[[str, str], None]) -> GraspCycle:
        """A new cycle with the scale rule of the parameters (``scale_mode``, ``scale_*``)."""
        return cls(reject, ScaleFeed(cast(ScaleMode, p.scale_mode), settle_config(p)))

    def decided(self, t_s: float, d: Decision, image_mm: ImageArray, stamp_s: float) -> None:
        """A decision published at ``t_s`` for the image ``image_mm`` stamped ``stamp_s``."""
        self.last_stamp_s = stamp_s
        rejected = self._pairer.on_decision(
            t_s, d.depth_mm, _Pending(image_mm, d.feat, d.model, d.calibration), stamp_s
        )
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

    def weighed(
        self,
        t_s: float,
        grams: float,
        sample_t_s: float | None = None,
        max_weight_g: float = math.inf,
    ) -> LabelledItem | None:
        """The labelled grasp this scale message completes (None: none, or refused, counted).

        ``sample_t_s``: the message's own stamp (a stream sample's time; None: ``t_s``); a
        settled step above ``max_weight_g`` is refused as ``weight_absurd``.
        """
        out = self._scale.on_scale(self._pairer, t_s, grams, sample_t_s)
        self._pairer.drain_unpaired()
        if out.reason is not None:
            self._reject(f'weight_{out.reason}', f'scale reading {grams} g')
        result = out.paired
        if not isinstance(result, LabelledGrasp):
            return None
        if result.weight_g > max_weight_g:
            self._reject('weight_absurd', f'settled step {result.weight_g} g')
            return None
        kept = result.ref
        return LabelledItem(
            kept.feat,
            result.depth_mm,
            result.weight_g,
            result.t_s,
            kept.image_mm,
            result.decided_depth_mm,
            kept.model,
            kept.calibration,
        )
