"""Property-based fuzzing of the two pure boundaries of the node: message -> array, and pairing.

Message -> array (``nodes.ros_messages.image_to_mm``): any ``sensor_msgs/Image`` a peer can send
(arbitrary encodings, step and size lies, gigantic dimensions, either byte order, any bytes)
either becomes exactly the REP-118 reading an independent per-pixel decoder computes, or is
refused with :class:`InputRejectedError` and one of the node's diagnostics reasons; nothing
else is raised, and a lie about the size allocates nothing. Past the boundary, every array
it can return (any size, holes, any positive finite float32 mm up to 3.4e38) gives finite
features and finite, depth-monotone predictions with sigma > 0.

Pairing (``core.pairing.GraspPairer``): any event stream (times backwards, equal, NaN/Inf,
huge; values NaN/Inf/huge) gives exactly what a brute-force reading of the grasp-cycle rule
gives; each decision is used at most once, no labelled grasp holds a non-finite number, and
labelled grasp times never go backwards.
"""

from __future__ import annotations

import functools
import math
import struct
import tracemalloc
from dataclasses import dataclass

import numpy as np
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from node_harness import tiny_model
from sensor_msgs.msg import Image

from trendid_ros.core.model import GraspModel, TrendTracker
from trendid_ros.core.pairing import GraspPairer, LabelledGrasp, Reject, Rejection
from trendid_ros.nodes import ros_messages
from trendid_ros.nodes.ros_messages import InputRejectedError

IMAGE_REASONS = {'image_encoding', 'image_empty', 'image_size'}
"""Every reason ``image_to_mm`` may give (each a ``rejected.<reason>`` diagnostics key)."""

HUGE = (2**16, 2**31 - 1, 2**32 - 1)
"""Gigantic dimensions and steps a hostile peer may claim (uint32 fields)."""


def _reference_mm(msg: Image) -> np.ndarray:
    """REP-118 depth in mm, decoded pixel by pixel with struct (independent of convert)."""
    h, w, step = msg.height, msg.width, msg.step
    data = bytes(msg.data)
    order = '>' if msg.is_bigendian else '<'
    out = np.empty((h, w), np.float32)
    fmt = order + ('f' if msg.encoding == '32FC1' else 'H')
    size = struct.calcsize(fmt)
    for r in range(h):
        for c in range(w):
            (v,) = struct.unpack_from(fmt, data, r * step + c * size)
            if msg.encoding == '32FC1':
                with np.errstate(over='ignore'):
                    mm = np.float32(v) * np.float32(1000.0) if math.isfinite(v) else np.nan
                ok = math.isfinite(v) and v > 0 and math.isfinite(mm)
                out[r, c] = mm if ok else np.nan
            else:
                out[r, c] = v if v else np.nan
    return out


def _often(draw: st.DrawFn, honest: object, lie: st.SearchStrategy[object]) -> object:
    """The honest value 3 times in 4, else a drawn lie."""
    return honest if draw(st.integers(0, 3)) else draw(lie)


@st.composite
def image_messages(draw: st.DrawFn) -> Image:
    """Mostly plausible images, with every field open to a lie."""
    bad_names = ['rgb8', 'mono8', '8UC1', '16SC1', '32FC3', '64FC1', '', '16uc1', '32FC1 ']
    encoding = _often(
        draw,
        draw(st.sampled_from(ros_messages.ENCODINGS)),
        st.sampled_from(bad_names) | st.text(max_size=10),
    )
    h = _often(draw, draw(st.integers(1, 7)), st.just(0) | st.sampled_from(HUGE))
    w = _often(draw, draw(st.integers(1, 7)), st.just(0) | st.sampled_from(HUGE))
    bpp = 4 if encoding == '32FC1' else 2
    honest_step = min(w * bpp + draw(st.integers(0, 5)), 2**32 - 1)
    step = _often(draw, honest_step, st.integers(0, 40) | st.sampled_from(HUGE))
    honest_size = step * h if step * h <= 4096 else 0
    size = _often(draw, honest_size, st.integers(0, 200))
    msg = Image(height=h, width=w, encoding=encoding, step=step)
    msg.is_bigendian = draw(st.sampled_from([0, 1]) | st.integers(0, 255))
    msg.data = draw(st.binary(min_size=size, max_size=size))
    return msg


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(image_messages())
def test_any_image_message_is_read_exactly_or_refused_by_reason(msg: Image) -> None:
    try:
        mm = ros_messages.image_to_mm(msg)
    except InputRejectedError as e:
        assert e.reason in IMAGE_REASONS
        assert str(e).startswith(e.reason) and e.detail
        return
    assert msg.encoding in ros_messages.ENCODINGS
    assert mm.dtype == np.float32 and mm.shape == (msg.height, msg.width)
    np.testing.assert_array_equal(mm, _reference_mm(msg))  # NaN where the reference has NaN
    valid = mm[np.isfinite(mm)]
    assert np.all(valid > 0)
    if msg.encoding != '32FC1':
        assert np.all((valid >= 1) & (valid <= 65535) & (valid == np.round(valid)))


