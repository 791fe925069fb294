"""``~/reset_trend``: the decision right after the reply is made with the prior."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from node_harness import WAIT_S, cell_client, node_in_process, sim_images, wait_until

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_a_decision_after_the_reset_reply_uses_the_prior(tmp_path: Path) -> None:
    """Grasps still queued behind the journal's fsync when the reset comes cannot leak into
    the next decision: the reply means the reset holds for every decision after it."""
    images, times = sim_images(12)
    with (
        node_in_process(
            tmp_path, {'state_dir': str(tmp_path / 'state'), 'image_reliability': 'reliable'}
        ) as node,
        cell_client(beside=node) as c,
    ):
        c.wait_ready()
        probe = c.image(images[0], times[0])
        prior_rows, _ = c.decide(probe)
        for rounds in range(2):  # the second round checks the state after a reset too
            for img, t in zip(images[1:], times[1:], strict=True):
                c.decide(c.image(img, t + 100.0 * rounds))
                # paired before the reset (a topic and a service call are not ordered), the
                # updates still queued behind the journal's fsync on the worker
                c.weigh_paired(6.0)
            assert c.reset().success
            rows, _ = c.decide(probe)  # same image, same stamp: same features and time
            np.testing.assert_allclose(rows, prior_rows, rtol=0, atol=1e-9)
        n = 2 * (len(images) - 1)
        # /diagnostics is periodic: one status can count every grasp before the second reset
        wait_until(
            lambda: c.counter('labelled_grasps_total') == n and c.counter('trend_resets') == 2,
            WAIT_S,
            'every grasp and both resets in /diagnostics',
        )
        assert node.poll() is None
