"""The world file: every setting of a MuJoCo granular cell, loaded into dataclasses.

A world file is YAML with the sections below (docs/WORLD.md describes each key, the defaults
are the dataclass defaults here); `load_world` refuses an unknown key, a wrong type or a value
out of range with a `WorldFileError` naming the file and the field::

    name: <text>                       # the world's name (bag facts)
    solver:   SolverConfig             # pinned: held mass depends on it
    patch:    PatchConfig              # the local patch of the tray and its pour
    camera:   CameraConfig             # the depth camera above the patch
    scale:    ScaleConfig              # the per-grasp scale
    session:  SessionConfig            # sessions, grasps, depth range, cycle times
    drift:    DriftConfig              # how moisture wanders within a session
    materials: {name: MaterialConfig}  # food pieces and their moisture response
    grippers:  {factory: GripperConfig}  # each factory's clamshell gripper, f1 first

Lengths are mm, times s, forces N, densities kg/m^3 (MuJoCo runs in SI: the model builder
converts).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from trendid_ros.core.calibration import CellCalibration

SHAPES = ('capsule', 'box', 'ellipsoid')
"""Piece shapes: a capsule (radius, cylinder length), a box or an ellipsoid (three axes)."""
WORLD_LATENT_NAMES = ('moisture', 'friction', 'density_kg_m3')
"""What a world session's ``latent`` rows hold (the truth of the drifting physics)."""


class WorldFileError(ValueError):
    """A world file that cannot be read, or a field of it that is unknown or out of range."""


class _FieldError(ValueError):
    """A value out of range: ``field`` names it (joined into a path by the loader)."""

    def __init__(self, name: str, message: str) -> None:
        super().__init__(message)
        self.field = name


def _need(ok: bool, name: str, message: str) -> None:
    if not ok:
        raise _FieldError(name, message)


def _range(value: tuple[float, float], name: str, low: float = 0.0) -> None:
    _need(
        len(value) == 2 and low <= value[0] <= value[1],
        name,
        f'must be [lo, hi] with {low:g} <= lo <= hi, got {list(value)}',
    )


@dataclass(frozen=True)
class SolverConfig:
    """MuJoCo's solver, pinned in the world file (held mass depends on it)."""

    timestep_s: float = 0.006
    """Physics step, s."""
    iterations: int = 10
    """PGS iterations per step (5 inflated held mass by 60% in the issue's probe)."""
    solver: str = 'PGS'
    """Constraint solver (``PGS``: hundreds of free bodies; Newton is ~10x slower)."""
    jacobian: str = 'sparse'
    """Constraint Jacobian layout."""
    integrator: str = 'implicitfast'
    """Integrator."""
    cone: str = 'elliptic'
    """Friction cone (``elliptic``: fewer rows and calmer piles than ``pyramidal`` here)."""
    contact_solref: tuple[float, float] = (0.012, 1.0)
    """Contact time constant (s, >= 2 timesteps) and damping ratio: the stiffest stable."""
    contact_solimp: tuple[float, float, float] = (0.95, 0.99, 0.001)
    """Contact impedance (dmin, dmax, width m)."""
    rotational_armature: float = 2.0
    """Armature on each piece's rotational dofs, as a multiple of its largest principal
    inertia: millimetre pieces at a 6 ms step otherwise spin up in contact and explode."""

    def __post_init__(self) -> None:
        _need(self.timestep_s > 0, 'timestep_s', f'must be > 0, got {self.timestep_s}')
        _need(self.iterations >= 1, 'iterations', f'must be >= 1, got {self.iterations}')
        _need(self.solver in ('PGS', 'CG', 'Newton'), 'solver', 'PGS, CG or Newton')
        _need(self.jacobian in ('sparse', 'dense', 'auto'), 'jacobian', 'sparse, dense, auto')
        _need(
            self.integrator in ('implicitfast', 'implicit', 'Euler', 'RK4'),
            'integrator',
            'implicitfast, implicit, Euler or RK4',
        )
        _need(self.cone in ('elliptic', 'pyramidal'), 'cone', 'elliptic or pyramidal')
        _need(
            self.contact_solref[0] >= 2 * self.timestep_s - 1e-12,
            'contact_solref',
            f'time constant {self.contact_solref[0]} s must be >= 2 timesteps',
        )


