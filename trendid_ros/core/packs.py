"""Packs: one grasp or more into one pack, top-ups, timeouts, and each grasp's aim.

A pack is one grasp or more. :class:`PackAccumulator` holds the pack being filled and the
lot's closed packs (for the running-mean controller). After a weighed grasp the pack weighs
the sum of its grasps' weights (a per-grasp scale: each weight; a stream scale: each settled
step, so the sum is the settled reading's rise over the pack). Then

- weight >= the top-up threshold Qn - f T1 (``topup_t1_fraction`` f; f = 1: Qn - T1, f = 0:
  Qn): the pack is done, ``filled``;
- below it with ``max_topups`` top-ups spent: done, ``max_topups``;
- below it otherwise: the next grasp is a top-up into the same pack, aimed at the deficit.

A pack waiting for a top-up that does not come within ``timeout_s`` (the cell skipped it) is
done, ``timeout``, as it is; a lot change closes an open pack, ``lot_change``. After any of
these the next grasp starts a new pack (a clear state).

The aim of the next grasp (:meth:`PackAccumulator.aim`): ``target_g`` = Qn less what the pack
holds (what ``max_in_tolerance`` aims at: the deficit for a top-up); for ``average_quantity``
(:class:`~trendid_ros.core.policy.QuantityAim`) ``need_g`` = the pack's aim less what it holds,
where the pack's aim is Qn + min(max(D, 0), T1) with D = sum over the lot's closed packs of
(Qn - w) + b T1 (``mean_buffer_t1`` b): the running-mean controller keeps the lot's total at
least b T1 above n Qn (a short lot's next pack aims above Qn by what is missing, at most T1 at
a time; the buffer costs b T1 / n a pack and keeps the lot's mean at or above Qn when its last
packs come out light). When no top-up can follow, ``floor_g`` = Qn - T1 less what the pack
holds, with the tail bound; when one can, ``topup_below_g`` = the top-up threshold less what
the pack holds, ``topup_floor_g`` = the floor the top-up would have if it ended the pack (else
-inf) and ``topup_probability``: the policy then weighs the grasp with its top-up (the chance
and the weight of a top-up: `core.policy`). ROS-free.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from trendid_ros.core.average_quantity import Compliance, Tolerance, compliance
from trendid_ros.core.policy import QuantityAim

REASONS = ('filled', 'max_topups', 'timeout', 'lot_change')
"""Why a pack was done."""


@dataclass(frozen=True)
class PackConfig:
    """The pack rule of one cell (module docstring)."""

    tolerance: Tolerance
    """Qn and T1."""
    tail_bound: float = 0.005
    """Bound on P(pack < Qn - T1) for a grasp that ends a pack (average_quantity)."""
    max_topups: int = 0
    """Top-up grasps allowed per pack (0: one grasp a pack)."""
    topup_t1_fraction: float = 1.0
    """f: a pack below Qn - f T1 gets a top-up (1: Qn - T1, 0: Qn)."""
    timeout_s: float = 30.0
    """A pack waiting this long for its top-up is done (``timeout``), s."""
    topup_probability: float = 0.2
    """Largest accepted P(top-up) of a grasp a top-up may follow (the policy's bound on the
    grasps a pack: about 1 + this)."""
    mean_buffer_t1: float = 1.0
    """The running-mean controller keeps the lot's packs this many T1 above n Qn in total
    (a margin, so that the lot's mean ends at or above Qn; its cost is b T1 / n a pack)."""

    @property
    def threshold_g(self) -> float:
        """The top-up threshold Qn - f T1, grams."""
        return self.tolerance.nominal_g - self.topup_t1_fraction * self.tolerance.t1_g


@dataclass(frozen=True)
class GraspAim:
    """What the next grasp is for: its pack and what it should add."""

    pack_id: int
    """The pack it goes into."""
    grasp: int
    """Its number in the pack (1: the first; more: a top-up)."""
    held_g: float
    """What the pack holds before it, grams."""
    target_g: float
    """Qn - held_g: what it should add, grams (max_in_tolerance's target)."""
    quantity: QuantityAim
    """The average-quantity policy's constraints for it."""


@dataclass(frozen=True)
class PackDone:
    """A pack that is done (the journal's ``pack`` record, the ``grasp/pack`` message)."""

    pack_id: int
    """Its id."""
    weight_g: float
    """Its weight, grams."""
    grasps: int
    """Grasps in it (1 + top-ups)."""
    reason: str
    """Why it is done (:data:`REASONS`)."""
    t_s: float
    """Stamp of its last grasp, s."""
    nominal_g: float
    """Qn it was filled to, grams."""
    t1_g: float
    """T1 in force, grams."""


@dataclass
class _Open:
    pack_id: int
    weight_g: float = 0.0
    grasps: int = 0
    last_s: float = math.nan  # the clock at its last weight (timeouts)
    t_s: float = math.nan  # stamp of its last grasp


@dataclass
class PackAccumulator:
    """The pack being filled and the lot's packs (module docstring)."""

    config: PackConfig
    """The rule in force (replace it to change the rule; the packs stay)."""
    next_id: int = 1
    """The id of the next new pack."""
    lot: list[PackDone] = field(default_factory=list)
    """The lot's closed packs, in order."""
    _open: _Open | None = None

    def aim(self) -> GraspAim:
        """The aim of the next grasp (module docstring); opens a pack if none is."""
        c, tol = self.config, self.config.tolerance
        if self._open is None:
            self._open = _Open(self.next_id)
            self.next_id += 1
        o = self._open
        short = sum(tol.nominal_g - p.weight_g for p in self.lot) + c.mean_buffer_t1 * tol.t1_g
        pack_aim = tol.nominal_g + min(max(short, 0.0), tol.t1_g)
        need, floor = pack_aim - o.weight_g, tol.lower_t1_g - o.weight_g
        if o.grasps >= c.max_topups:  # no top-up can follow this grasp
            q = QuantityAim(need, floor, c.tail_bound)
        else:
            last = o.grasps + 1 >= c.max_topups  # its top-up would end the pack
            below = c.threshold_g - o.weight_g
            q = QuantityAim(
                need,
                -math.inf,
                c.tail_bound,
                below,
                floor if last else -math.inf,
                c.topup_probability,
            )
        return GraspAim(o.pack_id, o.grasps + 1, o.weight_g, tol.nominal_g - o.weight_g, q)

    @property
    def open_pack(self) -> tuple[int, float, int] | None:
        """(id, weight g, grasps) of a pack waiting for a top-up; None: none."""
        o = self._open
        return None if o is None or not o.grasps else (o.pack_id, o.weight_g, o.grasps)

    def weighed(self, weight_g: float, t_s: float, now_s: float) -> PackDone | None:
        """A grasp weighed ``weight_g`` (stamp ``t_s``; ``now_s``: the clock); the pack if done."""
        if self._open is None:
            self.aim()
        o = self._open
        assert o is not None
        o.weight_g += weight_g
        o.grasps += 1
        o.last_s, o.t_s = now_s, t_s
        if o.weight_g >= self.config.threshold_g:
            return self._close('filled')
        if o.grasps > self.config.max_topups:
            return self._close('max_topups')
        return None

    def expire(self, now_s: float) -> PackDone | None:
        """The open pack, done (``timeout``) if its top-up is over ``timeout_s`` late."""
        o = self._open
        if o is None or not o.grasps or now_s - o.last_s <= self.config.timeout_s:
            return None
        return self._close('timeout')

    def new_lot(self) -> PackDone | None:
        """A lot change: the open pack done (``lot_change``, in the old lot), the lot cleared.

        Returns that pack (None: none was open); :attr:`lot` is empty after.
        """
        o, done = self._open, None
        if o is not None and o.grasps:
            done = self._close('lot_change')
        self._open = None
        self.lot = []
        return done

    def compliance(self) -> Compliance:
        """The lot's closed packs against the rules."""
        tol = self.config.tolerance
        return compliance(
            [p.weight_g for p in self.lot], tol.nominal_g, tol.t1_g, [p.grasps for p in self.lot]
        )

    def _close(self, reason: str) -> PackDone:
        o = self._open
        assert o is not None
        tol = self.config.tolerance
        done = PackDone(o.pack_id, o.weight_g, o.grasps, reason, o.t_s, tol.nominal_g, tol.t1_g)
        self.lot.append(done)
        self._open = None
        return done
