"""The average-quantity rules for prepackages (the e-mark) and the compliance of a batch.

Source: Council Directive 76/211/EEC of 20 January 1976 on the making-up by weight or by
volume of certain prepackaged products, Annex I, section 2 (2.1 the mean, 2.2 with the
reference test of Annex II the tail, 2.3 the rejects, 2.4 the table of T1); the UK's Weights
and Measures (Packaged Goods) Regulations 2006 state the same three "packers' rules".
A batch of packs of nominal quantity Qn complies when

1. **mean**: the mean actual content is not less than Qn;
2. **tail** (T1): at most 2.5 % of the packs are below Qn - T1 (the fraction Annex II's
   sampling plans are designed around; here on the complete count of a lot, not a sample);
3. **reject** (T2): no pack is below Qn - T2, T2 = 2 T1 (such a pack may not bear the e-mark:
   it must be rejected at the line). A batch that produced one does not comply as made; the
   count is what the checkweigher must take out.

The tolerable negative error T1 by Qn (Annex I, 2.4)::

    Qn (g)         T1
    5 - 50         9 % of Qn
    50 - 100       4.5 g
    100 - 200      4.5 % of Qn
    200 - 300      9 g
    300 - 500      3 % of Qn
    500 - 1000     15 g
    1000 - 10000   1.5 % of Qn

The table is continuous at its row edges. A percentage, computed in grams, is rounded **up**
to the nearest tenth of a gram (Annex I, 2.4: so 6 g gives T1 = 0.6 g, not 0.54 g).
Outside the table (Qn < 5 g or Qn > 10 kg; the directive covers 5 g to 10 kg) this project
extrapolates the nearest row (below 5 g: 9 % of Qn rounded up to 0.1 g; above 10 kg: 1.5 %)
and says so: :func:`tolerable_negative_error` reports ``in_table`` False, and the node and the
report show the extrapolation; a plant selling such packs states its own T1 (the node's
``tolerable_negative_error_g``). The project's default target, 6 g, is inside the table.

Give-away: mean - Qn in grams and in % of Qn (what the plant gives for free to stay legal).
:func:`compliance` is the one computation: the node's ``/diagnostics``, the journal reader,
``trendid report`` and the evaluation call it. ROS-free.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

TAIL_FRACTION = 0.025
"""Largest fraction of a batch's packs that may be below Qn - T1 (rule 2)."""

QN_TABLE_MIN_G = 5.0
QN_TABLE_MAX_G = 10000.0
"""The nominal quantities Annex I's table covers, grams."""

ANNEX_I: tuple[tuple[float, float, str, float], ...] = (
    (5.0, 50.0, 'percent', 9.0),
    (50.0, 100.0, 'grams', 4.5),
    (100.0, 200.0, 'percent', 4.5),
    (200.0, 300.0, 'grams', 9.0),
    (300.0, 500.0, 'percent', 3.0),
    (500.0, 1000.0, 'grams', 15.0),
    (1000.0, 10000.0, 'percent', 1.5),
)
"""(Qn from, Qn to, kind, value): T1 = value % of Qn or value g (module docstring)."""

RULES = ('mean', 'tail', 'reject')
"""The rules a batch can fail, in the module docstring's order."""


class QuantityError(ValueError):
    """A nominal quantity or a tolerable negative error that cannot be used."""


@dataclass(frozen=True)
class Tolerance:
    """The tolerable negative errors of one nominal quantity."""

    nominal_g: float
    """Qn, grams."""
    t1_g: float
    """T1, grams."""
    in_table: bool
    """Qn is within Annex I's table (False: extrapolated, or stated by the plant)."""
    source: str
    """Where T1 came from: ``annex_i``, ``annex_i_extrapolated`` or ``stated``."""

    @property
    def t2_g(self) -> float:
        """T2 = 2 T1, grams."""
        return 2.0 * self.t1_g

    @property
    def lower_t1_g(self) -> float:
        """Qn - T1, grams."""
        return self.nominal_g - self.t1_g


def _round_up_tenth(grams: float) -> float:
    """Up to the nearest 0.1 g (a tiny slack so 4.5 stays 4.5 under float error)."""
    return math.ceil(round(grams * 10.0, 9)) / 10.0


