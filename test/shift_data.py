"""A simulated shift for the shift report tests, written the way the node writes it.

Three lots of the simulator (``SimCell``): a controller that picks, for each image, the
depth whose physically expected weight is nearest the target (so the weights scatter around
it with the simulator's noise), then weighs the grasp. Lot 2 is announced (``~/reset_trend``
with material and batch), lot 3 detected ``DETECT_ONSET`` grasps after it began. The same
grasps are journaled with the node's :class:`Journal` (plus a lot library with the lots the
node closed) and recorded into a bag of the node's topics with the project's bag writer.
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pytest

from trendid_ros.bagio.bag_messages import float64_msg, image_msg, seconds_to_ns
from trendid_ros.bagio.jazzy_writer import JazzyWriter
from trendid_ros.bagio.layout import (
    EVENT_QOS,
    FLOAT64_TYPE,
    GRASP_PREDICTION_TYPE,
    IMAGE_QOS,
    IMAGE_TYPE,
    LOT_CHANGE_TYPE,
    TREND_STATE_TYPE,
    TYPESTORE,
)
from trendid_ros.core.lots import LotLibrary, LotRecord
from trendid_ros.core.session import Grasp
from trendid_ros.core.sim import SimCell, SimConfig
from trendid_ros.nodes.journal import Journal, LotMark

TARGET_G = 6.0
TOL_G = 0.75
LOTS = (('green_onion', 0, 30), ('chili', 1, 26), ('green_onion', 2, 24))
"""(material, condition, grasps) of each lot, in order."""
DETECT_ONSET = 4
"""Lot 3's change fires at its 4th grasp, which moves its first 4 grasps into it."""
TREND_DIM = 2
FINGERPRINT = 'ab' * 32
REL = 1e-9
"""Relative tolerance of sums and ratios against the grasp-by-grasp ones (summation order)."""


@dataclass
class SimShift:
    """The shift's truth: every grasp and where each lot begins."""

    grasps: list[Grasp] = field(default_factory=list)
    lot_firsts: list[int] = field(default_factory=list)
    """Index of the first grasp of lots 2 and 3."""
    trend_z: list[np.ndarray] = field(default_factory=list)
    """(TREND_DIM,) a Trend z after each grasp (a stand-in the test bag and library carry)."""

    @property
    def weights(self) -> list[float]:
        return [g.weight_g for g in self.grasps]


def simulate(seed: int = 3) -> SimShift:
    """The shift's grasps (module docstring); stamps continue across the lots."""
    cfg = SimConfig()
    depths = np.linspace(cfg.depth_min_mm, cfg.depth_max_mm, 81)
    shift = SimShift()
    t_last = None
    for k, (material, condition, n) in enumerate(LOTS):
        cell = SimCell(cfg, 'f1', material, seed + k, condition, '2026-03-06')
        if k:
            shift.lot_firsts.append(len(shift.grasps))
        offset = None
        for _ in range(n):
            image, t = cell.observe()
            if offset is None:
                offset = 0.0 if t_last is None else t_last + 40.0 - t
            depth = float(depths[np.argmin(np.abs(cell.expected_weight(depths) - TARGET_G))])
            weight = cell.grasp(depth)
            shift.grasps.append(Grasp(image, depth, weight, t + offset))
            t_last = t + offset
            lat = cell.latent()
            shift.trend_z.append(np.array([lat[0] - 0.5, lat[1] - 0.6]))
    return shift


