"""Every bad input the node can get, sent to a running node that keeps serving."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from node_harness import (
    WAIT_S,
    cell_client,
    log_on_failure,
    node_in_process,
    sim_images,
    wait_until,
)
from sensor_msgs.msg import Image

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _counts(client, prefix: str = 'rejected.') -> dict[str, int]:
    return {k[len(prefix) :]: int(v) for k, v in client.diag.items() if k.startswith(prefix)}


def test_bad_inputs_are_rejected_by_reason_and_the_node_keeps_serving(tmp_path: Path) -> None:
    images, times = sim_images(4)
    with (
        # reliable images: best-effort 640x480 frames are often lost on a busy host
        node_in_process(
            tmp_path,
            {
                'state_dir': str(tmp_path / 'state'),
                'image_reliability': 'reliable',
                'diagnostics_period_s': 0.2,  # a rejection shows in the next status
            },
        ) as node,
        cell_client(beside=node) as c,
        log_on_failure(node),
    ):
        c.wait_ready()
        trend0 = c.trends[-1].copy()
        good = c.image(images[0], times[0])

        def valid_cycle_still_works() -> None:
            rows, _ = c.decide(good)
            assert rows.shape == (64, 3) and np.all(np.isfinite(rows))

        expected: dict[str, int] = {}

        def bad(reason: str, msg: Image) -> None:
            c.no_decision(msg)
            expected[reason] = expected.get(reason, 0) + 1

        for enc in ('rgb8', 'mono8', '8UC1'):
            m = c.image(images[0], times[0])
            m.encoding = enc
            bad('image_encoding', m)
        m = c.image(images[0], times[0])
        m.step = m.step - 2
        bad('image_size', m)
        m = c.image(images[0], times[0])
        m.data = bytes(m.data)[:-10]
        bad('image_size', m)
        m = c.image(images[0], times[0])
        m.height, m.width, m.step, m.data = 0, 0, 0, b''
        bad('image_empty', m)
        bad('image_invalid', c.image(np.full((48, 48), np.nan, np.float32), times[0], '32FC1'))
        bad('image_invalid', c.image(np.zeros((48, 48), np.float32), times[0]))  # all 0 = invalid
        valid_cycle_still_works()

        # Weights: bad values, then one with no pending decision (the last one was consumed).
        c.weigh(math.nan)
        c.weigh(-3.0)
        c.weigh(1e7)
        c.weigh(math.inf)
        expected.update(weight_not_finite=2, weight_negative=1, weight_absurd=1)
        c.execute(math.nan)
        c.execute(-5.0)
        expected.update(executed_depth_not_finite=1, executed_depth_out_of_range=1)
        wait_until(lambda: _counts(c) == expected, WAIT_S, f'rejections {expected}')
        assert c.counter('labelled_grasps_total') == 0 and c.counter('trend_updates') == 0

        # One valid labelled grasp: it pairs; a second weight for it has no pending decision.
        c.execute(25.0)
        c.weigh(6.0)
        wait_until(lambda: c.counter('trend_updates') == 1, WAIT_S, 'one Trend update')
        c.weigh(6.5)
        expected['weight_duplicate'] = 1
        rows, _ = c.decide(c.image(images[1], times[1]))

        # Time going backwards: an image stamped before the last one.
        bad('image_time_backwards', c.image(images[2], times[0] - 100.0))
        c.weigh(5.0)  # pairs with the decision on images[1]
        wait_until(lambda: c.counter('trend_updates') == 2, WAIT_S, 'two Trend updates')

        # A huge and an odd-sized image are fine (the model crops and resizes).
        for shape in ((480, 640), (37, 91)):
            big = np.full(shape, 380.0, np.float32) + np.random.default_rng(0).normal(0, 2, shape)
            rows, _ = c.decide(c.image(big.astype(np.float32), times[3]))
            assert rows.shape == (64, 3) and np.all(np.isfinite(rows))

        wait_until(lambda: _counts(c) == expected, WAIT_S, f'rejections {expected}')
        assert c.counter('labelled_grasps_total') == 2
        assert c.counter('rejected_total') == sum(expected.values())
        assert node.poll() is None, node.log_text()
        log = node.log_text()
        assert 'rejected input [image_encoding]' in log
        assert log.count('rejected input [image_encoding]') == 1  # throttled per reason
        assert not np.array_equal(c.trends[-1], trend0)  # the two good grasps moved it
        assert len(c.trends) == 3  # start + two updates: no rejection touched the Trend
        code = node.stop()
    assert code == 0
