"""Hostile input at the running node, over DDS: it keeps serving and counts every one.

One node (a real ``GraspWeightNode`` with a journal, in the test process:
test/node_in_process.py), one cell client beside it. Each kind of malformed or hostile
message below is sent on its own, then:

- ``/diagnostics`` shows exactly one more ``rejected.<reason>`` for it (or, for the kinds a
  careful node must accept, none at all),
- a valid image sent right after it is answered (K x 3 finite prediction, a depth in range),
- the Trend state is unchanged: no ``trend/state`` message, no Trend update, same values.

At the end the journal holds the one valid labelled grasp of the sequence and nothing else.
Also: the node process refuses a code-carrying or truncated checkpoint at start (exit 1, the
marker file of the payload never appears), and the node resumes from a torn journal.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import rclpy
import torch
from geometry_msgs.msg import WrenchStamped
from node_harness import (
    WAIT_S,
    CellClient,
    cell_client,
    node_in_process,
    sim_images,
    start_node,
    tiny_model,
    wait_until,
)
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Image

from trendid_ros.core.session import Grasp
from trendid_ros.nodes import ros_messages, topics
from trendid_ros.nodes.journal import JOURNAL_NAME, Journal, decode_record

pytestmark = [pytest.mark.ros, pytest.mark.slow]

FAST_DIAG = {'diagnostics_period_s': 0.2}


@dataclass(frozen=True)
class Kind:
    """One kind of hostile input: what it is, how to send it, the reason it must be counted."""

    name: str
    """What is sent."""
    send: Callable[[CellClient, float], None]
    """Publishes it (the second argument is a fresh, increasing image stamp)."""
    reason: str | None
    """Diagnostics reason it must be counted under; None: a careful node accepts it."""
    result: str = ''
    """What happens, when it is not a rejection or an answered image."""


def _img(c: CellClient, t: float, shape: tuple[int, int] = (48, 64), mm: float = 340.0) -> Image:
    rng = np.random.default_rng(int(t * 1000) % 2**32)
    return c.image((mm + rng.normal(0, 3, shape)).astype(np.float32), t)


def _edit(**fields: object) -> Callable[[CellClient, float], None]:
    def send(c: CellClient, t: float) -> None:
        msg = _img(c, t)
        for k, v in fields.items():
            setattr(msg, k, v)
        c.pub_image.publish(msg)

    return send


def _raw32(values: float) -> Callable[[CellClient, float], None]:
    """A 32FC1 image of metres ``values`` everywhere, sent as raw bytes."""

    def send(c: CellClient, t: float) -> None:
        msg = Image(height=40, width=40, encoding='32FC1', step=160)
        msg.data = np.full((40, 40), values, '<f4').tobytes()
        msg.header.stamp = ros_messages.s_to_stamp(t)
        c.pub_image.publish(msg)

    return send


def _big_endian(c: CellClient, t: float) -> None:
    arr = (340 + np.random.default_rng(1).normal(0, 3, (48, 64))).astype('>u2')
    msg = Image(height=48, width=64, encoding='16UC1', step=128, is_bigendian=1)
    msg.data = arr.tobytes()
    msg.header.stamp = ros_messages.s_to_stamp(t)
    c.pub_image.publish(msg)


def _weight(g: float) -> Callable[[CellClient, float], None]:
    return lambda c, t: c.weigh(g)


def _executed(mm: float) -> Callable[[CellClient, float], None]:
    return lambda c, t: c.execute(mm)


def _stale(c: CellClient, t: float) -> None:
    c.pub_image.publish(_img(c, t - 50.0))


def _wrench_on_float_topic(c: CellClient, t: float) -> None:
    """A WrenchStamped on scale/weight while the node expects Float64: DDS never matches it.

    Sent from a participant of its own (one participant cannot hold two types on a topic).
    """
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        other = rclpy.create_node('wrong_type_scale', context=context)
        pub = other.create_publisher(WrenchStamped, topics.WEIGHT, QoSProfile(depth=10))
        for _ in range(5):
            pub.publish(ros_messages.g_to_wrench(7.0))
            time.sleep(0.05)
        other.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


IMAGE_KINDS = [
    Kind('encoding rgb8', _edit(encoding='rgb8'), 'image_encoding'),
    Kind('encoding 16SC1 (signed)', _edit(encoding='16SC1'), 'image_encoding'),
    Kind('encoding empty string', _edit(encoding=''), 'image_encoding'),
    Kind('step shorter than a row', _edit(step=127), 'image_size'),
    Kind('data one byte short', lambda c, t: _short(c, t, -1), 'image_size'),
    Kind('data longer than step x height', lambda c, t: _short(c, t, +64), 'image_size'),
    Kind(
        'gigantic 2^31 x 2^31 claimed, 100 bytes sent',
        _edit(height=2**31 - 1, width=2**31 - 1, step=2**32 - 1, data=bytes(100)),
        'image_size',
    ),
    Kind('0 x 0 image', _edit(height=0, width=0, step=0, data=b''), 'image_empty'),
    Kind('all-NaN 32FC1', _raw32(math.nan), 'image_invalid'),
    Kind('all +Inf 32FC1', _raw32(math.inf), 'image_invalid'),
    Kind('negative metres 32FC1', _raw32(-0.3), 'image_invalid'),
    Kind('all-zero 16UC1 (no reading)', lambda c, t: _zeros(c, t), 'image_invalid'),
    Kind('stamp 50 s before the last one', _stale, 'image_time_backwards'),
]
WEIGHT_KINDS = [
    Kind('weight NaN', _weight(math.nan), 'weight_not_finite'),
    Kind('weight +Inf', _weight(math.inf), 'weight_not_finite'),
    Kind('weight -Inf', _weight(-math.inf), 'weight_not_finite'),
    Kind('weight -3 g', _weight(-3.0), 'weight_negative'),
    Kind('weight 1e12 g', _weight(1e12), 'weight_absurd'),
    Kind('executed depth NaN', _executed(math.nan), 'executed_depth_not_finite'),
    Kind('executed depth -5 mm', _executed(-5.0), 'executed_depth_out_of_range'),
    Kind('executed depth 1e6 mm', _executed(1e6), 'executed_depth_out_of_range'),
    Kind(
        'executed depth 400 mm (model range ~10-50)',
        _executed(400.0),
        'executed_depth_out_of_range',
    ),
    Kind(
        'WrenchStamped on the Float64 weight topic',
        _wrench_on_float_topic,
        None,
        'never delivered (DDS does not match the types), nothing counted',
    ),
]
ACCEPTED_KINDS = [
    Kind('16UC1 big-endian', _big_endian, None),
    Kind('odd size 37 x 91', lambda c, t: c.pub_image.publish(_img(c, t, (37, 91))), None),
    Kind('640 x 480', lambda c, t: c.pub_image.publish(_img(c, t, (480, 640))), None),
    Kind('32FC1 1e30 m (finite, absurdly far)', _raw32(1e30), None),
]


def _short(c: CellClient, t: float, delta: int) -> None:
    msg = _img(c, t)
    data = bytes(msg.data)
    msg.data = data[:delta] if delta < 0 else data + bytes(delta)
    c.pub_image.publish(msg)


def _zeros(c: CellClient, t: float) -> None:
    c.pub_image.publish(c.image(np.zeros((40, 40), np.float32), t))


def _rejections(c: CellClient) -> dict[str, int]:
    return {k[9:]: int(v) for k, v in dict(c.diag).items() if k.startswith('rejected.')}


class Campaign:
    """Sends kinds one by one with the checks of the module docstring; records the results."""

    def __init__(self, c: CellClient) -> None:
        self.c = c
        self.t = 1000.0
        self.expected: dict[str, int] = {}
        self.results: list[tuple[str, str]] = []

    def stamp(self) -> float:
        self.t += 0.25
        return self.t

    def valid_image_is_answered(self) -> None:
        rows, depth = self.c.decide(_img(self.c, self.stamp()))
        assert rows.shape == (64, 3) and np.isfinite(rows).all()
        assert rows[0, 0] <= depth <= rows[-1, 0]

    def _answered(self, n_rows: int, timeout_s: float) -> bool:
        try:
            wait_until(lambda: len(self.c.predictions) > n_rows, timeout_s, 'a decision')
        except AssertionError:
            return False
        return True

    def send(self, k: Kind, answered: bool = False) -> None:
        c = self.c
        n_rows = len(c.predictions)
        wait_until(lambda: c.counter('decisions') == n_rows, WAIT_S, 'diagnostics to catch up')
        trends, value = len(c.trends), c.trends[-1].copy()
        updates = c.counter('trend_updates')
        k.send(c, self.stamp())
        if k.reason is not None:
            self.expected[k.reason] = self.expected.get(k.reason, 0) + 1
        want = dict(self.expected)
        wait_until(lambda: _rejections(c) == want, WAIT_S, f'{k.name}: rejections {want}')
        if answered:  # an accepted image: its own decision comes, finite
            for _ in range(20):  # best effort: a lone 614 kB image is often lost on loopback
                if self._answered(n_rows, 0.3):
                    break
                k.send(c, self.stamp())
            wait_until(lambda: len(c.predictions) > n_rows, WAIT_S, f'{k.name}: a decision')
            assert np.isfinite(c.predictions[-1]).all(), f'{k.name}: {c.predictions[-1]}'
        else:
            assert c.counter('decisions') == n_rows, f'{k.name}: answered'
        self.valid_image_is_answered()
        assert len(c.trends) == trends, f'{k.name}: trend/state was published'
        np.testing.assert_array_equal(c.trends[-1], value)
        assert c.counter('trend_updates') == updates, f'{k.name}: a Trend update ran'
        result = k.result or 'accepted, answered (finite prediction)'
        self.results.append((k.name, f'rejected.{k.reason}' if k.reason else result))


def test_every_hostile_input_is_counted_and_the_node_keeps_serving(tmp_path: Path) -> None:
    state = tmp_path / 'state'
    images, _ = sim_images(2)
    with (
        node_in_process(tmp_path, {'state_dir': str(state), **FAST_DIAG}) as node,
        cell_client(beside=node) as c,
    ):
        c.wait_ready()
        seq = Campaign(c)
        # No decision yet: a weight has nothing to pair with.
        seq.send(Kind('weight with no decision', _weight(5.0), 'weight_no_pending_decision'))
        for k in IMAGE_KINDS + WEIGHT_KINDS:
            seq.send(k)
        for k in ACCEPTED_KINDS:
            seq.send(k, answered=True)
        # Duplicate stamp: the same stamp twice is a repeated frame, answered both times.
        t = seq.stamp()
        c.decide(_img(c, t))
        seq.send(Kind('image with a duplicate stamp', lambda c, _: _dup(c, t), None), True)

        # One valid labelled grasp (the Trend moves once), then a second weight for it.
        updates = c.counter('trend_updates')
        c.decide(c.image(images[0], seq.stamp()))
        c.execute(30.0)
        c.weigh(6.25)
        wait_until(lambda: c.counter('trend_updates') == updates + 1, WAIT_S, 'the valid grasp')
        seq.send(Kind('second weight for a used decision', _weight(6.5), 'weight_duplicate'))

        assert c.counter('labelled_grasps_total') == 1
        assert c.counter('rejected_total') == sum(seq.expected.values())
        assert node.poll() is None, node.log_text()
        assert node.stop() == 0
    kinds = [name for name, _ in seq.results]
    assert len(kinds) >= 12 + len(ACCEPTED_KINDS)
    j = Journal(state)
    assert j.report.grasps == 1 and j.since_reset[0].weight_g == 6.25
    assert j.since_reset[0].depth_mm == 30.0
    print('\nRELIABILITY live inputs:')
    for name, result in seq.results:
        print(f'  {name}: {result}')


def _dup(c: CellClient, t: float) -> None:
    c.pub_image.publish(_img(c, t))


class Payload:
    """Unpickling this would create ``marker`` (see test_reliability_checkpoint)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[object, tuple[str]]:
        return (exec, (f'open({str(self.marker)!r}, "w").write("code ran")',))


