"""The node's cell calibration: parameters, camera_info, refusals, rejections, fleet cells.

The subject is the node as a process over real DDS, with a model that computes footprint
volumes (inputs ``both``) trained on two simulated factories (f1 36 x 24 mm, f2 40 x 26 mm
footprints), so it has no default footprint: the node must be told one. Its predictions are
checked against the same model in this process, on the same 16UC1 image and calibration.
"""

from __future__ import annotations

import functools
import json
import os
import subprocess
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fleet_harness import fleet_client, start_host
from node_harness import (
    BIN,
    WAIT_S,
    CellClient,
    cell_client,
    log_on_failure,
    start_sim_cell,
    wait_until,
)
from rcl_interfaces.srv import SetParametersAtomically
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo

from trendid_ros.core.calibration import CellCalibration
from trendid_ros.core.model import GraspModel, TrackerConfig, TrendTracker
from trendid_ros.core.policy import choose_depth
from trendid_ros.core.sim import SimCell, SimConfig
from trendid_ros.nodes import process, ros_messages, topics
from trendid_ros.nodes.cell_calibration import (
    CalibrationContext,
    as_params,
    check,
    describe,
    resolve,
    training_values,
)
from trendid_ros.nodes.params import NodeParams

SIM = SimConfig()
F1, F2 = SIM.calibration('f1'), SIM.calibration('f2')
OWN = CellCalibration(
    mm_per_px=1.0,
    floor_mm=400.0,
    footprint_length_mm=30.0,
    footprint_width_mm=20.0,
    footprint_angle_deg=15.0,
    surface_patch_mm=8.0,
    surface_ref='median',
)
"""A calibration none of the training sessions had."""
TOL_G = 1e-6
"""Node vs in-process prediction: the same image (16UC1 both ways) through the same code."""


@functools.cache
def volume_model() -> Path:
    """A quickly trained inputs-``both`` checkpoint on f1 and f2 (~5 s on one thread)."""
    import torch

    from trendid_ros.core.model import TrainConfig, select_and_train
    from trendid_ros.core.sim import generate_dataset

    path = Path(tempfile.mkdtemp(prefix='trendid_volume_model_')) / 'volume.pt'
    sessions = generate_dataset(
        SimConfig(n_factories=2, sessions_per_material=2, grasps_per_session=30)
    )
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        tc = TrainConfig().quick()
        select_and_train(sessions, replace(tc, model=replace(tc.model, inputs='both'))).save(path)
    finally:
        torch.set_num_threads(threads)
    return path


def _node(log_dir: Path, params: dict[str, Any]) -> process.RosProcess:
    p = {'model_path': str(volume_model()), 'image_reliability': 'reliable', **params}
    cmd = [str(BIN / 'grasp_weight_node'), *process.ros_args(p)]
    return process.RosProcess(cmd, log_dir / f'node_{time.monotonic_ns()}.log', dict(os.environ))


def _image(px: int = 64, seed: int = 7) -> tuple[np.ndarray, float]:
    """An f2 image as the node reads it back (16UC1: whole mm), and its stamp."""
    image, t_s = SimCell(SimConfig(image_px=px), 'f2', 'green_onion', seed).observe()
    return ros_messages.image_to_mm(ros_messages.mm_to_image(image)), t_s


def _expected(model: GraspModel, image: np.ndarray, t_s: float, cal: CellCalibration) -> Any:
    """K x 3 rows (depth, mean, std) a fresh node predicts for ``image`` under ``cal``."""
    depths = np.linspace(model.config.depth_min_mm, model.config.depth_max_mm, 64)
    feat = model.features(image[None], cal)[0]
    mu, sigma = TrendTracker(model, TrackerConfig()).posterior.predict(model, feat, depths, t_s)
    return np.stack([depths, mu, sigma], axis=1)


def _diag(c: CellClient, key: str) -> str:
    with c._lock:
        return c.diag.get(key, '')


def _set_atomically(c: CellClient, values: dict[str, Any]) -> Any:
    client = c.create_client(
        SetParametersAtomically, f'/{topics.NODE_NAME}/set_parameters_atomically'
    )
    req = SetParametersAtomically.Request()
    req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
    return c._call(client, req).result