@settings(max_examples=200, deadline=None)
@given(
    st.sampled_from(ros_messages.ENCODINGS),
    st.sampled_from(HUGE) | st.integers(1, 4),
    st.sampled_from(HUGE),
    st.booleans(),
    st.integers(0, 1024),
)
def test_gigantic_claimed_dimensions_are_refused_without_allocating(
    encoding: str, h: int, w: int, swap: bool, nbytes: int
) -> None:
    """A peer claiming 2^31 x 2^32 pixels with a few bytes: refused, peak memory < 1 MB."""
    if swap:
        h, w = w, h
    bpp = 4 if encoding == '32FC1' else 2
    msg = Image(height=h, width=w, encoding=encoding, step=min(w * bpp, 2**32 - 1))
    msg.data = bytes(nbytes)
    tracemalloc.start()
    try:
        ros_messages.image_to_mm(msg)
        raise AssertionError('accepted a gigantic image that its data cannot hold')
    except InputRejectedError as e:
        assert e.reason == 'image_size'
    finally:
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    assert peak < 1 << 20


@settings(max_examples=100, deadline=None)
@given(
    st.integers(1, 6),
    st.integers(1, 6),
    st.lists(st.floats(width=32, allow_subnormal=True), min_size=36, max_size=36),
)
def test_32fc1_both_byte_orders_agree(h: int, w: int, values: list[float]) -> None:
    """The same metres sent little- and big-endian read the same (NaN, Inf, <= 0 invalid)."""
    arr = np.asarray(values[: h * w], np.float32).reshape(h, w)
    reads = []
    for big in (False, True):
        msg = Image(height=h, width=w, encoding='32FC1', step=4 * w, is_bigendian=int(big))
        msg.data = arr.astype('>f4' if big else '<f4').tobytes()
        reads.append(ros_messages.image_to_mm(msg))
    np.testing.assert_array_equal(reads[0], reads[1])
    with np.errstate(invalid='ignore', over='ignore'):
        bad = ~np.isfinite(arr) | (arr <= 0) | ~np.isfinite(arr * np.float32(1000))
    np.testing.assert_array_equal(np.isnan(reads[0]), bad)


# -- pairing -----------------------------------------------------------------------------------


@dataclass
class _RefDecision:
    t: float
    depth: float
    ref: int
    stamp: float
    used: bool = False


class ReferencePairer:
    """The grasp-cycle rule read literally (pairing.py docstring), keeping every decision."""

    def __init__(self) -> None:
        self.decisions: list[_RefDecision] = []
        self.executed: tuple[float, float] | None = None
        self.last_t = -math.inf
        self.last_stamp = -math.inf

    def decision(self, t: float, depth: float, ref: int, stamp: float, bag: bool) -> str | None:
        finite = math.isfinite(t) and math.isfinite(stamp) and (bag or math.isfinite(depth))
        if not finite:
            return 'not_finite'
        if t < self.last_t or stamp < self.last_stamp:
            return 'time_backwards'
        self.last_t, self.last_stamp = t, stamp
        self.decisions.append(_RefDecision(t, math.nan if bag else depth, ref, stamp))
        return None

    def executed_depth(self, t: float, depth: float) -> str | None:
        if not (math.isfinite(t) and math.isfinite(depth)):
            return 'not_finite'
        if t < self.last_t:
            return 'time_backwards'
        self.last_t = t
        superseded = self.executed is not None
        self.executed = (t, depth)
        return 'executed_superseded' if superseded else None

    def weight(self, t: float, grams: float) -> tuple[int, float, float, float] | str:
        if not (math.isfinite(t) and math.isfinite(grams)):
            return 'not_finite'
        if t < self.last_t:
            return 'time_backwards'
        self.last_t = t
        executed, self.executed = self.executed, None
        anchor = executed[0] if executed is not None else t
        at_or_before = [d for d in self.decisions if d.t <= anchor]
        if not at_or_before:
            return 'no_pending_decision'
        d = at_or_before[-1]
        if d.used:
            return 'duplicate'
        d.used = True
        depth = executed[1] if executed is not None else d.depth
        if math.isnan(depth):
            return 'no_depth'
        return (d.ref, depth, grams, d.stamp)


_times = st.floats(-5.0, 30.0) | st.sampled_from([0.0, 0.0, math.nan, math.inf, -math.inf, 1e300])
_values = st.floats(0.0, 60.0) | st.sampled_from([math.nan, math.inf, -math.inf, -1.0, 1e12])
events = st.lists(
    st.tuples(
        st.sampled_from(['decision', 'image', 'executed', 'weight', 'weight']),
        _times,  # time step (added) or an absolute non-finite time
        _values,
        st.floats(-3.0, 3.0) | st.just(math.nan),  # stamp offset
    ),
    max_size=80,
)


