"""The MuJoCo model of one cell: the patch, its pieces and the factory's clamshell gripper.

MJCF text from a `WorldConfig`, a material, a factory and the pieces' sizes (SI units inside:
metres, kilograms). Bodies: the floor (geom group 0) and four walls (group 3, invisible to the
camera's rays), one free body per piece (group 0), the gripper: a carriage on a vertical slide
with two finger bodies on horizontal slides, each a plate and a bottom lip (group 2, hidden
from the rays). Position actuators drive the slides; the fingers' are force-limited to
``close_force_n``. Collisions: pieces with everything, fingers with pieces, floor and walls,
never with each other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trendid_ros.core.session import FloatArray
from trendid_ros.core.world.config import (
    ConditionConfig,
    GripperConfig,
    MaterialConfig,
    WorldConfig,
)

MM = 1e-3
"""Metres per mm."""
PIECE_GROUP = 0
"""Geom group of the floor and the pieces: what the camera's rays see."""
GRIPPER_GROUP = 2
"""Geom group of the fingers (hidden from the rays)."""
WALL_GROUP = 3
"""Geom group of the patch walls (hidden from the rays)."""
CARRIAGE_KP = 3000.0
"""Stiffness of the vertical axis' position servo, N/m (a SCARA's z axis is stiff)."""
FINGER_KP = 400.0
"""Stiffness of each finger's position servo, N/m (the force limit decides the grip)."""


@dataclass(frozen=True)
class Pieces:
    """The sizes of a cell's pieces (drawn once per session from the material's ranges)."""

    size_m: FloatArray
    """(n, 3) MuJoCo geom size of each piece, m (capsule: radius, half-length, unused)."""

    def __len__(self) -> int:
        return int(self.size_m.shape[0])

    def bounding_radius_m(self) -> FloatArray:
        """(n,) radius of each piece's bounding sphere, m."""
        s = self.size_m
        return np.where(s[:, 2] > 0, np.linalg.norm(s, axis=1), s[:, 0] + s[:, 1])


def draw_pieces(
    world: WorldConfig,
    material: MaterialConfig,
    condition: ConditionConfig,
    rng: np.random.Generator,
) -> Pieces:
    """Piece sizes filling the patch to ``layer_mm`` at the packing the pour reaches.

    That is the material's ``pour_packing`` (measured by ``trendid world-check``), else its
    stated ``packing``.
    """
    k = condition.size_scale
    px, py = world.patch.size_mm
    packing = material.pour_packing or material.packing
    n = round(world.patch.layer_mm * px * py * packing / material.mean_piece_mm3(k))
    r = rng.uniform(*material.radius_mm, size=n) * k
    ln = rng.uniform(*material.length_mm, size=n) * k
    t = rng.uniform(*material.thickness_mm, size=n) * k
    if material.shape == 'capsule':
        size = np.stack([r, ln / 2.0, np.zeros(n)], axis=1)
    else:
        size = np.stack([ln / 2.0, r, t / 2.0], axis=1)
    return Pieces(size * MM)


def _v(*xs: float) -> str:
    return ' '.join(f'{x:.6g}' for x in xs)


def gripper_xml(g: GripperConfig) -> str:
    """The clamshell's bodies, joints and geoms (origin: the lips' bottom at the centre)."""
    th, w, h = g.thickness_mm * MM, g.width_mm * MM / 2.0, g.finger_height_mm * MM / 2.0
    lip = g.lip_length_mm * MM
    gap, stroke = g.gap_mm * MM, g.stroke_mm * MM
    fingers = []
    for side, name in ((-1.0, 'left'), (1.0, 'right')):
        rng = _v(-stroke, 0.0) if side < 0 else _v(0.0, stroke)
        fingers.append(
            f'<body name="finger_{name}" pos="{_v(side * (gap / 2 + th / 2), 0, 0)}" '
            f'gravcomp="1"><joint name="finger_{name}" type="slide" axis="1 0 0" '
            f'range="{rng}" damping="2"/>'
            f'<geom class="finger" pos="{_v(0, 0, h)}" size="{_v(th / 2, w, h)}"/>'
            f'<geom class="finger" pos="{_v(-side * (lip / 2 + th / 2), 0, th / 2)}" '
            f'size="{_v(lip / 2 + th / 2, w, th / 2)}"/></body>'
        )
    return (
        '<body name="gripper" pos="0 0 0" gravcomp="1">'
        '<joint name="carriage" type="slide" axis="0 0 1" damping="5"/>'
        '<joint name="carriage_x" type="slide" axis="1 0 0" damping="5"/>'
        '<joint name="carriage_y" type="slide" axis="0 1 0" damping="5"/>'
        f'<geom type="box" pos="{_v(0, 0, 2 * h + th)}" '
        f'size="{_v(gap / 2 + stroke + th, w, th)}" contype="0" conaffinity="0" '
        f'group="{GRIPPER_GROUP}" mass="0.05"/>' + ''.join(fingers) + '</body>'
    )


