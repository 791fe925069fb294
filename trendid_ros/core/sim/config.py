"""Simulator configuration: `SimConfig` and the material and gripper tables it refers to.

Latent state (L = 3, in this order, see `LATENT_NAMES`):

- moisture ``m``: surface water mass fraction (0..0.4); water adds mass and makes the food
  sticky (better capture, more material packs into the gripper);
- packing ``phi``: solid volume fraction of the bulk (0.2..0.65); bulk density is proportional;
- particle size ``d``: typical piece size in mm (2..15); coarse pieces jam and fall out.

A *condition* is a recurring prototype of the latent state (a lot of food prepared in a given
way) with its typical drift rates; each session starts from one condition plus jitter.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from trendid_ros.core.calibration import CellCalibration

PHYSICS_VARIANTS = ('base', 'round_jaws', 'compaction', 'surface_max')
"""Grasp physics of `SimConfig.physics_variant` (formulas in `physics`)."""
LATENT_NAMES = ('moisture', 'packing', 'particle_mm')
"""Names of the latent dimensions, in order."""
LATENT_LOW = (0.0, 0.2, 2.0)
"""Physical lower bounds of the latent state."""
LATENT_HIGH = (0.4, 0.65, 15.0)
"""Physical upper bounds of the latent state."""


class SimConfigError(ValueError):
    """A simulator option is out of range or names an unknown material or factory."""


@dataclass(frozen=True)
class Condition:
    """A recurring prototype of the latent state of one material."""

    start: tuple[float, float, float]
    """Latent state (moisture, packing, particle_mm) at the start of a session."""
    rate_per_h: tuple[float, float, float]
    """Mean drift velocity per hour (drying < 0 moisture, compaction > 0 packing)."""


@dataclass(frozen=True)
class MaterialSpec:
    """Physical constants and image texture of one chopped food."""

    particle_density_g_mm3: float
    """Density of the food pieces themselves, g/mm^3 (water is 1e-3)."""
    particle_ref_mm: float
    """Reference piece size d0 of the capture-efficiency and capacity laws, mm."""
    texture: str
    """Surface texture kind: ``rings`` (hollow cylinders) or ``discs`` (flat slices)."""
    piece_radius_mm: tuple[float, float]
    """Range of piece radii in the texture, mm."""
    piece_height_mm: float
    """Height of one piece above the bulk surface in the texture, mm."""
    piece_wall_mm: float
    """Ring wall half-width (rings) or edge softness (discs), mm."""
    pieces_per_cm2: float
    """Texture density: piece centres per cm^2 of tray."""
    conditions: tuple[Condition, ...]
    """Recurring prototype conditions of this material."""


@dataclass(frozen=True)
class GripperSpec:
    """One factory's robot end effector."""

    length_mm: float
    """Footprint length along the image x axis, mm."""
    width_mm: float
    """Footprint width along the image y axis, mm."""
    efficiency: float
    """Base capture efficiency eta_f: fraction of the material in the footprint that is held."""
    capacity_mm3: float
    """Soft capacity C_f of the closed jaws, mm^3: deep insertion saturates (spills) beyond it."""


MATERIALS: dict[str, MaterialSpec] = {
    'green_onion': MaterialSpec(
        particle_density_g_mm3=0.95e-3,
        particle_ref_mm=6.0,
        texture='rings',
        piece_radius_mm=(1.5, 3.0),
        piece_height_mm=4.0,
        piece_wall_mm=0.6,
        pieces_per_cm2=5.0,
        conditions=(
            Condition((0.22, 0.39, 6.0), (-0.10, 0.02, -0.3)),
            Condition((0.06, 0.31, 7.0), (-0.02, 0.06, -0.2)),
            Condition((0.14, 0.59, 5.0), (-0.05, 0.01, -0.1)),
            Condition((0.10, 0.45, 9.5), (-0.03, 0.04, -0.8)),
        ),
    ),
    'chili': MaterialSpec(
        particle_density_g_mm3=1.05e-3,
        particle_ref_mm=5.0,
        texture='discs',
        piece_radius_mm=(3.5, 6.0),
        piece_height_mm=2.5,
        piece_wall_mm=0.7,
        pieces_per_cm2=1.5,
        conditions=(
            Condition((0.20, 0.37, 5.0), (-0.08, 0.02, -0.2)),
            Condition((0.05, 0.29, 6.0), (-0.02, 0.06, -0.2)),
            Condition((0.12, 0.56, 4.0), (-0.04, 0.01, -0.1)),
            Condition((0.09, 0.42, 8.0), (-0.04, 0.04, -0.6)),
        ),
    ),
}
"""Known materials by name."""

