"""The MuJoCo granular cell (ROS-free): a world file, a cell, sessions, checks.

A second world beside the closed-form simulator (`core/sim/`), in which the grasped weight is
whatever the contact dynamics leave in the jaws. See `config` (the world file), `model` (the
MJCF), `cell` (`WorldCell`, the same cycle as `SimCell`), `dataset` (sessions in parallel,
cached) and `check` (the noise floor and the world's own checks); docs/WORLD.md.
"""

from trendid_ros.core.world.cell import GraspOutcome, WorldCell, WorldCellError
from trendid_ros.core.world.config import (
    WORLD_LATENT_NAMES,
    CameraConfig,
    ConditionConfig,
    DriftConfig,
    GripperConfig,
    MaterialConfig,
    PatchConfig,
    ScaleConfig,
    SessionConfig,
    SolverConfig,
    WorldConfig,
    WorldFileError,
    load_world,
    parse_world,
)
from trendid_ros.core.world.dataset import (
    WorldSessionPlan,
    generate_world_dataset,
    iter_world_sessions,
    run_world_session,
    world_session_plans,
)

__all__ = [
    'WORLD_LATENT_NAMES',
    'CameraConfig',
    'ConditionConfig',
    'DriftConfig',
    'GraspOutcome',
    'GripperConfig',
    'MaterialConfig',
    'PatchConfig',
    'ScaleConfig',
    'SessionConfig',
    'SolverConfig',
    'WorldCell',
    'WorldCellError',
    'WorldConfig',
    'WorldFileError',
    'WorldSessionPlan',
    'generate_world_dataset',
    'iter_world_sessions',
    'load_world',
    'parse_world',
    'run_world_session',
    'world_session_plans',
]
