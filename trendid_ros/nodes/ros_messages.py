"""Message <-> array conversion at the node boundary (the only place messages become numbers).

Depth images follow REP-118: ``16UC1`` (or ``mono16``, as some drivers name it) holds
millimetres with 0 = no reading; ``32FC1`` holds metres with NaN (or any non-finite or
non-positive value) = no reading. Both become the canonical float32 millimetre array of
:mod:`trendid_ros.core.session` with NaN invalid:

    mm = uint16 value         (0 -> NaN)                 for 16UC1
    mm = 1000 * float32 value (non-finite, <= 0 -> NaN)  for 32FC1

Rows may be padded (``step >= width * bytes_per_pixel``) and either byte order is accepted.
A message that cannot be read raises :class:`InputRejectedError` naming the reason.

Arrays on the wire (``std_msgs/Float64MultiArray``, labels as INTERFACE.md says):
``grasp/weight_prediction`` is K x 3 rows of (depth_mm, mean_g, std_g); ``trend/state`` is
2 x d: z then z-dot. Weights from a ``WrenchStamped`` scale: grams = 1000 * force.z / g0.
``grasp/prediction`` (``trendid_interfaces/msg/GraspPrediction``) carries the same decision in
SI units: m = mm / 1000, kg = g / 1000. ``trend/lot_change`` (``LotChange``) is the worker's
:class:`~trendid_ros.nodes.engine.LotChanged`, stamped with the change's time. A
``sensor_msgs/CameraInfo`` gives the camera's focal length in pixels (`focal_px_of`).
``grasp/pack`` (``PackStatus``): a decision's pack (`pack_grasp_to_msg`) and a pack done
(`pack_done_to_msg`), kg.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
from builtin_interfaces.msg import Time
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Float64, Float64MultiArray, Header, MultiArrayDimension
from trendid_interfaces.msg import GraspPrediction, LotChange, LotStart, PackStatus, TrendState

from trendid_ros.core.packs import GraspAim, PackDone
from trendid_ros.core.policy import in_tolerance_probability
from trendid_ros.core.session import ImageArray

if TYPE_CHECKING:  # the model code loads torch; messages need only its types
    from trendid_ros.core.model import TrendPosterior
    from trendid_ros.nodes.engine import Decision, LotChanged

FloatArray = npt.NDArray[np.float64]

STANDARD_GRAVITY = 9.80665
"""g0 in m/s^2: a scale's force in newtons is 1000 * F / g0 grams."""

PREDICTION_LABELS = ('candidate', 'depth_mm,mean_g,std_g')
"""``layout.dim`` labels of ``grasp/weight_prediction``."""

TREND_LABELS = ('z,z_dot', 'dim')
"""``layout.dim`` labels of ``trend/state``."""

SQUARE_PIXELS = 0.02
"""Largest relative difference of a CameraInfo's fx and fy the node accepts (`focal_px_of`)."""

ENCODINGS = ('16UC1', '32FC1', 'mono16')
"""Depth encodings accepted on ``depth/image_raw``: REP-118's two, and ``mono16`` as 16UC1."""