@settings(max_examples=500, deadline=None)
@given(events)
def test_pairer_matches_the_literal_rule_on_any_event_stream(
    evs: list[tuple[str, float, float, float]],
) -> None:
    p: GraspPairer[int] = GraspPairer()
    ref = ReferencePairer()
    t = 0.0
    n_refs = 0
    grasps: list[LabelledGrasp[int]] = []
    tally: dict[str, int] = {}
    for kind, dt, value, stamp_off in evs:
        now = t + dt if math.isfinite(dt) and abs(dt) < 1e6 else dt
        if math.isfinite(now) and abs(now) < 1e6:
            t = now
        stamp = now + stamp_off
        if kind in ('decision', 'image'):
            bag = kind == 'image'
            got = (
                p.on_image(now, n_refs, stamp) if bag else p.on_decision(now, value, n_refs, stamp)
            )
            want = ref.decision(now, value, n_refs, stamp, bag)
            n_refs += 1
        elif kind == 'executed':
            got = p.on_executed_depth(now, value)
            want = ref.executed_depth(now, value)
        else:
            out = p.on_weight(now, value)
            want = ref.weight(now, value)
            got = out if isinstance(out, Rejection) else None
            if isinstance(out, LabelledGrasp):
                assert (out.ref, out.depth_mm, out.weight_g, out.t_s) == want
                grasps.append(out)
                continue
        assert (got.reason.value if got else None) == want
        if got is not None:
            tally[got.reason.value] = tally.get(got.reason.value, 0) + 1
    used = [g.ref for g in grasps]
    assert len(used) == len(set(used)), 'a decision was used twice'
    for g in grasps:
        assert all(math.isfinite(v) for v in (g.depth_mm, g.weight_g, g.t_s))
    assert [g.t_s for g in grasps] == sorted(g.t_s for g in grasps)
    assert [g.ref for g in grasps] == sorted(used)
    leftover = p.drain_unpaired() + p.finish()
    assert sorted(used + leftover) == list(range(n_refs)), 'an image was lost or counted twice'
    assert p.report.paired == len(grasps)
    assert {r.value: n for r, n in p.report.rejected.items() if n} == tally


def test_reference_pairer_agrees_on_a_hand_written_cycle() -> None:
    """Ground truth for the oracle itself: decide, execute, next image, weigh, duplicate."""
    ref = ReferencePairer()
    assert ref.decision(0.0, 20.0, 0, -0.1, bag=False) is None
    assert ref.executed_depth(1.0, 21.5) is None
    assert ref.decision(2.0, 30.0, 1, 1.9, bag=False) is None
    assert ref.weight(3.0, 7.5) == (0, 21.5, 7.5, -0.1)  # executed anchors before image 1
    assert ref.weight(4.0, 7.6) == (1, 30.0, 7.6, 1.9)
    assert ref.weight(5.0, 7.7) == 'duplicate'
    p: GraspPairer[int] = GraspPairer()
    p.on_decision(0.0, 20.0, 0, -0.1)
    p.on_executed_depth(1.0, 21.5)
    p.on_decision(2.0, 30.0, 1, 1.9)
    a, b, c = p.on_weight(3.0, 7.5), p.on_weight(4.0, 7.6), p.on_weight(5.0, 7.7)
    assert isinstance(a, LabelledGrasp) and (a.ref, a.depth_mm, a.t_s) == (0, 21.5, -0.1)
    assert isinstance(b, LabelledGrasp) and (b.ref, b.depth_mm) == (1, 30.0)
    assert isinstance(c, Rejection) and c.reason is Reject.DUPLICATE


@functools.cache
def _model() -> GraspModel:
    torch.set_num_threads(1)
    return GraspModel.load(tiny_model())


@st.composite
def accepted_images(draw: st.DrawFn) -> np.ndarray:
    """Arrays image_to_mm can return: any size, NaN holes, any positive finite float32 mm."""
    h, w = draw(st.integers(1, 40)), draw(st.integers(1, 40))
    mm = draw(
        st.sampled_from([1.0, 340.0, 65535.0, 1e-30, 1e30, 3.4e38])
        | st.floats(float(np.float32(1e-38)), float(np.float32(3.4e38)), width=32)
    )
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    relief = draw(st.sampled_from([0.0, 1e-3, 0.5, 1.0, 10.0]))
    with np.errstate(over='ignore'):
        img = (mm * (1 + relief * rng.uniform(-0.5, 0.5, (h, w)))).astype(np.float32)
    img[~np.isfinite(img) | (img <= 0)] = np.nan
    holes = draw(st.floats(0.0, 0.95))
    img[rng.random((h, w)) < holes] = np.nan
    if np.isnan(img).all():
        img[0, 0] = np.float32(mm) if np.isfinite(np.float32(mm)) else 1.0
    return img


@settings(max_examples=150, deadline=None)
@given(accepted_images())
def test_any_readable_image_gives_finite_features_and_predictions(image: np.ndarray) -> None:
    """Past the boundary, no image the node accepts makes the model emit NaN or Inf."""
    model = _model()
    feat = model.features(image[None])[0]
    assert np.isfinite(feat).all(), feat
    depths = np.linspace(model.config.depth_min_mm, model.config.depth_max_mm, 16)
    mu, sigma = TrendTracker(model).posterior.predict(model, feat, depths, 0.0)
    assert np.isfinite(mu).all() and np.isfinite(sigma).all() and np.all(sigma > 0), (mu, sigma)
    assert np.all(np.diff(mu) >= -1e-9 * np.abs(mu).max())