@dataclass(frozen=True)
class PatchConfig:
    """The local patch of the tray under the gripper: walls, food layer, pour and settle."""

    size_mm: tuple[float, float] = (44.0, 36.0)
    """Inner size (x along the jaws' closing, y), mm; larger than every open gripper."""
    wall_mm: float = 300.0
    """Height of the patch's walls, mm (invisible to the camera; above the pour's top)."""
    layer_mm: float = 42.0
    """Target food layer after the pour, mm: the piece count is layer x area x packing /
    mean piece volume (the material's ``pour_packing``, else its stated packing)."""
    pour_s: float = 2.4
    """Settle time of the initial pour, s."""
    settle_s: float = 0.24
    """Re-settle time after the held pieces are laid back as a level layer, s."""
    eject_margin_mm: float = 5.0
    """A piece further outside the patch than this (or below the floor) counts as ejected."""

    def __post_init__(self) -> None:
        _need(min(self.size_mm) > 0, 'size_mm', f'must be > 0, got {list(self.size_mm)}')
        _need(self.layer_mm > 0, 'layer_mm', f'must be > 0, got {self.layer_mm}')
        _need(self.wall_mm > self.layer_mm, 'wall_mm', 'must exceed layer_mm')
        _need(self.pour_s > 0 and self.settle_s >= 0, 'pour_s', 'pour_s > 0, settle_s >= 0')


@dataclass(frozen=True)
class CameraConfig:
    """The depth camera: a pinhole above the patch centre, rays by ``mj_multiRay``.

    D = q(Z + sigma(Z) eps), Z the depth along the optical axis, sigma(Z) = depth_noise_mm
    (Z / 400)^2, q rounding to depth_quantum_mm; a pixel drops out (NaN) with probability
    invalid_fraction, and with invalid_slope_prob where |grad H| > invalid_slope (the same
    noise model as the closed-form simulator's camera, `core/sim/camera.py`).
    """

    height_mm: float = 400.0
    """Camera to tray floor, mm (the calibration's floor_mm)."""
    image_px: int = 64
    """Side of the square depth image of the patch, px."""
    mm_per_px: float = 0.6875
    """Pixel size at the floor, mm (64 px x 0.6875 = 44 mm: the patch's x size)."""
    depth_noise_mm: float = 0.5
    """Depth noise std at 400 mm, mm."""
    depth_quantum_mm: float = 1.0
    """Depth quantisation (1 mm = 16UC1); 0 keeps floats."""
    invalid_fraction: float = 0.004
    """Random dropout probability per pixel."""
    invalid_slope: float = 3.0
    """Slope (mm/mm) above which a pixel may be shadowed ..."""
    invalid_slope_prob: float = 0.1
    """... with this probability."""
    surface_patch_mm: float = 6.0
    """Side of the centre patch whose mean height is the gripper's surface reference, mm."""

    def __post_init__(self) -> None:
        _need(self.height_mm > 0, 'height_mm', f'must be > 0, got {self.height_mm}')
        _need(self.image_px >= 8, 'image_px', f'must be >= 8, got {self.image_px}')
        _need(self.mm_per_px > 0, 'mm_per_px', f'must be > 0, got {self.mm_per_px}')
        _need(self.depth_noise_mm >= 0, 'depth_noise_mm', 'must be >= 0')
        _need(0 <= self.invalid_fraction < 1, 'invalid_fraction', 'must be in [0, 1)')

    @property
    def camera_height_mm(self) -> float:
        """The camera noise model's name for height_mm (`core/sim/camera.depth_image`)."""
        return self.height_mm


@dataclass(frozen=True)
class ScaleConfig:
    """The per-grasp scale under the output bin: held mass + noise, rounded."""

    noise_g: float = 0.02
    """Std of the scale's reading, g."""
    quantum_g: float = 0.01
    """Resolution of the reading, g (0: none)."""

    def __post_init__(self) -> None:
        _need(self.noise_g >= 0, 'noise_g', 'must be >= 0')
        _need(self.quantum_g >= 0, 'quantum_g', 'must be >= 0')