def test_fields_come_from_parameters_camera_info_and_the_shared_training_values() -> None:
    ctx = CalibrationContext('both', (F1, F2))
    assert training_values((F1, F2)) == {
        'mm_per_px': 1.0,
        'floor_mm': 400.0,
        'surface_patch_mm': 6.0,
        'surface_ref': 'mean',
    }
    missing = check(NodeParams(), (10.0, 50.0), 64.0, ctx)
    assert list(missing) == ['calibration_footprint_length_mm']
    assert (
        'set calibration_footprint_length_mm, calibration_footprint_width_mm to'
        in (missing['calibration_footprint_length_mm'])
    )
    p = NodeParams().replace(
        calibration_footprint_length_mm=30.0, calibration_footprint_width_mm=20
    )
    r = resolve(p, replace(ctx, camera_focal_px=200.0))  # 400 mm / 200 px = 2 mm/px
    assert r.sources == {
        'floor_mm': 'model',
        'footprint_length_mm': 'parameter',
        'footprint_width_mm': 'parameter',
        'footprint_angle_deg': 'parameter',
        'surface_patch_mm': 'model',
        'surface_ref': 'model',
        'mm_per_px': 'camera_info',
    }
    assert r.calibration() == replace(F1, mm_per_px=2.0, footprint_length_mm=30.0,
                                      footprint_width_mm=20.0)  # fmt: skip
    text, sources = describe(r, ctx)
    assert json.loads(text) == r.values and 'mm_per_px camera_info' in sources
    # the footprint is one unit; a cnn model ignores every calibration problem
    half = NodeParams().replace(calibration_footprint_length_mm=30.0)
    assert 'calibration_footprint_width_mm' in check(half, None, 0.0, ctx)
    assert check(half, None, 0.0, CalibrationContext('cnn', (F1, F2))) == {}
    # training cameras of different scales: the scale waits for camera_info, nothing refused
    cameras = CalibrationContext('both', (F1, replace(F1, mm_per_px=2.0)))
    assert check(NodeParams(), None, 0.0, cameras) == {}
    r = resolve(NodeParams(), cameras)
    assert r.missing == ('mm_per_px',) and r.calibration() is None
    assert describe(r, cameras)[0].startswith('waiting for the camera scale')
    assert resolve(NodeParams(), replace(cameras, camera_focal_px=400.0)).calibration() == F1
    # the parameters of a calibration give it back
    assert resolve(NodeParams().replace(**as_params(OWN)), ctx).calibration() == OWN


def test_camera_info_focal_length_and_its_refusals() -> None:
    msg = ros_messages.camera_info_msg(2.0, 400.0, 32, 32)
    assert ros_messages.focal_px_of(msg) == pytest.approx(200.0, rel=1e-12)
    msg.binning_x = msg.binning_y = 2  # 2 x 2 binning: the published pixels are twice as big
    assert ros_messages.focal_px_of(msg) == pytest.approx(100.0, rel=1e-12)
    bad = ros_messages.camera_info_msg(2.0, 400.0, 32, 32)
    bad.k[4] = 220.0
    with pytest.raises(ros_messages.InputRejectedError, match='not square') as e:
        ros_messages.focal_px_of(bad)
    assert e.value.reason == 'camera_info_invalid'
    with pytest.raises(ros_messages.InputRejectedError, match='must be > 0'):
        ros_messages.focal_px_of(CameraInfo())


@pytest.mark.ros
@pytest.mark.slow
def test_a_volume_model_predicts_with_the_calibration_its_parameters_give(
    tmp_path: Path,
) -> None:
    model = GraspModel.load(volume_model())
    assert model.config.uses_volume and model.calibration is None  # no default footprint
    image, t_s = _image()
    own, f2 = _expected(model, image, t_s, OWN), _expected(model, image, t_s, F2)
    assert np.abs(own[:, 1] - f2[:, 1]).max() > 0.05  # the calibration matters to the figures
    with _node(tmp_path, as_params(OWN)) as node, cell_client() as c, log_on_failure(node):
        c.wait_ready()
        assert json.loads(_diag(c, 'calibration')) == OWN.to_dict()
        assert 'model' not in _diag(c, 'calibration_source')
        rows, _ = c.decide(c.image(image, t_s))
        np.testing.assert_allclose(rows, own, rtol=0, atol=TOL_G)
        # as sim_cell does: another gripper, in one atomic change
        assert _set_atomically(c, as_params(F2)).successful
        wait_until(lambda: json.loads(_diag(c, 'calibration')) == F2.to_dict(), WAIT_S, 'f2')
        rows, _ = c.decide(c.image(image, t_s))
        np.testing.assert_allclose(rows, f2, rtol=0, atol=TOL_G)
        # one by one, a footprint that fits the region only with its new width is refused
        results = c.set_params(roi_scale_tolerance=0.5, roi_width=64, roi_height=38)
        assert all(r.successful for r in results), [r.reason for r in results]
        (r,) = c.set_params(calibration_footprint_angle_deg=90.0)  # 26 x 40 mm: too tall
        assert not r.successful and 'larger than the region (64 x 38 px' in r.reason, r.reason
        assert node.poll() is None
    assert node.stop() == 0


