"""Pinhole depth camera: intrinsics, OpenGL depth buffer -> metric depth, deprojection.

Axis convention (the contract with every image source, the simulator included)
------------------------------------------------------------------------------
The camera frame is the **optical** frame used by OpenCV and ROS ``*_optical_frame``:

* ``x`` points right in the image (increasing column ``u``),
* ``y`` points down in the image (increasing row ``v``),
* ``z`` points forward along the optical axis (depth is the ``z`` coordinate, not the ray length).

Images are row-major arrays ``depth[v, u]`` of shape ``(height, width)``, row 0 at the top, as PyBullet's
``getCameraImage`` returns them. Pixel centres sit at integer coordinates (OpenCV's convention), so a
pixel ``(u, v)`` with metric depth ``d`` is the point ``((u - cx) d / fx, (v - cy) d / fy, d)``.

A camera *pose* is always a 4x4 homogeneous transform ``T_parent_camera`` (parent-from-camera: it maps
camera-frame points into the parent frame) whose camera axes are these optical axes. The simulator's
``depth_image()`` returns the world-from-camera pose in this convention; OpenGL's camera looks along its
``-z`` with ``y`` up, which is the optical frame rotated by pi about ``x`` (:data:`OPTICAL_FROM_GL`).
:meth:`PinholeCamera.opengl_projection_matrix` and :func:`opengl_view_matrix` give the matrices to pass to
``pybullet.getCameraImage`` so that its depth buffer matches this camera exactly (no PyBullet import here).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

#: Rotation (4x4) from the OpenGL camera frame (x right, y up, z backward) to the optical frame.
OPTICAL_FROM_GL = np.diag([1.0, -1.0, -1.0, 1.0])

#: Where PyBullet's TinyRenderer samples pixel (u, v), in screen pixels from the top-left corner.
TINY_RENDERER_SAMPLE_OFFSET = (0.0, 1.0)


@dataclasses.dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics of a pinhole depth camera (pixels) and its clipping range (m).

    ``fx, fy`` focal lengths in pixels, ``cx, cy`` principal point in pixels (pixel centres at integers),
    ``near < far`` the clipping planes of the depth buffer in metres.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    near: float = 0.05
    far: float = 5.0

    def __post_init__(self):
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"PinholeCamera.{name} must be a positive integer, got {value!r}")
        for name in ("fx", "fy", "cx", "cy", "near", "far"):
            value = getattr(self, name)
            if not np.isfinite(value):
                raise ValueError(f"PinholeCamera.{name} must be finite, got {value!r}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if not 0 < self.near < self.far:
            raise ValueError(f"need 0 < near < far, got near={self.near}, far={self.far}")

    @classmethod
    def from_fov(cls, width: int, height: int, fov_y_deg: float, near: float = 0.05,
                 far: float = 5.0) -> PinholeCamera:
        """Square pixels, centred principal point, vertical field of view ``fov_y_deg`` (degrees).

        Matches ``pybullet.computeProjectionMatrixFOV(fov_y_deg, width / height, near, far)``.
        """
        if not 0 < fov_y_deg < 180:
            raise ValueError(f"fov_y_deg must be in (0, 180), got {fov_y_deg}")
        f = 0.5 * height / math.tan(math.radians(fov_y_deg) / 2)
        return cls(int(width), int(height), f, f, (width - 1) / 2, (height - 1) / 2, near, far)

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape ``(height, width)``."""
        return (self.height, self.width)

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def depth_from_buffer(self, buf: np.ndarray) -> np.ndarray:
        """Metric depth (m, along the optical axis) from an OpenGL/PyBullet depth buffer in [0, 1].

        ``depth = far * near / (far - (far - near) * buf)``; ``buf = 1`` (nothing hit) gives ``far``.
        """
        buf = np.asarray(buf, dtype=float)
        return self.far * self.near / (self.far - (self.far - self.near) * buf)

    def buffer_from_depth(self, depth: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`depth_from_buffer` (for tests and synthetic images)."""
        depth = np.asarray(depth, dtype=float)
        return (self.far - self.far * self.near / depth) / (self.far - self.near)

    def rays(self) -> np.ndarray:
        """(H, W, 3) camera-frame direction of every pixel, scaled so that its ``z`` is 1."""
        return self._rays

    @functools.cached_property
    def _rays(self) -> np.ndarray:
        u = np.arange(self.width, dtype=float)
        v = np.arange(self.height, dtype=float)
        uu, vv = np.meshgrid(u, v)  # (H, W), uu varies along columns
        rays = np.stack([(uu - self.cx) / self.fx, (vv - self.cy) / self.fy, np.ones_like(uu)], axis=-1)
        rays.setflags(write=False)
        return rays

    def deproject(self, depth: np.ndarray) -> np.ndarray:
        """(H*W, 3) camera-frame points (optical convention, row-major pixel order) of a (H, W) depth image.

        Non-finite depths give non-finite points; filter them with ``np.isfinite(points).all(axis=1)``.
        """
        depth = np.asarray(depth, dtype=float)
        if depth.shape != self.shape:
            raise ValueError(f"depth image has shape {depth.shape}, the camera expects {self.shape}")
        return (self.rays() * depth[..., None]).reshape(-1, 3)

    def project(self, points: np.ndarray) -> np.ndarray:
        """(N, 2) pixel coordinates ``(u, v)`` of (N, 3) camera-frame points (z > 0)."""
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        z = points[:, 2]
        return np.stack([self.fx * points[:, 0] / z + self.cx, self.fy * points[:, 1] / z + self.cy], axis=1)

    def opengl_projection_matrix(self, sample_offset: tuple[float, float] = TINY_RENDERER_SAMPLE_OFFSET
                                 ) -> list[float]:
        """16 floats (column-major, as PyBullet wants) of the OpenGL projection matching these intrinsics.

        ``sample_offset = (a, b)``: where the rasterizer samples pixel ``(u, v)``, in screen pixels from the
        image's top-left corner: ``(u + a, v + b)``. An ideal OpenGL rasterizer samples pixel centres,
        ``(0.5, 0.5)``; PyBullet's TinyRenderer (``p.DIRECT``) samples ``(u, v + 1)``, measured by rendering a
        plane (``tests/test_perception.py`` checks the depth to 1e-4 m). With the default the rendered
        depth is exactly this camera's; ``computeProjectionMatrixFOV`` would be off by half a pixel.
        """
        a, b = sample_offset
        w, h, n, f = self.width, self.height, self.near, self.far
        P = np.zeros((4, 4))
        P[0, 0] = 2 * self.fx / w
        P[0, 2] = 1 - 2 * (self.cx + a) / w
        P[1, 1] = 2 * self.fy / h
        P[1, 2] = 2 * (self.cy + b) / h - 1
        P[2, 2] = -(f + n) / (f - n)
        P[2, 3] = -2 * f * n / (f - n)
        P[3, 2] = -1.0
        return [float(v) for v in P.flatten(order="F")]


def opengl_view_matrix(world_from_camera: np.ndarray) -> list[float]:
    """16 floats (column-major) of the OpenGL view matrix for an optical-frame camera pose (4x4)."""
    T = np.asarray(world_from_camera, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"camera pose must be a 4x4 transform, got shape {T.shape}")
    gl_from_world = np.linalg.inv(T @ OPTICAL_FROM_GL)
    return [float(v) for v in gl_from_world.flatten(order="F")]