def tolerable_negative_error(nominal_g: float, stated_t1_g: float = 0.0) -> Tolerance:
    """T1 of Qn = ``nominal_g`` by Annex I (module docstring), or ``stated_t1_g`` if > 0.

    QuantityError for a Qn that is not finite and positive, or a stated T1 not in (0, Qn).
    """
    if not (math.isfinite(nominal_g) and nominal_g > 0):
        raise QuantityError(f'nominal quantity must be finite and > 0 g, got {nominal_g}')
    if stated_t1_g:
        if not (math.isfinite(stated_t1_g) and 0 < stated_t1_g < nominal_g):
            raise QuantityError(
                f'tolerable negative error {stated_t1_g} g must be in (0, Qn = {nominal_g} g)'
            )
        return Tolerance(nominal_g, stated_t1_g, False, 'stated')
    in_table = QN_TABLE_MIN_G <= nominal_g <= QN_TABLE_MAX_G
    row = ANNEX_I[0] if nominal_g < QN_TABLE_MIN_G else ANNEX_I[-1]
    for r in ANNEX_I:
        if r[0] <= nominal_g <= r[1]:
            row = r
            break
    _, _, kind, value = row
    t1 = _round_up_tenth(value * nominal_g / 100.0) if kind == 'percent' else value
    return Tolerance(nominal_g, t1, in_table, 'annex_i' if in_table else 'annex_i_extrapolated')


@dataclass(frozen=True)
class Compliance:
    """A batch of packs against the average-quantity rules (:func:`compliance`)."""

    nominal_g: float
    """Qn, grams."""
    t1_g: float
    """T1, grams."""
    packs: int
    """Packs in the batch."""
    grasps: int
    """Grasps that filled them."""
    mean_g: float
    """Mean pack weight, grams (NaN: no packs)."""
    below_t1: int
    """Packs below Qn - T1."""
    rejects: int
    """Packs below Qn - T2 (to be rejected)."""
    giveaway_g: float
    """mean - Qn, grams (negative: the mean is short)."""
    failed: tuple[str, ...]
    """The rules failed (:data:`RULES` names), empty when it complies."""

    @property
    def below_t1_fraction(self) -> float:
        """Fraction of packs below Qn - T1 (NaN: no packs)."""
        return self.below_t1 / self.packs if self.packs else math.nan

    @property
    def giveaway_pct(self) -> float:
        """Give-away in % of Qn."""
        return 100.0 * self.giveaway_g / self.nominal_g

    @property
    def grasps_per_pack(self) -> float:
        """Mean grasps per pack (NaN: no packs)."""
        return self.grasps / self.packs if self.packs else math.nan

    @property
    def complies(self) -> bool:
        """Every rule holds (False for an empty batch: nothing to judge)."""
        return self.packs > 0 and not self.failed

    @property
    def verdict(self) -> str:
        """``complies``, ``no packs``, or ``does not comply: <rules>``."""
        if not self.packs:
            return 'no packs'
        if not self.failed:
            return 'complies'
        return 'does not comply: ' + ', '.join(self.failed)

    def as_dict(self) -> dict[str, float | int | str | bool]:
        """The figures by key (the report's and the journal reader's), floats rounded 6."""
        return {
            'nominal_g': self.nominal_g,
            't1_g': self.t1_g,
            'packs': self.packs,
            'grasps': self.grasps,
            'mean_g': round(self.mean_g, 6),
            'below_t1': self.below_t1,
            'below_t1_fraction': round(self.below_t1_fraction, 6),
            'rejects': self.rejects,
            'giveaway_g': round(self.giveaway_g, 6),
            'giveaway_pct': round(self.giveaway_pct, 6),
            'grasps_per_pack': round(self.grasps_per_pack, 6),
            'complies': self.complies,
            'verdict': self.verdict,
        }


def compliance(
    weights_g: Sequence[float],
    nominal_g: float,
    t1_g: float,
    grasps: Sequence[int] | None = None,
) -> Compliance:
    """The batch of packs ``weights_g`` against the rules (module docstring), Qn and T1 given.

    ``grasps``: the grasps of each pack (None: one each). A pack exactly at Qn - T1 is not
    below it. QuantityError for mismatched lengths or a non-finite weight.
    """
    w = [float(x) for x in weights_g]
    g = [1] * len(w) if grasps is None else [int(x) for x in grasps]
    if len(g) != len(w):
        raise QuantityError(f'{len(w)} pack weights but {len(g)} grasp counts')
    if not all(math.isfinite(x) for x in w):
        raise QuantityError('pack weights must be finite')
    n = len(w)
    mean = math.fsum(w) / n if n else math.nan
    below_t1 = sum(x < nominal_g - t1_g for x in w)
    rejects = sum(x < nominal_g - 2.0 * t1_g for x in w)
    failed: list[str] = []
    if n:
        if mean < nominal_g:
            failed.append('mean')
        if below_t1 > TAIL_FRACTION * n:
            failed.append('tail')
        if rejects:
            failed.append('reject')
    return Compliance(
        nominal_g, t1_g, n, sum(g), mean, below_t1, rejects, mean - nominal_g, tuple(failed)
    )