def model_xml(
    world: WorldConfig, material: MaterialConfig, gripper: GripperConfig, pieces: Pieces
) -> str:
    """The whole cell as MJCF text (module docstring); the cell pours the pieces."""
    s = world.solver
    px, py = (v * MM / 2.0 for v in world.patch.size_mm)
    wall = world.patch.wall_mm * MM / 2.0
    t = 0.02  # thick: a falling piece moves up to ~9 mm a step and must not tunnel
    walls = ''.join(
        f'<geom type="box" pos="{_v(*pos, wall)}" size="{_v(*size, wall)}" group="{WALL_GROUP}"/>'
        for pos, size in (
            ((px + t, 0.0), (t, py + 2 * t)),
            ((-px - t, 0.0), (t, py + 2 * t)),
            ((0.0, py + t), (px + 2 * t, t)),
            ((0.0, -py - t), (px + 2 * t, t)),
        )
    )
    shape = material.shape
    bodies = []
    for i, size in enumerate(pieces.size_m):
        sz = _v(*size[:2]) if shape == 'capsule' else _v(*size)
        bodies.append(
            f'<body name="piece{i}"><freejoint/><geom class="piece" type="{shape}" '
            f'size="{sz}"/></body>'
        )
    f = gripper.close_force_n
    kp = CARRIAGE_KP
    return f"""<mujoco model="trendid_world">
<compiler angle="radian" autolimits="true"/>
<option timestep="{s.timestep_s}" solver="{s.solver}" jacobian="{s.jacobian}"
 integrator="{s.integrator}" iterations="{s.iterations}" cone="{s.cone}"/>
<default>
 <geom solref="{_v(*s.contact_solref)}" solimp="{_v(*s.contact_solimp)}"/>
 <default class="piece"><geom density="{material.density_kg_m3}" condim="3"
  friction="{_v(material.friction, 0.005, 0.0001)}" contype="1" conaffinity="1"
  group="{PIECE_GROUP}"/></default>
 <default class="finger"><geom type="box" contype="2" conaffinity="1" group="{GRIPPER_GROUP}"
  friction="{_v(gripper.friction, 0.005, 0.0001)}" density="2000" condim="3"/></default>
</default>
<worldbody>
 <geom name="floor" type="plane" size="0.2 0.2 0.01" contype="1" conaffinity="1"
  group="{PIECE_GROUP}"/>
 {walls}
 {''.join(bodies)}
 {gripper_xml(gripper)}
</worldbody>
<actuator>
 <position name="carriage" joint="carriage" kp="{kp}" dampratio="1" forcerange="-60 60"/>
 <position name="carriage_x" joint="carriage_x" kp="{kp}" dampratio="1" forcerange="-60 60"/>
 <position name="carriage_y" joint="carriage_y" kp="{kp}" dampratio="1" forcerange="-60 60"/>
 <position name="finger_left" joint="finger_left" kp="{FINGER_KP}" dampratio="1"
  forcerange="{_v(-f, f)}"/>
 <position name="finger_right" joint="finger_right" kp="{FINGER_KP}" dampratio="1"
  forcerange="{_v(-f, f)}"/>
</actuator>
</mujoco>
"""
