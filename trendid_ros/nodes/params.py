"""Parameters of ``grasp_weight_node``: one dataclass, its ranges, and the checks of a change.

Every field of :class:`NodeParams` is a ROS parameter of the same name, declared with a
``ParameterDescriptor`` built from the field's metadata (description, range or choices,
read-only; :mod:`trendid_ros.nodes.ros_params` builds it). :func:`problems` is the single
check used at start and at run time: the descriptor ranges, the choices,
``depth_min_mm < depth_max_mm``, the model's trained depth range and the scale of a sized
region of interest against the model's trained region (:mod:`trendid_ros.core.roi`).
ROS-free.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from typing import Any

from trendid_ros.core.average_quantity import tolerable_negative_error
from trendid_ros.core.calibration import SURFACE_REFS
from trendid_ros.core.lots import LotConfig
from trendid_ros.core.packs import PackConfig
from trendid_ros.core.policy import POLICIES
from trendid_ros.core.roi import Roi, scale_problem
from trendid_ros.core.scale import SettleConfig, SettleConfigError

RANGE_MARGIN = 0.05
"""Candidate depths may exceed the model's trained depth range by this fraction of its span."""

THRESHOLD_RANGE = (0.1, 1000.0)
"""Accepted range of ``lot_change_threshold`` (its descriptor)."""

_TOPIC = re.compile(r'(/[A-Za-z][A-Za-z0-9_]*)+')
"""An absolute ROS topic name without substitutions."""

SCALE_MSG_TYPES = ('float64', 'wrench')
SCALE_MODES = ('per_grasp', 'stream')
RELIABILITIES = ('best_effort', 'reliable')


def _param(
    default: Any,
    description: str,
    span: tuple[float, float] | None = None,
    choices: tuple[str, ...] = (),
    read_only: bool = False,
) -> Any:
    """A parameter's field: its default; description, ``span`` (low, high), choices as metadata."""
    low, high = span or (None, None)
    meta = {'description': description, 'low': low, 'high': high, 'choices': choices}
    return field(default=default, metadata={**meta, 'read_only': read_only})


