"""Shared by the node tests: a tiny trained model, the node (a real process, or inside the
test process: :func:`node_in_process`), and a client.

The client is an rclpy node in the test process (its own Context, spun on a thread) that
plays the cell: it publishes images, executed depths and weights, listens to everything the
node publishes, and calls its parameter and reset services. DDS isolation comes from
conftest (children inherit the environment).
"""

from __future__ import annotations

import fcntl
import functools
import os
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import Trigger
from trendid_interfaces.msg import GraspPrediction, LotChange, LotStart, PackStatus, TrendState

from trendid_ros.nodes import process, ros_messages, topics
from trendid_ros.nodes.diagnostics import status_of, values_of
from trendid_ros.nodes.spinner import background_spinner

if TYPE_CHECKING:  # the node module imports torch: a client-only process does without it
    from node_in_process import InProcessNode

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]
BAGS = REPO / 'bags'


@functools.cache
def tiny_model(seed_offset: int = 0) -> Path:
    """A quickly trained checkpoint (~5 s on one thread): once per test run.

    ``seed_offset`` > 0: another model of the same data and config (training seed + it), e.g.
    the candidate of a model swap. Under pytest-xdist the workers of one run share it: the
    first to ask trains it, under a file lock, in a folder named by the run's id; the others
    wait for it and load the file.
    """
    name = f'tiny{seed_offset or ""}.pt'
    run = os.environ.get('PYTEST_XDIST_TESTRUNUID')
    if run is None:
        return _train_tiny(Path(tempfile.mkdtemp(prefix='trendid_model_')) / name, seed_offset)
    folder = Path(tempfile.gettempdir()) / f'trendid_model_{run}'
    folder.mkdir(exist_ok=True)
    path = folder / name
    with open(folder / f'{name}.lock', 'w') as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if not path.is_file():  # (the checkpoint is written atomically)
            _train_tiny(path, seed_offset)
    return path


def _train_tiny(path: Path, seed_offset: int = 0) -> Path:
    import torch

    from trendid_ros.core.model import TrainConfig, select_and_train
    from trendid_ros.core.sim import SimConfig, generate_dataset

    sessions = generate_dataset(SimConfig(sessions_per_material=2, grasps_per_session=30))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small nets: threads only contend with the other test workers
    # inputs cnn: a volume model trained on several factories has no default footprint, so
    # every node would need calibration parameters (test_node_calibration trains its own)
    tc = TrainConfig().quick()
    tc = replace(tc, model=replace(tc.model, inputs='cnn'), seed=tc.seed + seed_offset)
    try:
        select_and_train(sessions, tc).save(path)
    finally:
        torch.set_num_threads(threads)
    return path


def start_node(
    log_dir: Path, params: dict[str, Any] | None = None, extra: list[str] | None = None
) -> process.RosProcess:
    """``grasp_weight_node --ros-args -p ...`` exactly as a user runs it."""
    p = {'model_path': str(tiny_model()), **(params or {})}
    cmd = [str(BIN / 'grasp_weight_node'), *process.ros_args(p), *(extra or [])]
    return process.RosProcess(cmd, log_dir / f'node_{time.monotonic_ns()}.log', dict(_env()))


def node_in_process(
    log_dir: Path, params: dict[str, Any] | None = None, extra: list[str] | None = None
) -> InProcessNode:
    """The node of :func:`start_node`, with the same arguments, inside the test process.

    For the tests whose subject is the node's behaviour rather than crossing processes; the
    client joins its Context (``cell_client(beside=node)``). test/node_in_process.py says how.
    """
    from node_in_process import InProcessNode

    p = {'model_path': str(tiny_model()), **(params or {})}
    args = [*process.ros_args(p), *(extra or [])]
    return InProcessNode(args, log_dir / f'node_{time.monotonic_ns()}.log')


def start_sim_cell(log_dir: Path, params: dict[str, Any]) -> process.RosProcess:
    """``sim_cell --ros-args -p ...``."""
    cmd = [str(BIN / 'sim_cell'), *process.ros_args(params)]
    return process.RosProcess(cmd, log_dir / f'sim_cell_{time.monotonic_ns()}.log', dict(_env()))


