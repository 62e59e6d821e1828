"""Perception on arrays (no simulator import): pinhole depth camera, extrinsics, height map, steppability,
foothold planner (Kim et al. 2020) and the extrinsic-calibration noise analysis.

Camera axes are the optical convention (x right, y down, z forward); see :mod:`perception.camera`.
"""

from perception.camera import OPTICAL_FROM_GL, PinholeCamera, opengl_view_matrix
from perception.heightmap import (
    HeightMap,
    HeightMapConfig,
    SteppabilityConfig,
    build_height_map,
    steppable_mask,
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
    "transform_points",
]