@dataclass(frozen=True)
class NodeParams:
    """The node's parameters; each field's description and range are in its metadata.

    Defaults live here only, except the depth range: unset, it is the model's trained range.
    """

    model_path: str = _param(
        '',
        'Checkpoint file of the trained model (trendid train). Set while unconfigured '
        '(configure loads it); while configured, ~/load_model swaps it.',
    )
    target_weight_g: float = _param(6.0, 'Target grasp weight, grams.', (0.01, 10000.0))
    tolerance_g: float = _param(
        0.75, 'Half-width of the accepted band around the target, grams.', (0.01, 1000.0)
    )
    depth_min_mm: float = _param(
        10.0,
        'Smallest candidate insertion depth, mm (within the model trained range; '
        'default: its lower end).',
        (0.0, 1000.0),
    )
    depth_max_mm: float = _param(
        50.0,
        'Largest candidate insertion depth, mm (> depth_min_mm, within the model '
        'trained range; default: its upper end).',
        (0.0, 1000.0),
    )
    num_candidates: int = _param(
        64, 'Number K of candidate depths, evenly spaced in the range.', (2, 1024)
    )
    policy: str = _param(
        'max_in_tolerance',
        'max_in_tolerance: the depth maximising P(|w - target| <= tolerance); explore: a '
        'uniformly random depth in range (data collection); average_quantity: the '
        'lightest depth with P(pack < Qn - T1) <= quantity_tail_bound and a mean that '
        'keeps the lot at or above Qn (the e-mark; Qn = target_weight_g).',
        choices=POLICIES,
    )
    quantity_tail_bound: float = _param(
        PackConfig.tail_bound,
        'average_quantity: the bound on P(pack < Qn - T1) of a grasp that ends a pack, '
        'well inside the 2.5 % the law allows.',
        (1e-6, 0.02),
    )
    tolerable_negative_error_g: float = _param(
        0.0,
        'T1, grams (< target_weight_g). 0: from the Annex I table of Directive '
        '76/211/EEC by Qn = target_weight_g (below 5 g, outside the table: 9 % of Qn, '
        'extrapolated).',
        (0.0, 10000.0),
    )
    pack_max_topups: int = _param(
        PackConfig.max_topups,
        'Top-up grasps allowed per pack (0: one grasp a pack). A pack weighed below '
        'Qn - pack_topup_t1_fraction x T1 gets the next grasp, aimed at its deficit.',
        (0, 10),
    )
    pack_topup_t1_fraction: float = _param(
        PackConfig.topup_t1_fraction,
        'The top-up threshold Qn - f x T1: 1 tops up packs below Qn - T1, 0 those below Qn.',
        (0.0, 1.0),
    )
    pack_topup_probability: float = _param(
        PackConfig.topup_probability,
        'average_quantity with top-ups: the largest accepted chance that a first grasp needs '
        'a top-up (grasps a pack: about 1 + this); among the depths within it, the least '
        'expected pack weight that reaches the aim wins.',
        (0.01, 1.0),
    )
    pack_mean_buffer_t1: float = _param(
        PackConfig.mean_buffer_t1,
        "average_quantity: the running-mean controller keeps the lot's packs this many T1 "
        "above n x Qn in total, so that the lot's mean ends at or above Qn (its cost: "
        'this x T1 / n grams a pack).',
        (0.0, 5.0),
    )
    pack_timeout_s: float = _param(
        PackConfig.timeout_s,
        'A pack waiting longer than this for its top-up is done as it is (reason '
        'timeout); the next grasp starts a new pack, seconds.',
        (0.1, 3600.0),
    )
    state_dir: str = _param(
        '',
        'Directory of the journal of labelled grasps; a restart resumes the Trend state '
        'from it. Empty: in memory only.',
        read_only=True,
    )
    scale_msg_type: str = _param(
        'float64',
        'Message type on scale/weight: float64 (std_msgs/Float64, grams) or wrench '
        '(geometry_msgs/WrenchStamped, force.z in N).',
        choices=SCALE_MSG_TYPES,
        read_only=True,
    )
    scale_mode: str = _param(
        'per_grasp',
        'What scale/weight carries: per_grasp (one weight per grasp) or stream (a load '
        "cell's continuous reading; each grasp's weight is its settled step).",
        choices=SCALE_MODES,
        read_only=True,
    )
    scale_settle_tolerance_g: float = _param(
        SettleConfig.tolerance_g,
        'Stream mode: the band the reading must stay within to be settled, grams.',
        (0.001, 1e4),
        read_only=True,
    )
    scale_settle_s: float = _param(
        SettleConfig.settle_s,
        'Stream mode: how long the reading must stay within the band, seconds.',
        (0.01, 60.0),
        read_only=True,
    )
    scale_min_step_g: float = _param(
        SettleConfig.min_step_g,
        'Stream mode: the smallest settled change that is a grasp (negative: material '
        'removed), grams; must exceed scale_settle_tolerance_g.',
        (0.001, 1e4),
        read_only=True,
    )
    image_reliability: str = _param(
        'best_effort',
        'QoS reliability of the depth/image_raw subscription: best_effort or reliable.',
        choices=RELIABILITIES,
        read_only=True,
    )
    max_weight_g: float = _param(
        1000.0, 'Weights above this are rejected as absurd, grams.', (0.01, 1e6)
    )
    min_valid_fraction: float = _param(
        0.05, 'Images with fewer valid pixels than this fraction are rejected.', (0.0, 1.0)
    )
    roi_x: int = _param(
        0, 'Region of interest in the camera frame: first column, pixels.', (0, 65535)
    )
    roi_y: int = _param(0, 'Region of interest: first row, pixels.', (0, 65535))
    roi_width: int = _param(
        0, 'Region of interest: columns, pixels (0: to the right edge).', (0, 65535)
    )
    roi_height: int = _param(
        0, 'Region of interest: rows, pixels (0: to the bottom edge).', (0, 65535)
    )
    roi_mm_per_px: float = _param(
        0.0,
        "The camera's scale at the tray, mm per pixel: the cell calibration's mm_per_px "
        '(a camera_info message wins over it), and with it the region (shorter side x '
        "mm_per_px) must match the model's trained region size. 0: not stated (the "
        "scale from camera_info, else the model's; the region is not checked).",
        (0.0, 1000.0),
    )
    roi_scale_tolerance: float = _param(
        0.2,
        "Accepted relative difference between the region's size in mm and the model's "
        'trained region size.',
        (0.01, 1.0),
    )
    calibration_floor_mm: float = _param(
        0.0,
        "Cell calibration: distance from the camera to the empty tray's floor, mm. 0: the "
        "model's training calibration.",
        (0.0, 100000.0),
    )
    calibration_footprint_length_mm: float = _param(
        0.0,
        "Cell calibration: length of the gripper's footprint, mm (with "
        "calibration_footprint_width_mm). 0: the model's footprint (length, width, angle).",
        (0.0, 10000.0),
    )
    calibration_footprint_width_mm: float = _param(
        0.0,
        "Cell calibration: width of the gripper's footprint, mm (with "
        "calibration_footprint_length_mm). 0: the model's footprint.",
        (0.0, 10000.0),
    )
    calibration_footprint_angle_deg: float = _param(
        0.0,
        "Cell calibration: angle of the footprint's length from the image x axis, degrees "
        'counter-clockwise on screen; used with a footprint given by the two parameters '
        "above (with the model's footprint it must stay 0).",
        (-360.0, 360.0),
    )
    calibration_surface_patch_mm: float = _param(
        0.0,
        'Cell calibration: side of the centre patch the robot measures its insertion depth '
        "from, mm. 0: the model's training calibration.",
        (0.0, 10000.0),
    )
    calibration_surface_ref: str = _param(
        '',
        'Cell calibration: how the robot reads that patch, mean or median of its heights. '
        "'': the model's training calibration.",
        choices=('', *SURFACE_REFS),
    )
    seed: int = _param(
        0, 'Seed of the explore policy random depth.', (0, 2**31 - 1), read_only=True
    )
    autostart: bool = _param(
        True,
        'Configure and activate at start (an unmanaged node); false: wait for the '
        'lifecycle transitions (~/change_state).',
        read_only=True,
    )
    lot_detection: bool = _param(
        LotConfig.detect,
        'Detect lot changes from the weights (the lot-change detector on the standardised '
        'predictive residuals): on a change the Trend state starts a new lot, published on '
        'trend/lot_change. false: only ~/reset_trend starts a lot.',
        read_only=True,
    )
    lot_change_threshold: float = _param(
        LotConfig.threshold,
        'Sensitivity of the lot-change detector: its threshold (LotConfig.threshold); '
        'lower detects a change after fewer grasps and raises more false alarms.',
        THRESHOLD_RANGE,
        read_only=True,
    )
    lot_library: bool = _param(
        LotConfig.library,
        'Keep a library of past lots (state_dir/lots.json, seeded by the training '
        'sessions) and start a new lot from the mixture over it and the population; false: '
        'every lot starts from the population prior, no library is read or written.',
        read_only=True,
    )
    fleet_topic: str = _param(
        '/fleet/lots',
        'Absolute topic on which the cells of a plant share closed lots '
        '(trendid_interfaces/LotRecord; needs lot_library and a Trend model): every lot '
        'this cell closes is published, every valid lot heard of the same model joins the '
        "library. '' : not shared.",
        read_only=True,
    )
    fleet_min_grasps: int = _param(
        10,
        'Shortest lot shared on fleet_topic, weighed grasps: shorter lots (mostly false '
        'alarms of the detector, little Trend information) are neither published nor '
        'added when heard (counted as fleet_lots_short).',
        (1, 100000),
        read_only=True,
    )
    diagnostics_period_s: float = _param(
        1.0, 'Period of /diagnostics, seconds.', (0.1, 60.0), read_only=True
    )

    @property
    def roi(self) -> Roi:
        """The region of interest of the parameters."""
        return Roi(self.roi_x, self.roi_y, self.roi_width, self.roi_height)

    def replace(self, **changes: Any) -> NodeParams:
        """A copy with some fields changed (no checks: see :func:`problems`)."""
        return dataclasses.replace(self, **changes)