@dataclass(frozen=True)
class SessionConfig:
    """The data set: sessions, grasps, exploration depths and cycle times (as `SimConfig`)."""

    seed: int = 0
    """Master seed of the data set."""
    sessions_per_material: int = 10
    """Sessions (dates) per material."""
    grasps_per_session: int = 45
    """Labelled grasps per session."""
    start_date: str = '2026-03-02'
    """ISO date of the first session."""
    max_days_between: int = 3
    """Largest gap in days between two sessions of one material."""
    depth_min_mm: float = 6.0
    """Smallest insertion depth of the exploration policy and the closed loop, mm."""
    depth_max_mm: float = 36.0
    """Largest insertion depth, mm."""
    target_weight_g: float = 6.0
    """Closed-loop target weight, g."""
    tolerance_g: float = 0.75
    """Closed-loop tolerance, g."""
    cycle_s: float = 15.0
    """Shortest time between two grasps, s."""
    gap_mean_s: float = 15.0
    """Mean exponential extra time between grasps, s."""
    pause_prob: float = 0.05
    """Probability of an operator pause after a grasp ..."""
    pause_s: tuple[float, float] = (120.0, 600.0)
    """... lasting uniformly this long, s."""

    def __post_init__(self) -> None:
        _need(self.sessions_per_material >= 1, 'sessions_per_material', 'must be >= 1')
        _need(self.grasps_per_session >= 1, 'grasps_per_session', 'must be >= 1')
        _need(
            0 <= self.depth_min_mm < self.depth_max_mm,
            'depth_min_mm',
            f'need 0 <= depth_min_mm < depth_max_mm, got {self.depth_min_mm}..{self.depth_max_mm}',
        )
        _need(self.cycle_s > 0 and self.gap_mean_s >= 0, 'cycle_s', 'cycle_s > 0, gap >= 0')
        _range(self.pause_s, 'pause_s')


@dataclass(frozen=True)
class DriftConfig:
    """Moisture within a session: start and trend from the condition, plus a wiggle.

    m(t) follows dm = v dt with v = rate + w(t), w an Ornstein-Uhlenbeck wiggle of correlation
    time wiggle_tau_s and stationary std wiggle_rel |rate| + wiggle_floor_per_h; m is kept in
    moisture_range. Each session draws its start m0 ~ N(condition.moisture, start_jitter) and
    its rate ~ rate_per_h (1 + rate_jitter N(0, 1)).
    """

    start_jitter: float = 0.02
    """Std of a session's start moisture around its condition's."""
    rate_jitter: float = 0.3
    """Relative std of a session's moisture rate around its condition's."""
    wiggle_tau_s: float = 600.0
    """Correlation time of the wiggle on the rate, s."""
    wiggle_rel: float = 0.8
    """Wiggle std relative to |rate| ..."""
    wiggle_floor_per_h: float = 0.01
    """... plus this floor, per hour."""
    moisture_range: tuple[float, float] = (0.0, 0.4)
    """Physical bounds of the moisture (water mass fraction)."""

    def __post_init__(self) -> None:
        _need(self.wiggle_tau_s > 0, 'wiggle_tau_s', 'must be > 0')
        _range(self.moisture_range, 'moisture_range')


@dataclass(frozen=True)
class ConditionConfig:
    """A recurring prototype lot of a material."""

    moisture: float
    """Moisture at the start of a session."""
    rate_per_h: float
    """Mean moisture velocity, per hour (wetting > 0, drying < 0)."""
    size_scale: float = 1.0
    """Scale of the lot's piece sizes (a coarser or finer cut)."""

    def __post_init__(self) -> None:
        _need(0 <= self.moisture <= 1, 'moisture', f'must be in [0, 1], got {self.moisture}')
        _need(self.size_scale > 0, 'size_scale', f'must be > 0, got {self.size_scale}')


