"""Rigid transforms: camera extrinsics (roll-pitch-yaw + translation) and body poses.

All transforms are 4x4 homogeneous matrices ``T_a_b`` mapping points in frame ``b`` into frame ``a``
("a-from-b"). Rotations go through :class:`scipy.spatial.transform.Rotation`; Euler angles are
**extrinsic** x-y-z (scipy's lowercase ``"xyz"``): roll about the parent's x, then pitch about the parent's
y, then yaw about the parent's z, i.e. ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

#: Euler sequence of :class:`Extrinsics` (scipy notation; lowercase = extrinsic axes).
EULER_SEQ = "xyz"


def _vec3(value, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr}")
    return arr


@dataclasses.dataclass(frozen=True)
class Extrinsics:
    """Camera pose in the body frame: ``rpy`` (rad, extrinsic xyz) and ``translation`` (m), shape (3,) each.

    ``matrix()`` is the body-from-camera transform, the camera frame being the optical frame of
    :mod:`perception.camera` (x right, y down, z forward).
    """

    rpy: tuple[float, float, float]
    translation: tuple[float, float, float]

    def __post_init__(self):
        object.__setattr__(self, "rpy", tuple(float(v) for v in _vec3(self.rpy, "Extrinsics.rpy")))
        object.__setattr__(
            self, "translation", tuple(float(v) for v in _vec3(self.translation, "Extrinsics.translation"))
        )

    @classmethod
    def from_matrix(cls, body_from_camera: np.ndarray) -> Extrinsics:
        """Inverse of :meth:`matrix` (a 4x4 rigid transform)."""
        T = as_transform(body_from_camera)
        return cls(tuple(Rotation.from_matrix(T[:3, :3]).as_euler(EULER_SEQ)), tuple(T[:3, 3]))

    @classmethod
    def forward_looking(cls, pitch_down: float, translation=(0.0, 0.0, 0.0)) -> Extrinsics:
        """Camera looking along the body's +x, tilted ``pitch_down`` (rad) towards the ground, image x along
        the body's -y (body frame: x forward, y left, z up)."""
        optical_in_body = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
        R = Rotation.from_euler("y", pitch_down).as_matrix() @ optical_in_body
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = _vec3(translation, "translation")
        return cls.from_matrix(T)

    @property
    def rotation(self) -> Rotation:
        return Rotation.from_euler(EULER_SEQ, self.rpy)

    def matrix(self) -> np.ndarray:
        """4x4 body-from-camera transform."""
        T = np.eye(4)
        T[:3, :3] = self.rotation.as_matrix()
        T[:3, 3] = self.translation
        return T

    def perturbed(self, d_rpy=(0.0, 0.0, 0.0), d_translation=(0.0, 0.0, 0.0)) -> Extrinsics:
        """Extrinsics with ``d_rpy`` (rad) added to the angles and ``d_translation`` (m) to the offset."""
        return Extrinsics(tuple(np.add(self.rpy, d_rpy)), tuple(np.add(self.translation, d_translation)))


def as_transform(pose) -> np.ndarray:
    """A 4x4 transform from a 4x4 array, or ``(position (3,), rotation)`` with the rotation a scipy
    ``Rotation``, a 3x3 matrix or a quaternion ``(x, y, z, w)`` (scipy and PyBullet order)."""
    if isinstance(pose, tuple | list) and len(pose) == 2:
        position = _vec3(pose[0], "pose position")
        rot = pose[1]
        if not isinstance(rot, Rotation):
            rot = np.asarray(rot, dtype=float)
            if rot.shape == (4,):
                if not np.all(np.isfinite(rot)) or np.linalg.norm(rot) < 1e-9:
                    raise ValueError(f"pose quaternion must be finite and non-zero, got {rot}")
                rot = Rotation.from_quat(rot)
            elif rot.shape == (3, 3):
                rot = Rotation.from_matrix(rot)
            else:
                raise ValueError(f"pose rotation must be a Rotation, (4,) quaternion xyzw or 3x3, "
                                 f"got shape {rot.shape}")
        T = np.eye(4)
        T[:3, :3] = rot.as_matrix()
        T[:3, 3] = position
        return T
    T = np.asarray(pose, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"pose must be a 4x4 transform or (position, rotation), got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError("pose must be finite")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or not np.allclose(T[3], [0, 0, 0, 1]):
        raise ValueError("pose is not a rigid transform (rotation not orthonormal or last row not 0 0 0 1)")
    return T


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply 4x4 ``T`` (or a stack (S, 4, 4)) to (N, 3) points: (N, 3), or (S, N, 3) for a stack."""
    T = np.asarray(T, dtype=float)
    points = np.asarray(points, dtype=float)
    return points @ np.swapaxes(T[..., :3, :3], -1, -2) + T[..., None, :3, 3]