@pytest.mark.ros
@pytest.mark.slow
def test_a_calibration_that_cannot_be_used_stops_the_node_with_the_reason() -> None:
    model = f'model_path:={volume_model()}'
    footprint = ['calibration_footprint_length_mm:=36.0', 'calibration_footprint_width_mm:=24.0']
    cases = {  # what: (its start values, words the message must hold)
        'missing': (
            [],
            'parameter calibration_footprint_length_mm refused: this model (inputs '
            "'both') computes footprint volumes and its 2 training calibrations differ in them: "
            'set calibration_footprint_length_mm, calibration_footprint_width_mm to the cell',
        ),
        'larger than the region': (
            [*footprint, 'roi_width:=30', 'roi_height:=30'],
            'parameter calibration_footprint_length_mm refused: region of interest x 0, y 0, '
            '30 x 30 px: the gripper footprint (36 x 24 mm at 0 deg, 36.0 x 24.0 mm in the '
            'image) is larger than the region (30 x 30 px = 30.0 x 30.0 mm at 1 mm/px)',
        ),
        'half a footprint': (
            ['calibration_footprint_length_mm:=36.0'],
            'parameter calibration_footprint_width_mm refused: calibration_footprint_width_mm '
            'is 0: a footprint given by parameters needs both',
        ),
        'out of range': (
            [*footprint, 'calibration_floor_mm:=-5.0'],
            'parameter calibration_floor_mm refused: calibration_floor_mm = -5.0 is outside '
            '[0.0, 100000.0]',
        ),
        'not a choice': (
            [*footprint, 'calibration_surface_ref:=mode'],
            "parameter calibration_surface_ref refused: calibration_surface_ref = 'mode' is "
            "not one of '', mean, median",
        ),
    }
    runs = {  # all at once: each is mostly interpreter start-up
        what: subprocess.Popen(
            [str(BIN / 'grasp_weight_node'), '--ros-args', '-p', model]
            + [a for v in values for a in ('-p', v)],
            text=True,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        for what, (values, _) in cases.items()
    }
    for what, p in runs.items():
        _, err = p.communicate(timeout=120)
        assert p.returncode == 1, (what, err)
        assert f'cannot start: {cases[what][1]}' in err, (what, err)
        assert 'Traceback' not in err, (what, err)


@pytest.mark.ros
@pytest.mark.slow
def test_an_image_without_a_footprint_volume_is_rejected_and_the_node_keeps_serving(
    tmp_path: Path,
) -> None:
    image, t_s = _image()
    blind = image.copy()
    blind[8:56, 8:56] = np.nan  # nothing valid under the footprint, 44 % of the image valid
    with _node(tmp_path, as_params(F2)) as node, cell_client() as c, log_on_failure(node):
        c.wait_ready()
        # a floor 250 mm from the camera, nearer than the material (284 mm and more)
        (r,) = c.set_params(calibration_floor_mm=250.0)
        assert r.successful, r.reason
        c.no_decision(c.image(image, t_s))
        wait_until(lambda: c.counter('rejected.image_volume') == 1, WAIT_S, 'image_volume')
        assert 'below the calibrated floor (250 mm from the camera)' in node.log_text()
        assert c.counter('rejected.internal_error') == -1  # a rejection, not a fault
        (r,) = c.set_params(calibration_floor_mm=400.0)
        assert r.successful, r.reason
        c.no_decision(c.image(blind, t_s))  # (its log line is throttled: counted only)
        wait_until(lambda: c.counter('rejected.image_volume') == 2, WAIT_S, 'image_volume')
        rows, _ = c.decide(c.image(image, t_s))
        model = GraspModel.load(volume_model())
        np.testing.assert_allclose(rows, _expected(model, image, t_s, F2), rtol=0, atol=TOL_G)
        assert node.poll() is None
    assert node.stop() == 0


@pytest.mark.ros
@pytest.mark.slow
def test_camera_info_sets_the_scale(tmp_path: Path) -> None:
    """A 32 px camera at 2 mm/px: the model's 1 mm/px makes its region 32 mm, too small for
    the footprint; camera_info's f = 200 px at the 400 mm floor gives 2 mm/px."""
    model = GraspModel.load(volume_model())
    image, t_s = _image(px=32)
    params = {k: v for k, v in as_params(F2).items() if k != 'roi_mm_per_px'}
    with _node(tmp_path, params) as node, cell_client() as c, log_on_failure(node):
        c.wait_ready()
        assert 'mm_per_px model' in _diag(c, 'calibration_source')
        c.no_decision(c.image(image, t_s))
        wait_until(lambda: c.counter('rejected.image_volume') == 1, WAIT_S, 'image_volume')
        pub = c.create_publisher(CameraInfo, topics.CAMERA_INFO, topics.PUBLISHER_IMAGE_QOS)
        wait_until(lambda: pub.get_subscription_count() > 0, WAIT_S, 'the camera_info reader')
        bad = ros_messages.camera_info_msg(2.0, 400.0, 32, 32)
        bad.k[0] = 0.0
        # camera_info is best effort (a camera streams it): sent until it is seen, as it would be
        wait_until(
            lambda: pub.publish(bad) is None and c.counter('rejected.camera_info_invalid') >= 1,
            WAIT_S,
            'camera_info_invalid',
        )
        good = ros_messages.camera_info_msg(2.0, 400.0, 32, 32)
        wait_until(
            lambda: (
                pub.publish(good) is None
                and 'mm_per_px camera_info' in _diag(c, 'calibration_source')
            ),
            WAIT_S,
            'scale',
        )
        assert json.loads(_diag(c, 'calibration'))['mm_per_px'] == pytest.approx(2.0, rel=1e-12)
        rows, _ = c.decide(c.image(image, t_s))
        expected = _expected(model, image, t_s, replace(F2, mm_per_px=2.0))
        np.testing.assert_allclose(rows, expected, rtol=0, atol=TOL_G)
        assert node.poll() is None
    assert node.stop() == 0


@pytest.mark.ros
@pytest.mark.slow
def test_sim_cell_gives_the_node_its_factory_calibration(tmp_path: Path) -> None:
    """The node starts with f1's calibration; an f2 sim_cell sets f2's before its first image
    (and publishes camera_info at its scale), then runs its grasps."""
    grasps = 3
    with (
        _node(tmp_path, as_params(F1)) as node,
        cell_client() as c,
        log_on_failure(node),
    ):
        c.wait_ready()
        cell = start_sim_cell(
            tmp_path, {'factory': 'f2', 'grasps': grasps, 'seed': 5, 'min_subscribers': 1}
        )
        with cell, log_on_failure(node, cell):
            wait_until(lambda: cell.poll() is not None, WAIT_S, 'sim_cell to finish')
            assert cell.poll() == 0
            assert 'the node took the f2 cell calibration' in cell.log_text()
        wait_until(lambda: c.counter('decisions') >= grasps, WAIT_S, 'the decisions')
        wait_until(
            lambda: 'mm_per_px camera_info' in _diag(c, 'calibration_source'), WAIT_S, 'scale'
        )
        assert json.loads(_diag(c, 'calibration')) == F2.to_dict()
        assert c.counter('rejected_total') == 0
    assert node.stop() == 0


@pytest.mark.ros
@pytest.mark.slow
def test_each_fleet_host_cell_has_its_own_calibration(tmp_path: Path) -> None:
    cells = ['cell1', 'cell2']
    params = tmp_path / 'cells.yaml'
    params.write_text(
        ''.join(
            f'/{cell}/{topics.NODE_NAME}:\n  ros__parameters:\n'
            + ''.join(f'    {k}: {json.dumps(v)}\n' for k, v in as_params(cal).items())
            for cell, cal in zip(cells, (F1, OWN), strict=True)
        )
    )
    model = GraspModel.load(volume_model())
    image, t_s = _image()
    extra = ['--params-file', str(params), '-p', 'diagnostics_period_s:=0.2']
    with (
        start_host(tmp_path, cells, extra, model=volume_model()) as host,
        fleet_client(cells) as client,
        log_on_failure(host),
    ):
        client.wait_ready()
        for cell, cal in zip(cells, (F1, OWN), strict=True):
            assert json.loads(client.status(cell, 'calibration')) == cal.to_dict()
            depth = client.decide(cell, image, t_s)
            rows = _expected(model, image, t_s, cal)
            p = NodeParams()
            k = choose_depth(rows[:, 0], rows[:, 1], rows[:, 2], p.target_weight_g,
                             p.tolerance_g, p.policy, np.random.default_rng(0))  # fmt: skip
            assert depth == rows[k, 0], cell
        assert host.stop() == 0