@dataclass(frozen=True)
class MaterialConfig:
    """One food's pieces, its stated bulk properties and its response to moisture.

    At moisture m: friction mu(m) = friction + friction_per_moisture m; piece density
    rho(m) = density_kg_m3 (1 + density_per_moisture m) (water adds mass).
    """

    shape: str = 'capsule'
    """Piece shape (`SHAPES`)."""
    radius_mm: tuple[float, float] = (1.8, 2.4)
    """Range of the piece's half-width (capsule radius, box or ellipsoid y half-axis), mm."""
    length_mm: tuple[float, float] = (4.0, 8.0)
    """Range of the piece's length (capsule: its cylinder part; box, ellipsoid: x axis), mm."""
    thickness_mm: tuple[float, float] = (0.0, 0.0)
    """Range of the z thickness of a box or ellipsoid, mm (unused for capsules)."""
    density_kg_m3: float = 950.0
    """Density of the dry pieces themselves, kg/m^3."""
    friction: float = 0.6
    """Sliding friction of dry pieces (piece-piece and piece-gripper)."""
    packing: float = 0.55
    """Stated solid fraction of the poured bulk (bulk density = density x packing)."""
    pour_packing: float = 0.0
    """Solid fraction the world's pour actually reaches (``trendid world-check``'s bulk density /
    piece density: soft contacts pack denser than stated); the piece count fills the patch's
    ``layer_mm`` at it. 0: the stated ``packing``."""
    repose_deg: float = 35.0
    """Stated angle of repose of a poured pile, degrees (checked by `trendid world-check`)."""
    friction_per_moisture: float = 1.5
    """Friction gained per unit moisture (sticky wet pieces)."""
    density_per_moisture: float = 1.0
    """Relative density gained per unit moisture."""
    conditions: tuple[ConditionConfig, ...] = ()
    """Recurring prototype lots (at least one)."""

    def __post_init__(self) -> None:
        _need(self.shape in SHAPES, 'shape', f'must be one of {SHAPES}, got {self.shape!r}')
        _range(self.radius_mm, 'radius_mm', 0.1)
        _range(self.length_mm, 'length_mm')
        _range(self.thickness_mm, 'thickness_mm')
        _need(
            self.shape == 'capsule' or self.thickness_mm[0] > 0,
            'thickness_mm',
            f'a {self.shape} needs thickness_mm > 0',
        )
        _need(self.density_kg_m3 > 0, 'density_kg_m3', 'must be > 0')
        _need(self.friction > 0, 'friction', 'must be > 0')
        _need(0 < self.packing < 1, 'packing', f'must be in (0, 1), got {self.packing}')
        _need(
            0 <= self.pour_packing < 1,
            'pour_packing',
            f'must be in [0, 1), got {self.pour_packing}',
        )
        _need(len(self.conditions) >= 1, 'conditions', 'need at least one condition')

    def friction_at(self, moisture: float) -> float:
        """Sliding friction at a moisture."""
        return self.friction + self.friction_per_moisture * moisture

    def density_at(self, moisture: float) -> float:
        """Piece density at a moisture, kg/m^3."""
        return self.density_kg_m3 * (1.0 + self.density_per_moisture * moisture)

    def mean_piece_mm3(self, size_scale: float = 1.0) -> float:
        """Mean piece volume, mm^3 (at the mid sizes)."""
        r = 0.5 * sum(self.radius_mm) * size_scale
        ln = 0.5 * sum(self.length_mm) * size_scale
        t = 0.5 * sum(self.thickness_mm) * size_scale
        if self.shape == 'capsule':
            return math.pi * r * r * ln + 4.0 / 3.0 * math.pi * r**3
        if self.shape == 'box':
            return ln * 2 * r * t
        return math.pi / 6.0 * ln * 2 * r * t


