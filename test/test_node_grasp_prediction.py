"""``grasp/prediction`` and ``trend/stamped`` over DDS: stamped, SI, the same numbers."""

from __future__ import annotations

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

from trendid_ros.core.policy import in_tolerance_probability

pytestmark = [pytest.mark.ros, pytest.mark.slow]

TARGET_G, TOL_G = 6.0, 0.75


def test_grasp_prediction_matches_the_decision(tmp_path: Path) -> None:
    images, times = sim_images(3)
    params = {'target_weight_g': TARGET_G, 'tolerance_g': TOL_G, 'image_reliability': 'reliable'}
    with (
        node_in_process(tmp_path, params) as node,
        cell_client(beside=node) as c,
        log_on_failure(node),
    ):
        c.wait_ready()
        for i, (img, t) in enumerate(zip(images, times, strict=True)):
            msg = c.image(img, t)
            msg.header.frame_id = f'depth_camera_{i}'
            rows, depth_mm = c.decide(msg)
            # Published before the other two, so it is here or on its way.
            wait_until(lambda i=i: len(c.grasp_predictions) > i, WAIT_S, 'grasp/prediction')
            got = c.grasp_predictions[i]
            assert got.header == msg.header  # stamp and frame_id, unchanged
            # The same float64 numbers divided by 1000: equal to the last ulp or two.
            np.testing.assert_allclose(got.depths_m, rows[:, 0] / 1000, rtol=1e-15)
            np.testing.assert_allclose(got.mean_kg, rows[:, 1] / 1000, rtol=1e-15)
            np.testing.assert_allclose(got.std_kg, rows[:, 2] / 1000, rtol=1e-15)
            want_p = in_tolerance_probability(rows[:, 1], rows[:, 2], TARGET_G, TOL_G)
            np.testing.assert_allclose(got.p_in_tolerance, want_p, rtol=1e-12, atol=1e-300)
            assert (got.target_kg, got.tolerance_kg) == (TARGET_G / 1000, TOL_G / 1000)
            assert got.chosen_depth_m == depth_mm / 1000
            assert got.depths_m[got.chosen_index] == got.chosen_depth_m
        assert node.poll() is None


def test_trend_stamped_is_the_trend_state_with_its_covariance(tmp_path: Path) -> None:
    images, times = sim_images(4)
    with (
        node_in_process(tmp_path, {'image_reliability': 'reliable'}) as node,
        cell_client(beside=node) as c,
        log_on_failure(node),
    ):
        c.wait_ready()
        wait_until(lambda: len(c.trend_states) >= 1, WAIT_S, 'the start state')
        start = c.trend_states[-1]
        assert start.grasps_in_window == start.grasps_in_lot == 0
        for img, t in zip(images, times, strict=True):
            n, m = len(c.trend_states), len(c.trends)
            c.decide(c.image(img, t))
            c.weigh(6.0)
            wait_until(lambda n=n: len(c.trend_states) > n, WAIT_S, 'trend/stamped')
            wait_until(lambda m=m: len(c.trends) > m, WAIT_S, 'trend/state')
            got, rows = c.trend_states[-1], c.trends[-1]
            np.testing.assert_array_equal(got.z, rows[0])  # the same float64 numbers
            np.testing.assert_array_equal(got.z_dot, rows[1])
            k = 2 * len(got.z)
            cov = np.array(got.covariance).reshape(k, k)
            np.testing.assert_allclose(cov, cov.T, rtol=1e-9, atol=1e-15)
            assert np.all(np.linalg.eigvalsh(cov) > 0)
            stamp = got.header.stamp.sec + 1e-9 * got.header.stamp.nanosec
            assert stamp == pytest.approx(t, abs=1e-6)  # the grasp image's stamp
        assert got.grasps_in_lot == len(images) == got.grasps_in_window
        assert c.reset().success
        wait_until(lambda: c.trend_states[-1].grasps_in_lot == 0, WAIT_S, 'the reset state')