def write_state_dir(shift: SimShift, state_dir: Path) -> None:
    """The node's journal and lot library for the shift (lots 1 and 2 closed, 3 current)."""
    journal = Journal(state_dir)
    announced, detected = shift.lot_firsts
    records = []
    for i, g in enumerate(shift.grasps):
        if i == announced:
            journal.append_reset(
                LotMark(
                    'announced',
                    t_s=g.t_s - 5.0,
                    grasps_in_lot=announced,
                    material='chili',
                    batch='B-17',
                )
            )
        journal.append_grasp(g, decided_depth_mm=g.depth_mm)
        if i == detected + DETECT_ONSET - 1:
            journal.append_reset(
                LotMark(
                    'detected',
                    t_s=g.t_s,
                    score=7.25,
                    onset=DETECT_ONSET,
                    start_s=shift.grasps[detected].t_s,
                    grasps_in_lot=detected - announced,
                )
            )
    journal.close()
    for first, end in ((0, announced), (announced, detected)):
        records.append(_record(shift, first, end, 'local'))
    records.append(_record(shift, 0, 5, 'fleet', lot_id='/cell9:1'))  # another cell's
    seed = _record(shift, 0, 5, 'training', lot_id='training:f1_chili_2026-03-01')
    records.append(replace(seed, t_start_s=1.0e9, t_end_s=1.0e9 + 60.0))  # outside the shift
    LotLibrary(FINGERPRINT, records).save(state_dir / 'lots.json')


def _record(shift: SimShift, first: int, end: int, source: str, lot_id: str = '') -> LotRecord:
    z0, z1 = shift.trend_z[first], shift.trend_z[end - 1]
    k = 2 * TREND_DIM
    return LotRecord(
        lot_id=lot_id or f'/grasp_weight_predictor:{shift.grasps[first].t_s:.6f}',
        material='',
        cell='/grasp_weight_predictor',
        t_start_s=shift.grasps[first].t_s,
        t_end_s=shift.grasps[end - 1].t_s,
        grasps=end - first,
        start_state=np.r_[z0, np.zeros(TREND_DIM)],
        final_state=np.r_[z1, np.zeros(TREND_DIM)],
        final_cov=np.eye(k),
        model_fingerprint=FINGERPRINT,
        source=source,
    )