def _env() -> dict[str, str]:
    return dict(os.environ)


SOAK = 'reliability_soak'
"""xdist group of the soak and kill -9 tests: one worker runs them, one after the other."""

RESEND_S = 5.0
"""An unanswered request that changes nothing is sent again after this long (CellClient._call)."""

WAIT_S = 60.0
"""How long a test waits for an event it asserts: it returns as soon as the event happens, so
this only bounds a failing test, and is generous for a machine under load."""


def wait_until(pred: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout_s} s waiting for {what}')
        time.sleep(0.02)


class CellClient(Node):
    """The test's side of the grasp cycle (module docstring)."""

    def __init__(self, context: rclpy.Context, wrench: bool = False) -> None:
        super().__init__('test_cell_client', context=context)
        self.predictions: list[np.ndarray] = []
        self.grasp_predictions: list[GraspPrediction] = []
        self.trend_states: list[TrendState] = []
        self.depths: list[float] = []
        self.trends: list[np.ndarray] = []
        self.lot_changes: list[LotChange] = []
        self.packs: list[PackStatus] = []
        self.diag: dict[str, str] = {}
        self.diag_level = b''
        """Level of the newest status (DiagnosticStatus.OK/WARN/ERROR)."""
        self._lock = threading.Lock()
        self._leave: Callable[[], None] | None = None
        """Closes the client's own spinner (set by :func:`cell_client`)."""
        self.pub_image = self.create_publisher(Image, topics.IMAGE, topics.PUBLISHER_IMAGE_QOS)
        self.pub_exec = self.create_publisher(
            Float64, topics.EXECUTED_DEPTH, topics.ORDERED_EVENT_QOS
        )
        self.pub_weight = self.create_publisher(
            WrenchStamped if wrench else Float64, topics.WEIGHT, topics.EVENT_QOS
        )
        self.pub_lot_start = self.create_publisher(LotStart, topics.LOT_START, topics.EVENT_QOS)
        self.create_subscription(
            Float64MultiArray,
            topics.PREDICTION,
            lambda m: self._add(self.predictions, ros_messages.prediction_from_msg(m)),
            topics.EVENT_LISTENER_QOS,
        )
        self.create_subscription(
            GraspPrediction,
            topics.GRASP_PREDICTION,
            lambda m: self._add(self.grasp_predictions, m),
            topics.EVENT_LISTENER_QOS,
        )
        self.create_subscription(
            TrendState,
            topics.TREND_STAMPED,
            lambda m: self._add(self.trend_states, m),
            topics.TREND_LISTENER_QOS,
        )
        self.create_subscription(
            Float64,
            topics.INSERTION_DEPTH,
            lambda m: self._add(self.depths, m.data),
            topics.EVENT_LISTENER_QOS,
        )
        self.create_subscription(
            Float64MultiArray,
            topics.TREND,
            lambda m: self._add(self.trends, ros_messages.trend_from_msg(m)),
            topics.TREND_LISTENER_QOS,
        )
        self.create_subscription(
            LotChange,
            topics.LOT_CHANGE,
            lambda m: self._add(self.lot_changes, m),
            topics.LOT_QOS,
        )
        self.create_subscription(
            PackStatus,
            topics.PACK,
            lambda m: self._add(self.packs, m),
            topics.EVENT_LISTENER_QOS,
        )
        self.create_subscription(
            DiagnosticArray, topics.DIAGNOSTICS, self._on_diag, topics.DIAGNOSTICS_QOS
        )
        node = f'/{topics.NODE_NAME}'
        self.reset_client = self.create_client(Trigger, f'{node}/reset_trend')
        self.set_client = self.create_client(SetParameters, f'{node}/set_parameters')
        self.get_client = self.create_client(GetParameters, f'{node}/get_parameters')

    def _add(self, target: list[Any], value: Any) -> None:
        with self._lock:
            target.append(value)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        values = values_of(msg, topics.NODE_NAME)
        status = status_of(msg, topics.NODE_NAME)
        if values is not None and status is not None:
            with self._lock:
                self.diag = values
                self.diag_level = status.level

    def leave(self) -> None:
        """Leave DDS now, before the test kills the node by SIGKILL.

        The client's node, and with it (the last node of its Context) its DDS participant, is
        destroyed while the node is still alive; the ``cell_client`` block's exit then has
        nothing left to do, and the client must not be used any more. Tearing a client down
        right after its peer died by SIGKILL can crash inside rmw/Fast DDS (a segfault in
        ``destroy_node``: test/peers/kill_client.py), which takes the pytest worker with it.
        """
        assert self._leave is not None, 'leave() needs a client with a Context of its own'
        self._leave()

    def counter(self, key: str) -> int:
        with self._lock:
            return int(self.diag.get(key, '-1'))

    def wait_ready(self, timeout_s: float = WAIT_S) -> None:
        wait_until(
            lambda: (
                self.pub_image.get_subscription_count() > 0
                and self.pub_weight.get_subscription_count() > 0
                and self.counter('decisions') >= 0
                and len(self.trends) > 0
            ),
            timeout_s,
            'the node to come up',
        )

    def image(self, image_mm: np.ndarray, t_s: float, encoding: str = '16UC1') -> Image:
        msg = ros_messages.mm_to_image(image_mm, encoding)
        msg.header.stamp = ros_messages.s_to_stamp(t_s)
        return msg

    def decide(self, msg: Image, timeout_s: float = 10.0) -> tuple[np.ndarray, float]:
        """Publish an image (again if lost) until the node answers; (K x 3 rows, depth)."""
        for _ in range(3):
            n = len(self.depths), len(self.predictions)
            self.pub_image.publish(msg)
            try:
                wait_until(
                    lambda n=n: len(self.depths) > n[0] and len(self.predictions) > n[1],
                    timeout_s,
                    'a decision',
                )
            except AssertionError:
                continue
            with self._lock:
                return self.predictions[-1], self.depths[-1]
        raise AssertionError('no decision for the image after 3 tries')

    def no_decision(self, msg: Image, timeout_s: float = WAIT_S) -> None:
        """Publish an image; assert that the node counts it as rejected and does not answer it.

        Waits on the event (the node's ``rejected_total`` growing in ``/diagnostics``), so it
        holds however slow the machine is; with reliable images nothing is lost on the way.
        """
        with self._lock:
            n, rejected = len(self.depths), int(self.diag.get('rejected_total', '0'))
        self.pub_image.publish(msg)
        wait_until(lambda: self.counter('rejected_total') > rejected, timeout_s, 'a rejection')
        with self._lock:
            assert len(self.depths) == n, 'the node answered an image it should have rejected'

    def execute(self, depth_mm: float, gone: Callable[[], bool] = lambda: False) -> bool:
        """Publish an executed depth; return once the node's reader has it (before a weight).

        False if ``gone()`` (the node died meanwhile); a node that lives but never takes it
        within WAIT_S fails the test.
        """
        acked = topics.publish_in_order(self.pub_exec, Float64(data=depth_mm), WAIT_S, gone)
        assert acked or gone(), f'the node did not take executed depth {depth_mm} mm in {WAIT_S} s'
        return acked

    def weigh(self, grams: float) -> None:
        if self.pub_weight.msg_type is WrenchStamped:
            self.pub_weight.publish(ros_messages.g_to_wrench(grams))
        else:
            self.pub_weight.publish(Float64(data=grams))

    def weigh_paired(self, grams: float, timeout_s: float = WAIT_S) -> None:
        """Publish a weight; return once the node has paired it with its decision.

        The sign is the pack the weight closed on ``grasp/pack`` (one grasp a pack: the
        default ``pack_max_topups`` 0), published as the node hands the grasp to its Trend
        worker, so the update itself may still be queued. Orders a weight (a topic) before a
        service call that follows it, such as ``~/reset_trend``: nothing else does.
        """
        with self._lock:
            n = sum(m.event == PackStatus.EVENT_DONE for m in self.packs)
        self.weigh(grams)
        wait_until(
            lambda: sum(m.event == PackStatus.EVENT_DONE for m in self.packs) > n,
            timeout_s,
            'the weight paired (its pack done on grasp/pack)',
        )

    def _call(
        self, client: Any, request: Any, timeout_s: float = WAIT_S, resend_s: float = 0.0
    ) -> Any:
        """The response to ``request``; ``resend_s`` > 0: send it again after that long unanswered.

        Only for requests that change nothing (get_state, get_parameters): a server that has
        not yet discovered this client's response reader can lose its response without a word
        (rmw_fastrtps then takes the client for gone). Seen under load on the first call to a
        node process just started: get_state unanswered for 60 s, nothing in the node's log.
        """
        assert client.wait_for_service(timeout_sec=timeout_s), f'{client.srv_name} missing'
        deadline = time.monotonic() + timeout_s
        while True:
            done = threading.Event()
            future = client.call_async(request)
            future.add_done_callback(lambda _, done=done: done.set())
            left = deadline - time.monotonic()
            if done.wait(min(resend_s, left) if resend_s > 0 else left):
                return future.result()
            client.remove_pending_request(future)
            assert resend_s > 0 and time.monotonic() < deadline, (
                f'{client.srv_name} did not answer'
            )

    def reset(self) -> Trigger.Response:
        return self._call(self.reset_client, Trigger.Request())

    def lot_start(self, batch: str, material: str = '') -> LotChange:
        """Announce a lot on ``lot/start``; the LotChange it caused."""
        n = len(self.lot_changes)
        wait_until(lambda: self.pub_lot_start.get_subscription_count() > 0, WAIT_S, 'lot/start')
        self.pub_lot_start.publish(LotStart(material=material, batch=batch))
        wait_until(lambda: len(self.lot_changes) > n, WAIT_S, 'the LotChange of lot/start')
        return self.lot_changes[n]

    def set_params(self, **values: Any) -> list[Any]:
        req = SetParameters.Request()
        req.parameters = [
            ParameterMsg(name=k, value=Parameter(k, value=v).get_parameter_value())
            for k, v in values.items()
        ]
        return list(self._call(self.set_client, req).results)

    def get_params(self, *names: str) -> dict[str, Any]:
        req = GetParameters.Request(names=list(names))
        values = self._call(self.get_client, req, resend_s=RESEND_S).values
        return {
            n: Parameter.from_parameter_msg(ParameterMsg(name=n, value=v)).value
            for n, v in zip(names, values, strict=True)
        }


