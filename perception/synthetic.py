"""Analytic depth images of box terrains (exact ray casting in numpy), for tests, benchmarks and examples.

A terrain is a tuple of axis-aligned solid boxes; :func:`terrain_height` is its exact height function, so a
height map built from :func:`render_depth` can be checked against it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

from perception.camera import PinholeCamera

_BIG = 50.0


@dataclasses.dataclass(frozen=True)
class Box:
    """Axis-aligned solid box with world corners ``lo`` (3,) and ``hi`` (3,) (m)."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    def __post_init__(self):
        if len(self.lo) != 3 or len(self.hi) != 3 or not np.all(np.less(self.lo, self.hi)):
            raise ValueError(f"Box needs lo < hi componentwise, got lo={self.lo}, hi={self.hi}")

    @property
    def center(self) -> np.ndarray:
        return 0.5 * (np.asarray(self.lo) + np.asarray(self.hi))

    @property
    def half_extents(self) -> np.ndarray:
        return 0.5 * (np.asarray(self.hi) - np.asarray(self.lo))


def flat(height: float = 0.0) -> tuple[Box, ...]:
    """Infinite (100 m) flat ground with its top at ``height``."""
    return (Box((-_BIG, -_BIG, height - 1.0), (_BIG, _BIG, height)),)


def step(x_edge: float, rise: float, ground: float = 0.0) -> tuple[Box, ...]:
    """Ground at ``ground`` for x < ``x_edge``, at ``ground + rise`` beyond (rise > 0)."""
    return flat(ground) + (Box((x_edge, -_BIG, ground - 1.0), (_BIG, _BIG, ground + rise)),)


def pothole(center_xy: tuple[float, float], size: float, depth: float, ground: float = 0.0
            ) -> tuple[Box, ...]:
    """Ground at ``ground`` with a square hole of side ``size`` centred at ``center_xy``, its floor ``depth``
    below."""
    cx, cy = center_xy
    h = size / 2
    floor = (Box((-_BIG, -_BIG, ground - depth - 1.0), (_BIG, _BIG, ground - depth)),)
    rim = (
        Box((-_BIG, -_BIG, ground - depth - 1.0), (cx - h, _BIG, ground)),
        Box((cx + h, -_BIG, ground - depth - 1.0), (_BIG, _BIG, ground)),
        Box((cx - h, -_BIG, ground - depth - 1.0), (cx + h, cy - h, ground)),
        Box((cx - h, cy + h, ground - depth - 1.0), (cx + h, _BIG, ground)),
    )
    return floor + rim


def terrain_height(boxes: tuple[Box, ...], xy: np.ndarray) -> np.ndarray:
    """(N,) exact top height of the terrain at (N, 2) world points (-inf where no box)."""
    xy = np.atleast_2d(np.asarray(xy, dtype=float))
    out = np.full(len(xy), -np.inf)
    for b in boxes:
        inside = (xy[:, 0] >= b.lo[0]) & (xy[:, 0] < b.hi[0]) & (xy[:, 1] >= b.lo[1]) & (xy[:, 1] < b.hi[1])
        out[inside] = np.maximum(out[inside], b.hi[2])
    return out


def render_depth(camera: PinholeCamera, world_from_camera: np.ndarray, boxes: tuple[Box, ...]) -> np.ndarray:
    """(H, W) metric depth (along the optical axis) of the boxes seen by the camera (slab ray casting);
    ``camera.far`` where nothing is hit within [near, far]."""
    T = np.asarray(world_from_camera, dtype=float)
    rays = camera.rays().reshape(-1, 3) @ T[:3, :3].T  # world directions with camera z = 1
    origin = T[:3, 3]
    best = np.full(len(rays), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / rays
        for b in boxes:
            t1 = (np.asarray(b.lo) - origin) * inv
            t2 = (np.asarray(b.hi) - origin) * inv
            t_enter = np.nanmax(np.minimum(t1, t2), axis=1)
            t_exit = np.nanmin(np.maximum(t1, t2), axis=1)
            hit = (t_enter <= t_exit) & (t_enter > 0)
            best = np.where(hit & (t_enter < best), t_enter, best)
    depth = np.where((best >= camera.near) & (best <= camera.far), best, camera.far)
    return depth.reshape(camera.shape)


def look_at_pose(position, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """4x4 world-from-camera pose (optical frame: z towards ``target``, x right, y down)."""
    position = np.asarray(position, dtype=float)
    z = np.asarray(target, dtype=float) - position
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=float))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = position
    return T


def body_pose(position=(0.0, 0.0, 1.0), rpy=(0.0, 0.0, 0.0)) -> np.ndarray:
    """4x4 world-from-body pose from a position and extrinsic-xyz roll-pitch-yaw (rad)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()
    T[:3, 3] = position
    return T
