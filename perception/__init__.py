"""Perception on arrays (no simulator import): pinhole depth camera, extrinsics, height map, steppability,
foothold planner (Kim et al. 2020) and the extrinsic-calibration noise analysis.

Camera axes are the optical convention (x right, y down, z forward); see :mod:`perception.camera`.

Typical use with the simulator and the MPC::

    planner = FootholdPlanner()                      # defaults: 2 cm cells, 1.6 x 1.2 m map
    planner.assume_flat(pelvis_xy, foot_z, 0.4)      # the ground under the robot, which the camera cannot see
    frame = sim.depth_image()                        # metric depth + camera + extrinsics + pelvis pose
    planner.update(frame.depth, frame.camera, frame.extrinsics, frame.world_from_pelvis,
                   stance_foot_height=stance_foot_z)
    foothold = planner.query(nominal_xy)             # .xyz, .moved, .ok, .status
    mpc.solve(x0, ..., ground_height=functools.partial(planner.height, default=stance_foot_z))
"""

from perception.camera import OPTICAL_FROM_GL, PinholeCamera, opengl_view_matrix
from perception.heightmap import (
    HeightMap,
    HeightMapConfig,
    SteppabilityConfig,
    build_height_map,
    steppable_mask,
    terrain_hazard,
)
from perception.planner import Foothold, FootholdPlanner, FootholdPlannerConfig, NoFootholdError, PlannerMap
from perception.transforms import Extrinsics, as_transform, transform_points

__all__ = [
    "OPTICAL_FROM_GL",
    "Extrinsics",
    "Foothold",
    "FootholdPlanner",
    "FootholdPlannerConfig",
    "HeightMap",
    "HeightMapConfig",
    "NoFootholdError",
    "PinholeCamera",
    "PlannerMap",
    "SteppabilityConfig",
    "as_transform",
    "build_height_map",
    "opengl_view_matrix",
    "steppable_mask",
    "terrain_hazard",
    "transform_points",
]