@contextmanager
def log_on_failure(*procs: process.RosProcess) -> Iterator[None]:
    """Append the processes' logs to any assertion that fails inside."""
    try:
        yield
    except AssertionError as e:
        logs = '\n'.join(f'--- {p.command[0]} log:\n{p.log_text()[-4000:]}' for p in procs)
        raise AssertionError(f'{e}\n{logs}') from e


@contextmanager
def cell_client(wrench: bool = False, beside: InProcessNode | None = None) -> Iterator[CellClient]:
    """A spinning :class:`CellClient` in its own rclpy Context, or in that of ``beside``."""
    if beside is not None:
        with beside.beside(CellClient(beside.context, wrench)) as client:
            yield client
        return
    with background_spinner() as spinner:
        client = CellClient(spinner.context, wrench)
        client._leave = spinner.close
        spinner.add(client)
        spinner.start()
        yield client


def sim_images(n: int, seed: int = 5, px: int = 64) -> tuple[list[np.ndarray], list[float]]:
    """n depth images and times from a simulated cell (grasping at mid depth)."""
    from trendid_ros.core.sim import SimCell, SimConfig

    cell = SimCell(SimConfig(image_px=px), 'f1', 'green_onion', seed)
    images, times = [], []
    for _ in range(n):
        img, t = cell.observe()
        cell.grasp(30.0)
        images.append(img)
        times.append(t)
    return images, times