@dataclass(frozen=True)
class GripperConfig:
    """One factory's clamshell: two box fingers with a bottom lip on force-limited slides.

    The fingers close along x; closed, their inner faces are gap_mm apart and the lips (each
    gap_mm / 2 long unless lip_mm says) meet under the material: a bucket of gap_mm x width_mm
    (the calibration's footprint length x width). Open, each finger stands stroke_mm further
    out. Motion: from approach_mm above the surface reference, down at descend_mm_s to the
    insertion depth, close in close_s, up at lift_mm_s to lift_clear_mm above the pile's top,
    hold hold_s, then weigh what stayed between the jaws.
    """

    gap_mm: float = 20.0
    """Inner gap of the closed jaws along x, mm (the footprint length)."""
    width_mm: float = 24.0
    """Finger width along y, mm (the footprint width)."""
    stroke_mm: float = 7.0
    """Opening of each finger beyond the closed gap, mm."""
    finger_height_mm: float = 50.0
    """Height of the finger plates, mm."""
    thickness_mm: float = 1.5
    """Plate and lip thickness, mm."""
    lip_mm: float = 0.0
    """Lip length inward from each finger, mm (0: gap_mm / 2, the lips meet)."""
    close_force_n: float = 4.0
    """Force limit of each finger's position actuator, N."""
    close_s: float = 0.15
    """Closing time, s."""
    descend_mm_s: float = 150.0
    """Insertion speed, mm/s."""
    lift_mm_s: float = 200.0
    """Lift speed, mm/s."""
    approach_mm: float = 4.0
    """Start of the insertion above the surface reference, mm."""
    lift_clear_mm: float = 12.0
    """Lift until the lips are this far above the pile's highest piece, mm."""
    hold_s: float = 0.15
    """Hold before weighing (loose pieces fall off), s."""
    friction: float = 0.5
    """Sliding friction of the fingers (combined with the pieces' by MuJoCo's max rule)."""

    def __post_init__(self) -> None:
        for name in ('gap_mm', 'width_mm', 'stroke_mm', 'finger_height_mm', 'thickness_mm'):
            _need(getattr(self, name) > 0, name, f'must be > 0, got {getattr(self, name)}')
        for name in ('close_force_n', 'close_s', 'descend_mm_s', 'lift_mm_s', 'friction'):
            _need(getattr(self, name) > 0, name, f'must be > 0, got {getattr(self, name)}')
        _need(0 <= self.lip_mm <= self.gap_mm, 'lip_mm', 'must be in [0, gap_mm]')
        _need(self.hold_s >= 0 and self.approach_mm >= 0, 'hold_s', 'hold_s, approach >= 0')

    @property
    def lip_length_mm(self) -> float:
        """Lip length actually used, mm."""
        return self.lip_mm or self.gap_mm / 2.0

    @property
    def open_span_mm(self) -> float:
        """Outer x extent of the open gripper, mm."""
        return self.gap_mm + 2.0 * (self.stroke_mm + self.thickness_mm)


@dataclass(frozen=True)
class WorldConfig:
    """A whole world: one world file (module docstring)."""

    name: str = 'world'
    """The world's name (bag facts)."""
    solver: SolverConfig = field(default_factory=SolverConfig)
    """Solver settings."""
    patch: PatchConfig = field(default_factory=PatchConfig)
    """The local patch."""
    camera: CameraConfig = field(default_factory=CameraConfig)
    """The depth camera."""
    scale: ScaleConfig = field(default_factory=ScaleConfig)
    """The per-grasp scale."""
    session: SessionConfig = field(default_factory=SessionConfig)
    """Sessions and cycle times."""
    drift: DriftConfig = field(default_factory=DriftConfig)
    """Moisture drift."""
    materials: dict[str, MaterialConfig] = field(default_factory=dict)
    """Materials by name."""
    grippers: dict[str, GripperConfig] = field(default_factory=dict)
    """Factories' grippers by factory name, in order."""
    source: str = ''
    """Where it was loaded from ('' if built in code)."""
    digest: str = ''
    """sha256 of the world file's text (the cache key; '' if built in code)."""

    def __post_init__(self) -> None:
        _need(bool(self.materials), 'materials', 'need at least one material')
        _need(bool(self.grippers), 'grippers', 'need at least one gripper (factory)')
        px, py = self.patch.size_mm
        for name, g in self.grippers.items():
            _need(
                g.open_span_mm < px and g.width_mm < py,
                f'grippers.{name}',
                f'the open gripper ({g.open_span_mm:g} x {g.width_mm:g} mm) does not fit '
                f'the patch ({px:g} x {py:g} mm)',
            )
        _need(
            self.patch.layer_mm > self.session.depth_max_mm,
            'patch.layer_mm',
            f'the layer ({self.patch.layer_mm:g} mm) must exceed session.depth_max_mm '
            f'({self.session.depth_max_mm:g} mm)',
        )

    @property
    def factories(self) -> tuple[str, ...]:
        """Factory names in order."""
        return tuple(self.grippers)

    def gripper(self, factory: str) -> GripperConfig:
        """A factory's gripper; WorldFileError naming the known ones."""
        if factory not in self.grippers:
            raise WorldFileError(
                f'{self.where}: unknown factory {factory!r}; known: {self.factories}'
            )
        return self.grippers[factory]

    def material(self, name: str) -> MaterialConfig:
        """A material; WorldFileError naming the known ones."""
        if name not in self.materials:
            raise WorldFileError(
                f'{self.where}: unknown material {name!r}; known: {sorted(self.materials)}'
            )
        return self.materials[name]

    @property
    def where(self) -> str:
        """The world file's path, or ``world <name>``."""
        return self.source or f'world {self.name}'

    def calibration(self, factory: str) -> CellCalibration:
        """The cell calibration of a factory (what its bags state)."""
        g = self.gripper(factory)
        return CellCalibration(
            mm_per_px=self.camera.mm_per_px,
            floor_mm=self.camera.height_mm,
            footprint_length_mm=g.gap_mm,
            footprint_width_mm=g.width_mm,
            footprint_angle_deg=0.0,
            surface_patch_mm=self.camera.surface_patch_mm,
            surface_ref='mean',
        )

    def with_session(self, **changes: Any) -> WorldConfig:
        """A copy with some `SessionConfig` fields replaced (CLI overrides)."""
        try:
            session = dataclasses.replace(self.session, **changes)
        except _FieldError as e:
            raise WorldFileError(f'{self.where}: session.{e.field}: {e}') from None
        return dataclasses.replace(self, session=session)