def choice_text(choices: tuple[str, ...]) -> str:
    """``a, b, c`` (an empty choice shown as ``''``)."""
    return ', '.join(c or "''" for c in choices)


FIELDS = {f.name: f for f in dataclasses.fields(NodeParams)}
"""Field of each parameter name."""


PACK_PARAMETERS = (
    'target_weight_g',
    'quantity_tail_bound',
    'tolerable_negative_error_g',
    'pack_max_topups',
    'pack_topup_t1_fraction',
    'pack_topup_probability',
    'pack_mean_buffer_t1',
    'pack_timeout_s',
)
"""The parameters of the pack rule (:func:`pack_config`; a change replaces the rule)."""

ROI_FIELDS = ('roi_x', 'roi_y', 'roi_width', 'roi_height')
"""The parameters of the region of interest (a change of any replaces a topic's region)."""


def pack_config(p: NodeParams) -> PackConfig:
    """The pack rule of the parameters (checked by :func:`problems` first)."""
    tol = tolerable_negative_error(p.target_weight_g, p.tolerable_negative_error_g)
    return PackConfig(
        tol,
        tail_bound=p.quantity_tail_bound,
        max_topups=p.pack_max_topups,
        topup_t1_fraction=p.pack_topup_t1_fraction,
        timeout_s=p.pack_timeout_s,
        topup_probability=p.pack_topup_probability,
        mean_buffer_t1=p.pack_mean_buffer_t1,
    )