GRIPPERS: tuple[GripperSpec, ...] = (
    GripperSpec(length_mm=36.0, width_mm=24.0, efficiency=0.95, capacity_mm3=80000.0),
    GripperSpec(length_mm=40.0, width_mm=26.0, efficiency=0.80, capacity_mm3=75000.0),
    GripperSpec(length_mm=34.0, width_mm=24.0, efficiency=1.00, capacity_mm3=150000.0),
)
"""Grippers of factories f1, f2, f3: balanced, wide but spilling, narrow and linear."""


@dataclass(frozen=True)
class SimConfig:
    """Every option of the synthetic cell; the defaults reproduce the paper's dataset shape."""

    seed: int = 0
    """Master seed: every random stream derives from it (SeedSequence)."""
    n_factories: int = 3
    """Number of factories f1..fn (at most len(GRIPPERS))."""
    materials: tuple[str, ...] = ('green_onion', 'chili')
    """Materials, keys of `MATERIALS`."""
    sessions_per_material: int = 10
    """Sessions (dates) per material."""
    grasps_per_session: int = 45
    """Labelled grasps per session."""
    start_date: str = '2026-03-02'
    """ISO date of the first session; later sessions follow 1..`max_days_between` days apart."""
    max_days_between: int = 3
    """Largest gap in days between two consecutive sessions of one material."""
    image_px: int = 64
    """Side of the square depth image of a candidate region, pixels."""
    region_mm: float = 64.0
    """Side of the square tray region one image covers, mm (`mm_per_px` = region / image_px)."""
    tray_mm: tuple[float, float] = (192.0, 256.0)
    """Tray size (y, x), mm."""
    camera_height_mm: float = 400.0
    """Distance from the camera to the tray floor, mm."""
    depth_noise_mm: float = 0.5
    """Camera depth noise std at 400 mm; it grows with the square of the distance."""
    depth_quantum_mm: float = 1.0
    """Depth quantisation step (1 mm = 16UC1); 0 keeps floats."""
    invalid_fraction: float = 0.004
    """Probability that a pixel reads invalid (NaN) at random."""
    invalid_slope: float = 3.0
    """Surface slope (mm/mm) above which a pixel may be shadowed ..."""
    invalid_slope_prob: float = 0.1
    """... with this probability (occlusion at steep edges)."""
    layer_mm: tuple[float, float] = (55.0, 75.0)
    """Range of the session's mean food layer thickness, mm."""
    relief_std_mm: float = 12.0
    """Std of the smooth piles-and-valleys relief, mm."""
    relief_corr_mm: float = 8.0
    """Correlation length (Gaussian filter sigma) of the relief, mm."""
    surface_ref_mm: float = 3.0
    """Half-side of the central patch whose mean height is the gripper's surface reference."""
    slump: float = 0.5
    """Fraction by which the bulk around a fresh hole relaxes toward its local mean."""
    refill_level: float = 0.75
    """A feeder refills the tray (within the robot's cycle) when its mean level falls below
    this fraction of the initial level."""
    depth_min_mm: float = 10.0
    """Smallest insertion depth of the exploration policy and the closed loop, mm."""
    depth_max_mm: float = 50.0
    """Largest insertion depth, mm."""
    noise_floor_g: float = 0.15
    """Weight noise std floor, g: std = floor + rel * expected."""
    noise_rel: float = 0.05
    """Weight noise std per gram of expected weight."""
    cycle_s: float = 15.0
    """Shortest time between two grasps (robot cycle), s."""
    gap_mean_s: float = 15.0
    """Mean of the exponential extra time between grasps, s."""
    pause_prob: float = 0.05
    """Probability that an operator pause follows a grasp ..."""
    pause_s: tuple[float, float] = (120.0, 600.0)
    """... lasting uniformly this long, s."""
    start_jitter: tuple[float, float, float] = (0.02, 0.02, 0.5)
    """Std of a session's start latent around its condition."""
    rate_jitter: float = 0.3
    """Relative std of a session's drift rates around its condition's."""
    wiggle_tau_s: float = 600.0
    """Correlation time of the Ornstein-Uhlenbeck wiggle on the drift velocity, s."""
    wiggle_rel: float = 0.8
    """Stationary std of the velocity wiggle relative to the mean rate magnitude ..."""
    wiggle_floor_per_h: tuple[float, float, float] = (0.01, 0.01, 0.1)
    """... plus this floor, per hour."""
    target_weight_g: float = 6.0
    """Recommended closed-loop target weight, g (reachable in most environments)."""
    tolerance_g: float = 0.75
    """Recommended closed-loop tolerance, g."""
    grippers: tuple[GripperSpec, ...] = field(default=GRIPPERS)
    """Gripper of each factory, f1 first."""
    physics_variant: str = 'base'
    """Grasp physics (`PHYSICS_VARIANTS`, formulas in `physics`): ``base``; ``round_jaws``
    (elliptical footprint), ``compaction`` (sub-linear captured volume) or ``surface_max``
    (depth from the patch's highest point): cells the calibration does not describe exactly."""

    def __post_init__(self) -> None:
        if self.physics_variant not in PHYSICS_VARIANTS:
            raise SimConfigError(
                f'unknown physics variant {self.physics_variant!r}; known: {PHYSICS_VARIANTS}'
            )
        if not 1 <= self.n_factories <= len(self.grippers):
            raise SimConfigError(
                f'n_factories must be 1..{len(self.grippers)}, got {self.n_factories}'
            )
        unknown = [m for m in self.materials if m not in MATERIALS]
        if unknown or not self.materials:
            raise SimConfigError(
                f'unknown materials {unknown or "(none given)"}; known: {sorted(MATERIALS)}'
            )
        if self.sessions_per_material < 1 or self.grasps_per_session < 1:
            raise SimConfigError('sessions_per_material and grasps_per_session must be >= 1')
        if not 0.0 <= self.depth_min_mm < self.depth_max_mm:
            raise SimConfigError(
                f'need 0 <= depth_min_mm < depth_max_mm, got '
                f'{self.depth_min_mm}..{self.depth_max_mm}'
            )
        if self.image_px < 8 or self.region_mm <= 0:
            raise SimConfigError(
                f'image_px must be >= 8 and region_mm > 0, got {self.image_px}, {self.region_mm}'
            )
        region_mm = self.region_mm
        if min(self.tray_mm) < region_mm:
            raise SimConfigError(f'tray {self.tray_mm} mm is smaller than a {region_mm} mm image')
        longest = max(max(g.length_mm, g.width_mm) for g in self.grippers[: self.n_factories])
        if longest > region_mm:
            raise SimConfigError(f'a {longest} mm gripper does not fit a {region_mm} mm image')

    @property
    def mm_per_px(self) -> float:
        """Ground sampling distance on the tray (orthographic camera), mm per pixel."""
        return self.region_mm / self.image_px

    @property
    def factories(self) -> tuple[str, ...]:
        """Factory names ``f1``..``fn``."""
        return tuple(f'f{i + 1}' for i in range(self.n_factories))

    def gripper(self, factory: str) -> GripperSpec:
        """The gripper of a factory by name (``f1``...)."""
        if factory not in self.factories:
            raise SimConfigError(f'unknown factory {factory!r}; known: {self.factories}')
        return self.grippers[self.factories.index(factory)]

    def calibration(self, factory: str) -> CellCalibration:
        """The cell calibration of a factory: its camera scale, floor, gripper footprint."""
        g = self.gripper(factory)
        return CellCalibration(
            mm_per_px=self.mm_per_px,
            floor_mm=self.camera_height_mm,
            footprint_length_mm=g.length_mm,
            footprint_width_mm=g.width_mm,
            footprint_angle_deg=0.0,
            surface_patch_mm=2.0 * self.surface_ref_mm,
            surface_ref='mean',
        )

    def material(self, name: str) -> MaterialSpec:
        """The spec of a material by name."""
        if name not in MATERIALS:
            raise SimConfigError(f'unknown material {name!r}; known: {sorted(MATERIALS)}')
        return MATERIALS[name]
