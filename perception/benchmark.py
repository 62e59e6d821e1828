"""Timing of :meth:`FootholdPlanner.update` on an analytic step-and-pothole scene (reports numbers only)."""

from __future__ import annotations

import time

import numpy as np

from perception.camera import PinholeCamera
from perception.planner import FootholdPlanner, FootholdPlannerConfig
from perception.synthetic import Box, body_pose, pothole, render_depth
from perception.transforms import Extrinsics

#: The pelvis camera used by the benchmark and the calibration experiment: 1 m high, pitched 50 deg down.
DEFAULT_EXTRINSICS = Extrinsics.forward_looking(np.deg2rad(50.0), (0.1, 0.0, 0.0))


def demo_scene() -> tuple[Box, ...]:
    """Flat ground with a 16 cm wide, 10 cm deep pothole at (0.5, 0.15) and a 5 cm step up at x = 0.8 m."""
    return pothole((0.5, 0.15), 0.16, 0.10) + (Box((0.8, -2.0, -1.0), (3.0, 2.0, 0.05)),)


def update_time(width: int = 64, height: int = 48, repeats: int = 50,
                config: FootholdPlannerConfig | None = None,
                fov_y_deg: float = 60.0) -> dict[str, float]:
    """Median / min / max wall time (ms) of ``update`` on a ``width`` x ``height`` analytic depth image."""
    camera = PinholeCamera.from_fov(width, height, fov_y_deg, 0.05, 5.0)
    pose = body_pose((0.0, 0.0, 1.0))
    world_from_camera = pose @ DEFAULT_EXTRINSICS.matrix()
    depth = render_depth(camera, world_from_camera, demo_scene())
    planner = FootholdPlanner(config)
    planner.update(depth, camera, DEFAULT_EXTRINSICS, pose)  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        planner.update(depth, camera, DEFAULT_EXTRINSICS, pose, stance_foot_height=0.0)
        times.append(time.perf_counter() - t0)
    ms = 1e3 * np.asarray(times)
    return {"width": width, "height": height, "median_ms": float(np.median(ms)), "min_ms": float(ms.min()),
            "max_ms": float(ms.max()), "repeats": repeats}


if __name__ == "__main__":
    for w, h in ((64, 48), (128, 96)):
        print(update_time(w, h))