def settle_config(p: NodeParams) -> SettleConfig:
    """The stream mode's settle rule from the parameters (SettleConfigError if refused)."""
    return SettleConfig(
        tolerance_g=p.scale_settle_tolerance_g,
        settle_s=p.scale_settle_s,
        min_step_g=p.scale_min_step_g,
    )


def problems(
    p: NodeParams,
    model_range_mm: tuple[float, float] | None = None,
    model_region_mm: float = 0.0,
    mm_per_px: float | None = None,
) -> dict[str, str]:
    """Reasons, by parameter name, why ``p`` cannot be used (empty: it can).

    The region's scale is checked here when both its sizes are set (an edge-reaching region
    is checked on each image, whose size it depends on), at ``mm_per_px`` (None:
    ``roi_mm_per_px``; the node passes the scale the cell states, camera_info first). The
    cell calibration's own checks are :func:`trendid_ros.nodes.cell_calibration.check`'s.
    """
    out: dict[str, str] = {}
    for name, f in FIELDS.items():
        value = getattr(p, name)
        meta = f.metadata
        if meta['choices'] and value not in meta['choices']:
            out[name] = f'{name} = {value!r} is not one of {choice_text(meta["choices"])}'
        elif meta['low'] is not None and not (
            isinstance(value, int | float)
            and math.isfinite(value)
            and meta['low'] <= value <= meta['high']
        ):
            out[name] = f'{name} = {value!r} is outside [{meta["low"]}, {meta["high"]}]'
    if 'depth_min_mm' not in out and 'depth_max_mm' not in out:
        if not p.depth_min_mm < p.depth_max_mm:
            out['depth_max_mm'] = (
                f'depth_min_mm ({p.depth_min_mm}) must be < depth_max_mm ({p.depth_max_mm})'
            )
        elif model_range_mm is not None:
            lo, hi = model_range_mm
            margin = RANGE_MARGIN * (hi - lo)
            for name in ('depth_min_mm', 'depth_max_mm'):
                v = getattr(p, name)
                if not lo - margin <= v <= hi + margin:
                    out[name] = (
                        f'{name} = {v} is outside the model trained depth range '
                        f'[{lo:g}, {hi:g}] mm (+- {margin:.3g} mm)'
                    )
    if 'scale_settle_tolerance_g' not in out and 'scale_min_step_g' not in out:
        try:
            settle_config(p)
        except SettleConfigError as e:
            out['scale_min_step_g'] = str(e)
    if (
        'tolerable_negative_error_g' not in out
        and 'target_weight_g' not in out
        and p.tolerable_negative_error_g >= p.target_weight_g
    ):
        out['tolerable_negative_error_g'] = (
            f'tolerable_negative_error_g ({p.tolerable_negative_error_g}) must be < '
            f'target_weight_g ({p.target_weight_g}), or 0 for the Annex I table'
        )
    if p.fleet_topic and not _TOPIC.fullmatch(p.fleet_topic):
        out['fleet_topic'] = (
            f"fleet_topic = {p.fleet_topic!r} is not an absolute topic name ('/fleet/lots') or ''"
        )
    scale = ('roi_width', 'roi_height', 'roi_mm_per_px', 'roi_scale_tolerance')
    if p.roi_width and p.roi_height and not set(scale) & set(out):
        why = scale_problem(
            min(p.roi_width, p.roi_height),
            p.roi_mm_per_px if mm_per_px is None else mm_per_px,
            model_region_mm,
            p.roi_scale_tolerance,
        )
        if why is not None:
            out['roi_width'] = f'region of interest {p.roi.text()}: {why}'
    return out
