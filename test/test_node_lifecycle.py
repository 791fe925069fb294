"""The managed node: lifecycle transitions driven over DDS with lifecycle_msgs services."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from node_harness import (
    RESEND_S,
    WAIT_S,
    CellClient,
    cell_client,
    log_on_failure,
    node_in_process,
    sim_images,
    start_node,
    wait_until,
)

from trendid_ros.nodes import topics

pytestmark = [pytest.mark.ros, pytest.mark.slow]

NODE = f'/{topics.NODE_NAME}'


class Lifecycle:
    """ChangeState / GetState clients of the node, on the test's client node."""

    def __init__(self, c: CellClient) -> None:
        self._c = c
        self._change = c.create_client(ChangeState, f'{NODE}/change_state')
        self._get = c.create_client(GetState, f'{NODE}/get_state')

    def state(self) -> str:
        answer = self._c._call(self._get, GetState.Request(), resend_s=RESEND_S)
        return str(answer.current_state.label)

    def change(self, transition: int) -> bool:
        req = ChangeState.Request(transition=Transition(id=transition))
        return bool(self._c._call(self._change, req).success)


def _cycle(c: CellClient, image: np.ndarray, t_s: float, grams: float) -> None:
    n = c.counter('trend_updates')
    c.decide(c.image(image, t_s))
    c.weigh(grams)
    wait_until(lambda: c.counter('trend_updates') > n, WAIT_S, 'the Trend update')


def test_transitions_configure_activate_deactivate_cleanup_shutdown(tmp_path: Path) -> None:
    images, times = sim_images(6)
    params = {'autostart': False, 'state_dir': str(tmp_path / 'state')}
    with (
        node_in_process(tmp_path, params) as node,
        cell_client(beside=node) as c,
        log_on_failure(node),
    ):
        life = Lifecycle(c)
        assert life.state() == 'unconfigured'
        assert c.pub_image.get_subscription_count() == 0 and not c.trends

        assert life.change(Transition.TRANSITION_CONFIGURE)
        assert life.state() == 'inactive'
        wait_until(lambda: c.counter('decisions') == 0, WAIT_S, 'diagnostics while inactive')
        assert c.diag['lifecycle_state'] == 'inactive'
        assert c.pub_image.get_subscription_count() == 0  # not answering yet

        assert life.change(Transition.TRANSITION_ACTIVATE)
        assert life.state() == 'active'
        c.wait_ready()
        for i in range(3):
            _cycle(c, images[i], times[i], 6.0 + i)
        wait_until(lambda: c.diag.get('lifecycle_state') == 'active', WAIT_S, 'active status')
        trend = c.trends[-1].copy()

        assert life.change(Transition.TRANSITION_DEACTIVATE)
        assert life.state() == 'inactive'
        wait_until(
            lambda: (
                c.pub_image.get_subscription_count() == 0 and not c.reset_client.service_is_ready()
            ),
            WAIT_S,
            'the subscriptions and the reset service to go',
        )
        wait_until(lambda: c.diag.get('lifecycle_state') == 'inactive', WAIT_S, 'inactive')
        decisions = c.counter('decisions')
        c.pub_image.publish(c.image(images[3], times[3]))  # nobody takes it

        assert life.change(Transition.TRANSITION_ACTIVATE)  # same state as before
        wait_until(lambda: c.diag.get('lifecycle_state') == 'active', WAIT_S, 'active')
        assert c.counter('decisions') == decisions
        rows, _ = c.decide(c.image(images[3], times[3]))
        assert rows.shape == (64, 3)
        np.testing.assert_array_equal(c.trends[-1], trend)

        assert life.change(Transition.TRANSITION_DEACTIVATE)
        assert life.change(Transition.TRANSITION_CLEANUP)
        assert life.state() == 'unconfigured'
        wait_until(lambda: 'model and journal released' in node.log_text(), WAIT_S, 'cleanup')
        n = len(c.trends)
        assert life.change(Transition.TRANSITION_CONFIGURE)  # reloads model and journal
        assert life.change(Transition.TRANSITION_ACTIVATE)
        wait_until(lambda: len(c.trends) > n, WAIT_S, 'the refitted Trend state')
        np.testing.assert_allclose(c.trends[-1], trend, atol=1e-9)
        assert 'journal ' in node.log_text() and '3 labelled grasps' in node.log_text()

        assert life.change(Transition.TRANSITION_ACTIVE_SHUTDOWN)
        assert node.wait(WAIT_S) == 0


def test_a_failed_configure_answers_and_keeps_the_node_unconfigured(tmp_path: Path) -> None:
    params = {'autostart': False, 'tolerance_g': -3.0}
    with start_node(tmp_path, params) as node, cell_client() as c, log_on_failure(node):
        life = Lifecycle(c)
        assert life.state() == 'unconfigured'
        assert not life.change(Transition.TRANSITION_CONFIGURE)
        assert life.state() == 'unconfigured'
        assert 'cannot configure: parameter tolerance_g refused: ' in node.log_text()
        assert node.poll() is None
        assert life.change(Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
        assert node.wait(WAIT_S) == 0


def test_autostart_is_an_active_node(tmp_path: Path) -> None:
    with start_node(tmp_path) as node, cell_client() as c, log_on_failure(node):
        c.wait_ready()
        assert Lifecycle(c).state() == 'active'
        assert c.diag['lifecycle_state'] == 'active'
