"""Joint-order and frame mapping between a PyBullet multibody and a Pinocchio free-flyer model (one URDF).

Pinocchio (free flyer): ``q = [p (3), quat xyzw (4), joints]`` with ``p`` the root *link* frame origin in
the world, ``v = [v_local (3), ω_local (3), joints]``, the base twist expressed in the root link frame.
PyBullet: the base pose and velocity refer to the base's *inertial* (centre-of-mass, principal-axis)
frame, linear and angular velocity in world coordinates; joints are addressed by index. This module
converts both ways; revolute/prismatic joints map one-to-one by name (other joint types raise
ValueError: Cassie's ball joints are three revolutes). Joints PyBullet has but Pinocchio lacks (fixed)
are ignored.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pybullet as pb

__all__ = ["BulletPinocchioMap", "pose_matrix"]


def pose_matrix(pos, quat_xyzw) -> np.ndarray:
    """4x4 transform from a position and an xyzw quaternion."""
    T = np.eye(4)
    T[:3, :3] = _quat_to_matrix(quat_xyzw)
    T[:3, 3] = pos
    return T


def _cross(a, b) -> np.ndarray:
    """3-vector cross product (np.cross has ~50 µs of overhead)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _quat_to_matrix(q) -> np.ndarray:
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


@dataclasses.dataclass(frozen=True)
class _Joint:
    name: str
    bullet: int
    idx_q: int
    idx_v: int
    nq: int
    nv: int


class BulletPinocchioMap:
    """Read and write a PyBullet body's state in Pinocchio's ``(q, v)`` ordering.

    ``client`` is a ``pybullet_utils.bullet_client.BulletClient`` (or the ``pybullet`` module), ``body`` the
    multibody id, ``model`` a Pinocchio model whose first joint is a free flyer (``fixed_base`` PyBullet
    bodies are supported: their base is held by PyBullet, but ``q, v`` still carry the base pose/twist).
    """

    def __init__(self, client, body: int, model: pin.Model):
        self.p = client
        self.body = body
        self.model = model
        if model.joints[1].shortname() != "JointModelFreeFlyer":
            raise ValueError(f"model's first joint must be a free flyer, got {model.joints[1].shortname()}")
        self.link_index: dict[str, int] = {client.getBodyInfo(body)[0].decode(): -1}
        bullet_joints: dict[str, tuple[int, int]] = {}
        for i in range(client.getNumJoints(body)):
            info = client.getJointInfo(body, i)
            self.link_index[info[12].decode()] = i
            bullet_joints[info[1].decode()] = (i, info[2])
        scalar = []
        for j in range(2, model.njoints):
            name = model.names[j]
            jm = model.joints[j]
            if name not in bullet_joints:
                raise ValueError(f"Pinocchio joint {name!r} is not in the PyBullet body")
            bi, btype = bullet_joints[name]
            joint = _Joint(name, bi, jm.idx_q, jm.idx_v, jm.nq, jm.nv)
            if jm.nq == 1 and jm.nv == 1 and btype in (pb.JOINT_REVOLUTE, pb.JOINT_PRISMATIC):
                scalar.append(joint)
            else:
                raise ValueError(f"joint {name!r}: Pinocchio {jm.shortname()} vs PyBullet type {btype}: "
                                 "unsupported")
        self.scalar = tuple(scalar)
        self.scalar_bullet = [j.bullet for j in scalar]
        self.scalar_q = np.array([j.idx_q for j in scalar], dtype=int)
        self.scalar_v = np.array([j.idx_v for j in scalar], dtype=int)
        self.movable_bullet = sorted(bi for bi, t in bullet_joints.values() if t != pb.JOINT_FIXED)
        # base: link frame <-> inertial frame
        dyn = client.getDynamicsInfo(body, -1)
        self.base_link_from_com = pose_matrix(dyn[3], dyn[4])
        self.base_com_from_link = np.linalg.inv(self.base_link_from_com)

    # ------------------------------------------------------------------ names
    def bullet_index(self, joint_name: str) -> int:
        """PyBullet joint index of a Pinocchio joint name."""
        for j in self.scalar:
            if j.name == joint_name:
                return j.bullet
        raise KeyError(joint_name)

    def link_com_from_link(self, link: str) -> np.ndarray:
        """4x4 transform: URDF link frame expressed in the link's PyBullet inertial (COM) frame."""
        dyn = self.p.getDynamicsInfo(self.body, self.link_index[link])
        return np.linalg.inv(pose_matrix(dyn[3], dyn[4]))

    def point_in_com_frame(self, link: str, point) -> np.ndarray:
        """A point given in a URDF link frame, expressed in that link's COM frame (constraint pivots)."""
        T = self.link_com_from_link(link)
        return T[:3, :3] @ np.asarray(point, dtype=float) + T[:3, 3]

    # ------------------------------------------------------------------ state
    def read(self) -> tuple[np.ndarray, np.ndarray]:
        """Current ``(q, v)`` in Pinocchio's ordering."""
        p = self.p
        q = np.empty(self.model.nq)
        v = np.empty(self.model.nv)
        pos, orn = p.getBasePositionAndOrientation(self.body)
        lin, ang = p.getBaseVelocity(self.body)
        R_com = _quat_to_matrix(orn)
        T = self.base_com_from_link
        R = R_com @ T[:3, :3]
        offset = R_com @ T[:3, 3]  # link origin - COM, world
        q[:3] = np.asarray(pos) + offset
        q[3:7] = pin.Quaternion(R).coeffs()  # xyzw
        w = np.asarray(ang)
        v_origin = np.asarray(lin) + _cross(w, offset)
        v[:3] = R.T @ v_origin
        v[3:6] = R.T @ w
        if self.scalar:
            states = p.getJointStates(self.body, self.scalar_bullet)
            q[self.scalar_q] = [s[0] for s in states]
            v[self.scalar_v] = [s[1] for s in states]
        return q, v

    def write(self, q, v=None) -> None:
        """Reset the PyBullet body to Pinocchio ``(q, v)`` (``v`` defaults to zero)."""
        p = self.p
        q = np.asarray(q, dtype=float)
        v = np.zeros(self.model.nv) if v is None else np.asarray(v, dtype=float)
        if q.shape != (self.model.nq,) or v.shape != (self.model.nv,):
            raise ValueError(f"need q ({self.model.nq},) and v ({self.model.nv},), got {q.shape}, {v.shape}")
        world_from_link = np.eye(4)
        quat = q[3:7] / np.linalg.norm(q[3:7])
        world_from_link[:3, :3] = _quat_to_matrix(quat)
        world_from_link[:3, 3] = q[:3]
        world_from_com = world_from_link @ self.base_link_from_com
        R = world_from_link[:3, :3]
        com_quat = pin.Quaternion(world_from_com[:3, :3]).coeffs()
        p.resetBasePositionAndOrientation(self.body, world_from_com[:3, 3], com_quat)
        w = R @ v[3:6]
        v_com = R @ v[:3] + _cross(w, world_from_com[:3, 3] - q[:3])
        p.resetBaseVelocity(self.body, v_com, w)
        for j in self.scalar:
            p.resetJointState(self.body, j.bullet, q[j.idx_q], v[j.idx_v])