class InputRejectedError(ValueError):
    """An input message the node cannot use; ``reason`` is its diagnostics key."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f'{reason}: {detail}')
        self.reason = reason
        """Short key counted in ``/diagnostics`` (e.g. ``image_encoding``)."""
        self.detail = detail
        """What exactly was wrong, for the log."""


def stamp_to_s(stamp: Time) -> float:
    """Seconds of a ``builtin_interfaces/Time``: (1e9 sec + nanosec) / 1e9, correctly rounded."""
    return (int(stamp.sec) * 10**9 + int(stamp.nanosec)) / 10**9


def s_to_stamp(t_s: float) -> Time:
    """``builtin_interfaces/Time`` of t_s >= 0 seconds (rounded to the nanosecond)."""
    ns = round(t_s * 1e9)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def image_to_mm(msg: Image) -> ImageArray:
    """(H, W) float32 depth in mm, NaN invalid, of a 16UC1 or 32FC1 image message."""
    if msg.encoding not in ENCODINGS:
        raise InputRejectedError(
            'image_encoding',
            f'encoding {msg.encoding!r}; expected 16UC1 (mm, 0 = invalid) '
            'or 32FC1 (m, NaN = invalid)',
        )
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h == 0 or w == 0:
        raise InputRejectedError('image_empty', f'{h} x {w} image')
    bpp = 4 if msg.encoding == '32FC1' else 2
    if step < w * bpp:
        raise InputRejectedError(
            'image_size', f'step {step} < width {w} x {bpp} bytes of {msg.encoding}'
        )
    n = len(msg.data)
    if n != step * h:
        raise InputRejectedError('image_size', f'{n} data bytes != step {step} x height {h}')
    rows = np.frombuffer(msg.data, dtype=np.uint8).reshape(h, step)[:, : w * bpp]
    order = '>' if msg.is_bigendian else '<'
    if bpp == 2:
        raw = np.ascontiguousarray(rows).view(f'{order}u2')
        mm = raw.astype(np.float32)
        mm[raw == 0] = np.nan
    else:
        metres = np.ascontiguousarray(rows).view(f'{order}f4').astype(np.float32)
        with np.errstate(invalid='ignore', over='ignore'):
            mm = metres * np.float32(1000.0)
            mm[~(np.isfinite(mm) & (metres > 0))] = np.nan
    return np.asarray(mm, dtype=np.float32)


def mm_to_image(image_mm: ImageArray, encoding: str = '16UC1') -> Image:
    """Image message (header left for the caller) of a float32 mm array, NaN invalid.

    16UC1 rounds to whole mm (NaN and values outside [1, 65535] mm become 0 = invalid);
    32FC1 stores metres (NaN stays NaN).
    """
    if image_mm.ndim != 2:
        raise ValueError(f'image must be (H, W), got shape {image_mm.shape}')
    h, w = image_mm.shape
    if encoding in ('16UC1', 'mono16'):
        with np.errstate(invalid='ignore'):
            r = np.rint(image_mm)
            ok = np.isfinite(r) & (r >= 1) & (r <= 65535)
        data = np.where(ok, r, 0).astype('<u2')
        bpp = 2
    elif encoding == '32FC1':
        data = (image_mm.astype(np.float32) / np.float32(1000.0)).astype('<f4')
        bpp = 4
    else:
        raise ValueError(f'encoding {encoding!r}; expected one of {ENCODINGS}')
    msg = Image()
    msg.height, msg.width, msg.encoding = h, w, encoding
    msg.is_bigendian = 0
    msg.step = w * bpp
    msg.data = data.tobytes()
    return msg


def _matrix_msg(rows: FloatArray, labels: tuple[str, str]) -> Float64MultiArray:
    msg = Float64MultiArray()
    n, m = rows.shape
    msg.layout.dim = [
        MultiArrayDimension(label=labels[0], size=n, stride=n * m),
        MultiArrayDimension(label=labels[1], size=m, stride=m),
    ]
    msg.layout.data_offset = 0
    msg.data = np.ascontiguousarray(rows, dtype=np.float64).ravel()
    return msg


def _matrix_of(msg: Float64MultiArray, labels: tuple[str, str], what: str) -> FloatArray:
    dims = msg.layout.dim
    got = tuple(d.label for d in dims)
    if got != labels:
        raise ValueError(f'{what}: layout labels {got}, expected {labels}')
    n, m = int(dims[0].size), int(dims[1].size)
    off = int(msg.layout.data_offset)
    data = np.asarray(msg.data, dtype=np.float64)
    if len(data) < off + n * m:
        raise ValueError(f'{what}: {len(data)} values for {n} x {m} at offset {off}')
    return data[off : off + n * m].reshape(n, m).copy()


def prediction_to_msg(
    depths_mm: FloatArray, mu_g: FloatArray, sigma_g: FloatArray
) -> Float64MultiArray:
    """``grasp/weight_prediction``: K x 3 rows (depth_mm, mean_g, std_g)."""
    return _matrix_msg(np.stack([depths_mm, mu_g, sigma_g], axis=1), PREDICTION_LABELS)


def grasp_prediction_to_msg(
    header: Header,
    depths_mm: FloatArray,
    mu_g: FloatArray,
    sigma_g: FloatArray,
    index: int,
    target_g: float,
    tol_g: float,
) -> GraspPrediction:
    """``grasp/prediction``: the decision in SI units, P(|w - target| <= tol) per candidate."""
    p = in_tolerance_probability(mu_g, sigma_g, target_g, tol_g)
    return GraspPrediction(
        header=header,
        depths_m=(np.asarray(depths_mm, dtype=np.float64) / 1000.0).tolist(),
        mean_kg=(np.asarray(mu_g, dtype=np.float64) / 1000.0).tolist(),
        std_kg=(np.asarray(sigma_g, dtype=np.float64) / 1000.0).tolist(),
        p_in_tolerance=p.tolist(),
        target_kg=target_g / 1000.0,
        tolerance_kg=tol_g / 1000.0,
        chosen_depth_m=float(depths_mm[index]) / 1000.0,
        chosen_index=int(index),
    )


def pack_grasp_to_msg(
    header: Header, aim: GraspAim, max_topups: int, nominal_g: float, t1_g: float
) -> PackStatus:
    """``grasp/pack`` with a decision: the pack its grasp goes into (event ``grasp``)."""
    return PackStatus(
        header=header,
        event=PackStatus.EVENT_GRASP,
        pack_id=aim.pack_id,
        grasp=aim.grasp,
        max_topups=max_topups,
        weight=aim.held_g / 1000.0,
        aim=aim.target_g / 1000.0,
        reason='',
        nominal=nominal_g / 1000.0,
        tolerable_negative_error=t1_g / 1000.0,
    )


def pack_done_to_msg(done: PackDone, max_topups: int) -> PackStatus:
    """``grasp/pack`` for a pack that is done (event ``done``, stamped its last grasp's)."""
    header = Header()
    if math.isfinite(done.t_s) and done.t_s >= 0:
        header.stamp = s_to_stamp(done.t_s)
    return PackStatus(
        header=header,
        event=PackStatus.EVENT_DONE,
        pack_id=done.pack_id,
        grasp=done.grasps,
        max_topups=max_topups,
        weight=done.weight_g / 1000.0,
        aim=0.0,
        reason=done.reason,
        nominal=done.nominal_g / 1000.0,
        tolerable_negative_error=done.t1_g / 1000.0,
    )


def decision_msgs(
    d: Decision, header: Header, target_g: float, tol_g: float
) -> tuple[GraspPrediction, Float64MultiArray, Float64]:
    """A decision: ``grasp/prediction``, ``grasp/weight_prediction``, ``grasp/insertion_depth``."""
    return (
        grasp_prediction_to_msg(header, d.depths_mm, d.mu_g, d.sigma_g, d.index, target_g, tol_g),
        prediction_to_msg(d.depths_mm, d.mu_g, d.sigma_g),
        Float64(data=d.depth_mm),
    )


def prediction_from_msg(msg: Float64MultiArray) -> FloatArray:
    """(K, 3) rows (depth_mm, mean_g, std_g) of a ``grasp/weight_prediction`` message."""
    rows = _matrix_of(msg, PREDICTION_LABELS, 'grasp/weight_prediction')
    if rows.shape[1] != 3:
        raise ValueError(f'grasp/weight_prediction: {rows.shape[1]} columns, expected 3')
    return rows


def trend_to_msg(z: FloatArray, z_dot: FloatArray) -> Float64MultiArray:
    """``trend/state``: 2 x d, z then z-dot."""
    return _matrix_msg(np.stack([z, z_dot]), TREND_LABELS)


def trend_state_to_msg(
    header: Header, state: FloatArray, cov: FloatArray, in_window: int, in_lot: int
) -> TrendState:
    """``trend/stamped``: Z = [z; z_dot] (2d,) and its (2d, 2d) covariance, row-major."""
    z = np.asarray(state, dtype=np.float64)
    d = len(z) // 2
    return TrendState(
        header=header,
        z=z[:d].tolist(),
        z_dot=z[d:].tolist(),
        covariance=np.asarray(cov, dtype=np.float64).ravel().tolist(),
        grasps_in_window=int(in_window),
        grasps_in_lot=int(in_lot),
    )


def trend_msgs(
    post: TrendPosterior, in_lot: int, now: Time
) -> tuple[Float64MultiArray, TrendState]:
    """A posterior as ``trend/state`` and ``trend/stamped`` (``in_lot``: grasps in the lot).

    Stamped with the newest grasp's image stamp, or ``now`` before any grasp.
    """
    z = np.asarray(post.Z, dtype=np.float64)
    d = len(z) // 2
    stamp = s_to_stamp(float(post.times_s[-1])) if post.n_grasps else now
    return (
        trend_to_msg(z[:d], z[d:]),
        trend_state_to_msg(Header(stamp=stamp), post.Z, post.cov, post.n_grasps, in_lot),
    )


def trend_from_msg(msg: Float64MultiArray) -> FloatArray:
    """(2, d) rows z, z-dot of a ``trend/state`` message."""
    rows = _matrix_of(msg, TREND_LABELS, 'trend/state')
    if rows.shape[0] != 2:
        raise ValueError(f'trend/state: {rows.shape[0]} rows, expected 2 (z, z_dot)')
    return rows


def lot_change_to_msg(change: LotChanged, now: Time) -> LotChange:
    """``trend/lot_change``, stamped with the change's time (``now`` if it has none)."""
    e = change.event
    msg = LotChange(
        reason=e.reason,
        score=float(e.score),
        grasps_in_lot=int(e.grasps_in_lot),
        onset=int(e.onset),
        ended_lot=e.ended.lot_id if e.ended is not None else '',
        component=change.component,
        lot_changes=int(change.changes),
    )
    msg.header.stamp = s_to_stamp(e.t_s) if math.isfinite(e.t_s) else now
    return msg


def wrench_to_g(msg: WrenchStamped) -> float:
    """Grams on a force scale: 1000 * force.z / g0 (force.z in N, positive = load)."""
    return 1000.0 * float(msg.wrench.force.z) / STANDARD_GRAVITY


def g_to_wrench(weight_g: float) -> WrenchStamped:
    """``WrenchStamped`` (header left for the caller) whose force.z weighs ``weight_g``."""
    msg = WrenchStamped()
    msg.wrench.force.z = weight_g * STANDARD_GRAVITY / 1000.0
    return msg


def focal_px_of(msg: CameraInfo) -> float:
    """The focal length f = K[0] / max(binning_x, 1) in pixels of the published image.

    The camera's scale at distance Z is Z / f mm per pixel (the node takes Z = the floor's
    distance, ``cell_calibration``). Refused as ``camera_info_invalid``: a focal length that
    is not finite and positive, or pixels more than `SQUARE_PIXELS` from square (fx / bx
    against fy / by): the footprint volume assumes one scale for both axes.
    """
    k = list(msg.k)
    fx, fy = float(k[0]), float(k[4])
    if not (math.isfinite(fx) and math.isfinite(fy) and fx > 0 and fy > 0):
        raise InputRejectedError(
            'camera_info_invalid', f'focal lengths K[0] = {fx}, K[4] = {fy} px must be > 0'
        )
    sx, sy = fx / max(int(msg.binning_x), 1), fy / max(int(msg.binning_y), 1)
    if abs(sx / sy - 1.0) > SQUARE_PIXELS:
        raise InputRejectedError(
            'camera_info_invalid',
            f'pixels are not square: fx {sx:.6g} px, fy {sy:.6g} px (after binning) differ by '
            f'more than {100 * SQUARE_PIXELS:g} %',
        )
    return sx


def camera_info_msg(mm_per_px: float, floor_mm: float, rows: int, cols: int) -> CameraInfo:
    """A pinhole ``CameraInfo`` of a rows x cols image whose scale at the floor is mm_per_px.

    fx = fy = floor_mm / mm_per_px, principal point at the image centre, no distortion
    (``plumb_bob``, D = 0), no binning; header left for the caller.
    """
    f = floor_mm / mm_per_px
    cx, cy = (cols - 1) / 2.0, (rows - 1) / 2.0
    msg = CameraInfo()
    msg.height, msg.width = rows, cols
    msg.distortion_model = 'plumb_bob'
    msg.d = [0.0] * 5
    msg.k = [f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg


def lot_start_text(msg: LotStart) -> str:
    """What an announced lot start says, for the log."""
    return (
        f'batch {msg.batch or "(none)"}, material {msg.material or "(unchanged)"} (an '
        'announced lot change, published on trend/lot_change)'
    )


RESET_TEXT = (
    'Trend state reset for a new environment (an announced lot change, published on '
    'trend/lot_change); journal kept'
)
"""The ``~/reset_trend`` answer (and log line)."""