def write_bag(shift: SimShift, path: Path, target_g: float = TARGET_G) -> None:
    """The cell's and the node's topics of the shift, as a recording of them holds them.

    Per cycle at image stamp t: image (t + 0.035 s), the node's ``grasp/prediction`` and
    ``grasp/insertion_depth`` (t + 0.08), the executed depth (t + 1.6), the weight (t + 3.2),
    a detected ``LotChange`` (t + 3.25) on the firing grasp, ``trend/stamped`` and
    ``trend/state`` (t + 3.3); the announced change 5 s before its lot's first image, with the
    prior's state after it.
    """
    types = TYPESTORE.types
    header, time = types['std_msgs/msg/Header'], types['builtin_interfaces/msg/Time']
    multi = types['std_msgs/msg/Float64MultiArray']
    layout, dim = types['std_msgs/msg/MultiArrayLayout'], types['std_msgs/msg/MultiArrayDimension']
    announced, detected = shift.lot_firsts

    def hdr(t_s: float) -> object:
        ns = seconds_to_ns(t_s)
        return header(stamp=time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id='depth_camera')

    def state(z: np.ndarray) -> tuple[object, object]:
        z_dot = np.zeros(TREND_DIM)
        flat = multi(
            layout=layout(
                dim=[
                    dim(label='z,z_dot', size=2, stride=2 * TREND_DIM),
                    dim(label='dim', size=TREND_DIM, stride=TREND_DIM),
                ],
                data_offset=0,
            ),
            data=np.r_[z, z_dot],
        )
        return flat, z_dot

    writer = JazzyWriter(path)
    writer.open()
    conns = {
        name: writer.add_connection(name, msgtype, typestore=TYPESTORE, offered_qos_profiles=[qos])
        for name, msgtype, qos in (
            ('/depth/image_raw', IMAGE_TYPE, IMAGE_QOS),
            ('/grasp/prediction', GRASP_PREDICTION_TYPE, EVENT_QOS),
            ('/grasp/insertion_depth', FLOAT64_TYPE, EVENT_QOS),
            ('/grasp/executed_depth', FLOAT64_TYPE, EVENT_QOS),
            ('/scale/weight', FLOAT64_TYPE, EVENT_QOS),
            ('/trend/lot_change', LOT_CHANGE_TYPE, EVENT_QOS),
            ('/trend/stamped', TREND_STATE_TYPE, EVENT_QOS),
            ('/trend/state', 'std_msgs/msg/Float64MultiArray', EVENT_QOS),
        )
    }

    def put(topic: str, at_s: float, msg: object) -> None:
        msgtype = conns[topic].msgtype
        writer.write(conns[topic], seconds_to_ns(at_s), TYPESTORE.serialize_cdr(msg, msgtype))

    lot_change = types[LOT_CHANGE_TYPE]
    trend_state = types[TREND_STATE_TYPE]
    prediction = types[GRASP_PREDICTION_TYPE]
    changes = 0
    for i, g in enumerate(shift.grasps):
        t = g.t_s
        if i == announced:
            changes += 1
            put(
                '/trend/lot_change',
                t - 5.0,
                lot_change(
                    header=hdr(t - 5.0),
                    reason='announced',
                    score=0.0,
                    grasps_in_lot=announced,
                    onset=0,
                    ended_lot='',
                    component='population',
                    lot_changes=changes,
                ),
            )
            flat, _ = state(np.zeros(TREND_DIM))
            put('/trend/state', t - 4.9, flat)  # the prior, before the lot's first grasp
        put(
            '/depth/image_raw',
            t + 0.035,
            image_msg(g.image_mm, seconds_to_ns(t), '16UC1', 'depth_camera'),
        )
        put(
            '/grasp/prediction',
            t + 0.08,
            prediction(
                header=hdr(t),
                depths_m=np.array([g.depth_mm / 1000]),
                mean_kg=np.array([0.006]),
                std_kg=np.array([0.0005]),
                p_in_tolerance=np.array([0.9]),
                target_kg=target_g / 1000,
                tolerance_kg=TOL_G / 1000,
                chosen_depth_m=g.depth_mm / 1000,
                chosen_index=0,
            ),
        )
        put('/grasp/insertion_depth', t + 0.08, float64_msg(g.depth_mm))
        put('/grasp/executed_depth', t + 1.6, float64_msg(g.depth_mm))
        put('/scale/weight', t + 3.2, float64_msg(g.weight_g))
        if i == detected + DETECT_ONSET - 1:
            changes += 1
            put(
                '/trend/lot_change',
                t + 3.25,
                lot_change(
                    header=hdr(t),
                    reason='detected',
                    score=7.25,
                    grasps_in_lot=detected - announced,
                    onset=DETECT_ONSET,
                    ended_lot='x',
                    component='population',
                    lot_changes=changes,
                ),
            )
        z = shift.trend_z[i]
        flat, z_dot = state(z)
        put(
            '/trend/stamped',
            t + 3.3,
            trend_state(
                header=hdr(t),
                z=z,
                z_dot=z_dot,
                covariance=np.eye(2 * TREND_DIM).ravel(),
                grasps_in_window=min(i + 1, 30),
                grasps_in_lot=1,
            ),
        )
        put('/trend/state', t + 3.3, flat)
    writer.close()


def direct_figures(weights: list[float], target: float, tol: float) -> dict[str, float]:
    """The figures by their definitions, grasp by grasp."""
    n = len(weights)
    return {
        'grasps': n,
        'in_tolerance': sum(abs(w - target) <= tol for w in weights),
        'below_limit': sum(w < target - tol for w in weights),
        'above_limit': sum(w > target + tol for w in weights),
        'success_rate': sum(abs(w - target) <= tol for w in weights) / n,
        'mean_g': statistics.fmean(weights),
        'std_g': statistics.stdev(weights),
        'cv': statistics.stdev(weights) / statistics.fmean(weights),
        'give_away_g': sum(max(w - target, 0.0) for w in weights),
        'under_fill_g': sum(max(target - w, 0.0) for w in weights),
        'give_away_per_grasp_g': sum(max(w - target, 0.0) for w in weights) / n,
        'under_fill_per_grasp_g': sum(max(target - w, 0.0) for w in weights) / n,
    }


def assert_figures(got: dict[str, object], want: dict[str, float]) -> None:
    for key, value in want.items():
        if isinstance(value, int) and not isinstance(value, bool):
            assert got[key] == value, key
        else:
            assert got[key] == pytest.approx(value, rel=REL), key
