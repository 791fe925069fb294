"""The seeded synthetic SCARA food-grasping cell (ROS-free): tray, camera, latent drift, physics.

See the module docstrings for the formulas: `tray` (heightmap and texture), `camera` (depth
image), `latent` (drift), `physics` (grasped weight), `cell` (`SimCell`), `dataset`
(`generate_dataset`).
"""

from trendid_ros.core.sim.cell import SimCell, SimCellError
from trendid_ros.core.sim.config import (
    GRIPPERS,
    LATENT_NAMES,
    MATERIALS,
    PHYSICS_VARIANTS,
    Condition,
    GripperSpec,
    MaterialSpec,
    SimConfig,
    SimConfigError,
)
from trendid_ros.core.sim.dataset import (
    SessionPlan,
    cell_from_facts,
    generate_dataset,
    run_session,
    session_cell,
    session_plans,
)
from trendid_ros.core.sim.physics import noise_std_g

__all__ = [
    'GRIPPERS',
    'LATENT_NAMES',
    'MATERIALS',
    'PHYSICS_VARIANTS',
    'Condition',
    'GripperSpec',
    'MaterialSpec',
    'SessionPlan',
    'SimCell',
    'SimCellError',
    'SimConfig',
    'SimConfigError',
    'cell_from_facts',
    'generate_dataset',
    'noise_std_g',
    'run_session',
    'session_cell',
    'session_plans',
]