def test_node_refuses_hostile_and_truncated_checkpoints_at_start(tmp_path: Path) -> None:
    marker = tmp_path / 'payload_ran'
    evil = tmp_path / 'evil.pt'
    blob = torch.load(tiny_model(), weights_only=True)
    blob['info'] = {'seconds': Payload(marker)}
    torch.save(blob, evil)
    cut = tmp_path / 'cut.pt'
    cut.write_bytes(Path(tiny_model()).read_bytes()[:5000])
    for path in (evil, cut):
        with start_node(tmp_path, {'model_path': str(path)}) as node:
            assert node.wait(30.0) == 1, node.log_text()
            log = node.log_text()
        assert 'cannot start' in log and str(path) in log, log
        assert 'Traceback' not in log, log
    assert not marker.exists(), 'the node executed code from a checkpoint'


def test_node_resumes_from_a_torn_journal(tmp_path: Path) -> None:
    state = tmp_path / 'state'
    images, times = sim_images(6)
    j = Journal(state)
    for i in range(6):
        j.append_grasp(Grasp(images[i], 20.0 + 4 * i, 5.0 + i, times[i]))
    j.close()
    path = state / JOURNAL_NAME
    data = path.read_bytes()
    last = data.rstrip(b'\n').rfind(b'\n') + 1
    path.write_bytes(data[: last + (len(data) - last) // 3])  # kill -9 in mid-append
    with (
        node_in_process(tmp_path, {'state_dir': str(state), **FAST_DIAG}) as node,
        cell_client(beside=node) as c,
    ):
        c.wait_ready()
        wait_until(lambda: c.counter('labelled_grasps_resumed') == 5, WAIT_S, '5 resumed')
        rows, _ = c.decide(c.image(images[5], times[5] + 1.0))
        assert np.isfinite(rows).all()
        assert 'torn' in node.log_text()
        assert node.stop() == 0
    after = path.read_bytes()
    assert after[:last] == data[:last]  # the torn tail cut, the intact records kept
    added = [decode_record(line) for line in after[last:].splitlines()]
    assert [r and r['kind'] for r in added] == ['calibration']  # journaled at configure
