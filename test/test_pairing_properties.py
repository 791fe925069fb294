"""Property tests of the grasp-cycle rule: ground-truth cycles and arbitrary event streams."""

from __future__ import annotations

from dataclasses import dataclass

from hypothesis import given, settings
from hypothesis import strategies as st

from trendid_ros.core.pairing import GraspPairer, LabelledGrasp, Reject, Rejection


@dataclass(frozen=True)
class Cycle:
    weighed: bool
    early_next_image: bool  # the next image arrives between executed depth and weight


cycles = st.lists(st.builds(Cycle, st.booleans(), st.booleans()), max_size=30)


@settings(max_examples=300, deadline=None)
@given(cycles, st.booleans(), st.booleans())
def test_well_formed_cycles_pair_exactly_their_own_weights(
    cs: list[Cycle], executes: bool, bag: bool
) -> None:
    """Each weighed cycle yields one grasp with its own image and depth; the rest are unpaired.

    A cell either reports executed depths every cycle or never. Event times: cycle i decides at
    10 i, executes at 10 i + 2, weighs at 10 i + 6 (or, when the next image comes early, at
    10 i + 11, after that image at 10 (i + 1)). An executed depth without a weight is
    superseded by the next one.
    """
    events: list[tuple[float, int, str, int]] = []  # (time, order, kind, cycle)
    for i, c in enumerate(cs):
        events.append((10.0 * i, 0, 'decision', i))
        if executes:
            events.append((10.0 * i + 2, 1, 'executed', i))
        if c.weighed:
            early = c.early_next_image and executes and i + 1 < len(cs)
            events.append((10.0 * i + (11 if early else 6), 2, 'weight', i))
    events.sort()
    p: GraspPairer[int] = GraspPairer()
    grasps: list[LabelledGrasp[int]] = []
    for t, _, kind, i in events:
        if kind == 'decision':
            r = p.on_image(t, i, t - 0.5) if bag else p.on_decision(t, 100.0 + i, i, t - 0.5)
            assert r is None
        elif kind == 'executed':
            r = p.on_executed_depth(t, 200.0 + i)
            assert r is None or (r.reason is Reject.EXECUTED_SUPERSEDED and not cs[i - 1].weighed)
        else:
            out = p.on_weight(t, 300.0 + i)
            if isinstance(out, LabelledGrasp):
                grasps.append(out)
    unpaired = p.drain_unpaired() + p.finish()

    expected = [i for i, c in enumerate(cs) if c.weighed and (executes or not bag)]
    assert [g.ref for g in grasps] == expected
    for g in grasps:
        assert g.depth_mm == (200.0 + g.ref if executes else 100.0 + g.ref)
        assert g.weight_g == 300.0 + g.ref
        assert g.t_s == 10.0 * g.ref - 0.5
    assert sorted(unpaired) == [i for i in range(len(cs)) if i not in expected]
    assert p.report.paired == len(expected)
    assert p.report.unpaired_images == len(cs) - len(expected)
    assert p.report.rejected[Reject.NO_DEPTH] == (
        sum(c.weighed for c in cs) if bag and not executes else 0
    )
    lost = sum(not c.weighed for c in cs[:-1]) if executes else 0
    assert p.report.rejected[Reject.EXECUTED_SUPERSEDED] == lost


event = st.tuples(
    st.sampled_from(['decision', 'image', 'executed', 'weight']),
    st.floats(-1.0, 50.0),  # time step, sometimes backwards
    st.floats(0.0, 50.0) | st.just(float('nan')),  # value
)


@settings(max_examples=300, deadline=None)
@given(st.lists(event, max_size=60))
def test_every_input_is_accounted_for_exactly_once(evs: list[tuple[str, float, float]]) -> None:
    """Any stream: each image is paired or unpaired exactly once; each weight paired or rejected.

    Grasp times never go backwards, and the pending state stays bounded.
    """
    p: GraspPairer[int] = GraspPairer()
    t = 0.0
    refs = 0
    weights = 0
    weight_rejections = 0
    grasps: list[LabelledGrasp[int]] = []
    unpaired: list[int] = []
    for kind, dt, value in evs:
        t += dt
        if kind == 'decision':
            p.on_decision(t, value, refs, t)
            refs += 1
        elif kind == 'image':
            p.on_image(t, refs, t - value if value == value else t)
            refs += 1
        elif kind == 'executed':
            p.on_executed_depth(t, value)
        else:
            weights += 1
            out = p.on_weight(t, value)
            if isinstance(out, Rejection):
                weight_rejections += 1
            else:
                grasps.append(out)
            if not (
                isinstance(out, Rejection)
                and out.reason in (Reject.TIME_BACKWARDS, Reject.NOT_FINITE)
            ):
                assert p.pending <= 1
        unpaired += p.drain_unpaired()
    unpaired += p.finish()
    paired = [g.ref for g in grasps]
    assert sorted(paired + unpaired) == list(range(refs))
    assert weights == len(grasps) + weight_rejections
    assert p.report.paired == len(grasps)
    assert p.report.unpaired_images == len(unpaired)
    stamps = [g.t_s for g in grasps]
    assert stamps == sorted(stamps)