def _convert(tp: Any, value: Any, where: str) -> Any:
    """Value converted to the annotated type tp, or _FieldError('', ...)."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return _build(tp, value, where)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise _FieldError('', f'must be a list, got {value!r}')
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f'{where}[{i}]') for i, v in enumerate(value))
        if len(value) != len(args):
            raise _FieldError('', f'must have {len(args)} entries, got {len(value)}')
        return tuple(
            _convert(a, v, f'{where}[{i}]')
            for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if origin is dict:
        _, vt = typing.get_args(tp)
        if not isinstance(value, dict):
            raise _FieldError('', f'must be a mapping, got {value!r}')
        return {str(k): _convert(vt, v, f'{where}.{k}') for k, v in value.items()}
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise _FieldError('', f'must be a number, got {value!r}')
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _FieldError('', f'must be an integer, got {value!r}')
        return value
    if tp is str:
        if not isinstance(value, str | int | float) or isinstance(value, bool):
            raise _FieldError('', f'must be text, got {value!r}')
        return str(value)
    raise TypeError(f'world file type {tp} not handled')  # pragma: no cover


def _build(cls: type[Any], data: Any, where: str) -> Any:
    """A dataclass from a mapping; WorldFileError naming the field path."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise WorldFileError(f'{where}: must be a mapping, got {data!r}')
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.name not in ('source', 'digest')}
    unknown = sorted(set(map(str, data)) - names)
    if unknown:
        raise WorldFileError(f'{where}: unknown key(s) {unknown}; known: {sorted(names)}')
    kwargs = {}
    for key, value in data.items():
        try:
            kwargs[key] = _convert(hints[key], value, f'{where}.{key}')
        except _FieldError as e:
            raise WorldFileError(f'{where}.{key}: {e}') from None
    try:
        return cls(**kwargs)
    except TypeError as e:
        raise WorldFileError(f'{where}: {e}') from None
    except _FieldError as e:
        raise WorldFileError(f'{where}.{e.field}: {e}') from None


def parse_world(text: str, source: str = '<text>') -> WorldConfig:
    """A world from world-file text; WorldFileError naming ``source`` and the field."""
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise WorldFileError(f'{source}: not YAML: {e}') from None
    world: WorldConfig = _build(WorldConfig, data, source)
    digest = hashlib.sha256(text.encode()).hexdigest()
    return dataclasses.replace(world, source=source, digest=digest)


def load_world(path: Path | str) -> WorldConfig:
    """A world from a world file (module docstring); WorldFileError naming file and field."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise WorldFileError(f'{p}: cannot read the world file: {e.strerror}') from None
    return parse_world(text, str(p))
