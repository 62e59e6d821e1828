"""Cassie from example-robot-data's ``cassie_v2.sdf``: one generated URDF for Pinocchio and PyBullet.

Pinocchio's wheel has no SDFormat, so the SDF is converted here (``srbd._sdf`` reads it). The URDF is a
spanning tree rooted at the pelvis (Pinocchio adds the free-flyer ``root_joint``); every SDF link keeps
its name and, at the all-zero joint configuration with the pelvis at its SDF pose, its SDF model-frame
pose (see :meth:`Cassie.sdf_zero_configuration`). The closed chains of the SDF become:

* **Achilles rod** (hip-pitch -> rod -> heel spring): the SDF has a ball at the hip and a revolute at the
  heel, which over-constrains the leg by several mm. Here the heel end is closed by a *point* constraint
  to the heel-spring link (:class:`LoopConstraint`), i.e. a ball at both ends, which closes exactly (as in
  MuJoCo Menagerie). A ball-ball rod has one idle DoF, its spin about the ball-to-heel line, which moves
  nothing but the rod's axial inertia (4e-6 kg·m²) and, left free, drifts without bound in PyBullet. So the
  hip end is a *universal* joint: two revolute joints through the ball centre (``<side>-achilles-ball-1``
  ≈ the sagittal swing, ``<side>-achilles-ball-2`` the lateral swing, both perpendicular to the
  ball-to-heel line, one massless intermediate link ``<side>-achilles-ball-link-1``). The heel point lies
  on the removed spin axis, so the closure is the same as with a ball, with no redundant constraint rows:
  per leg, tarsus + 2 rod angles are fixed by the 3 loop equations. The ball centre is the SDF rod-link
  origin (36 µm from the SDF ball-joint pose).
* **Plantar rod** (tarsus -> foot crank -> plantar rod -> foot): a parallelogram, so the foot angle equals
  the crank angle exactly. The foot joint ``<side>-foot-op`` is the actuated one (foot motor, gear 50) and
  the crank and plantar rod are *fixed* links on the tarsus, posed at the nominal standing foot angle
  :data:`NOMINAL_FOOT_ANGLE`, so the total mass stays the SDF's 32.94 kg. Why: it removes two loop
  constraints (the four-bar is rank-deficient as a constraint) and the 0.126 kg crank, which goes unstable
  in PyBullet at dt = 0.5 ms. The cost: 0.245 kg per leg does not move with the foot. Statically that
  is small (over the foot's joint range the rod translates up to 5.5 cm from its nominal place, the crank
  CoM 6 mm: < 0.25 mm of whole-robot CoM); dynamically the foot joint misses the crank's and the
  translating rod's inertia, ~4.3e-4 kg·m² about the foot axis, about as much as the foot's own 4.5e-4
  (and, as everywhere here, there is no motor rotor inertia).
* **Springs** (``<side>-knee-shin-joint`` 1500 N·m/rad, ``<side>-tarsus-spring-joint`` 1250 N·m/rad):
  ``springs="locked"`` (default) makes them fixed joints at their spring reference (0); ``"free"`` makes
  them revolute joints whose stiffness/damping the simulator applies (:attr:`Cassie.springs`).

Resulting model (``springs="locked"``): nq = 23, nv = 22: the free flyer, then per leg (left, then
right) ``roll-op, yaw-op, pitch-op`` (actuated), ``achilles-ball-1, achilles-ball-2`` (passive),
``knee-op`` (actuated), ``shin-tarsus-joint`` (passive, set by the achilles loop), ``foot-op``
(actuated); ``"free"`` adds ``knee-shin-joint`` and ``tarsus-spring-joint`` per leg (nq = 27). Joint
zero = the SDF's zero configuration (:meth:`Cassie.sdf_zero_configuration`; its feet are outside their
joint range), so joint angles match the SDF's, not Agility's MuJoCo convention. Extra operational frames:
``left_toe, left_heel, right_toe, right_heel`` (contact points) and ``left-achilles-a/-b``,
``right-achilles-a/-b`` (loop points). Mass 32.94 kg; at the default standing pose (pelvis 0.95 m, feet
0.27 m apart) the CoM is 0.829 m high; :meth:`Cassie.standing_equilibrium` gives the static torques
there (knee 46.4 N·m) and, with free springs, the spring-preloaded pose (knee spring -0.041 rad, heel
spring -0.031 rad).

URDF details: massless links have an explicit zero ``<inertial>`` (PyBullet would otherwise default to
1 kg); no ``<dynamics>`` damping is written (the simulator owns damping); velocity limits are a
placeholder 30 rad/s; passive joints have effort limit 0; the right leg's SDF mesh scales (mirroring)
are kept.

The generated URDFs are cached in ``$SRBD_CACHE_DIR`` or ``$XDG_CACHE_HOME/srbd`` (``~/.cache/srbd``),
named by a hash of the SDF bytes, the generator version and the options, so they are regenerated when
any of these change. Mesh URIs (``model://...``) are written as absolute paths.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import os
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.optimize import least_squares

from srbd._sdf import SdfError, SdfGeometry, SdfModel, parse_sdf

__all__ = [
    "Cassie",
    "LoopConstraint",
    "StandingEquilibrium",
    "SdfError",
    "load_cassie",
    "generate_urdf",
    "find_cassie_sdf",
    "NOMINAL_FOOT_ANGLE",
    "DEFAULT_HEIGHT",
    "DEFAULT_FOOT_SPREAD",
]

GENERATOR_VERSION = "2"
SDF_RELATIVE = "share/example-robot-data/robots/cassie_description/robots/cassie_v2.sdf"
SIDES = ("left", "right")
#: Actuated joint suffixes in order, with motor torque limits (N·m) and gear ratios (Agility's MuJoCo model).
_ACTUATED = ("roll-op", "yaw-op", "pitch-op", "knee-op", "foot-op")
_MOTOR_LIMITS = (4.5, 4.5, 12.2, 12.2, 0.9)
_GEARS = (25.0, 25.0, 16.0, 16.0, 50.0)
_SPRING_JOINTS = ("knee-shin-joint", "tarsus-spring-joint")
#: Foot joint angle (rad) at which the foot crank and plantar rod are frozen onto the tarsus (the foot
#: angle of the default standing pose, rounded).
NOMINAL_FOOT_ANGLE = -1.66
#: Default standing pose: pelvis height (m) and lateral distance between the foot centre lines (m).
DEFAULT_HEIGHT = 0.95
DEFAULT_FOOT_SPREAD = 0.27
#: Foot line contact: the foot collision cylinder's axis ends, shifted down (towards the sole) by its radius.
_FOOT_COLLISION = "collision"


@dataclass(frozen=True)
class LoopConstraint:
    """A point-on-point loop closure: ``point_a`` (3,) m in the URDF frame of ``link_a`` coincides with
    ``point_b`` (3,) m in the URDF frame of ``link_b`` (URDF link frames = SDF link frames here, not the
    links' centre-of-mass frames)."""

    name: str
    link_a: str
    point_a: np.ndarray
    link_b: str
    point_b: np.ndarray

    def __post_init__(self):
        for attr in ("point_a", "point_b"):
            p = np.asarray(getattr(self, attr), dtype=float).reshape(-1)
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                raise ValueError(f"LoopConstraint {self.name}: {attr} must be 3 finite numbers")
            p.setflags(write=False)
            object.__setattr__(self, attr, p)


@dataclass(frozen=True)
class StandingEquilibrium:
    """Static standing solution (:meth:`Cassie.standing_equilibrium`): ``q`` (nq,), ``torques`` (10,) N·m
    on :attr:`Cassie.actuated_joints`, ``contact_forces`` (4,) N vertical, in ``contact_points`` order,
    ``loop_forces`` (n_loops, 3) N world force on each loop's ``link_a`` point (minus on ``link_b``),
    ``spring_torques`` joint name -> N·m (empty with locked springs)."""

    q: np.ndarray
    torques: np.ndarray
    contact_forces: np.ndarray
    loop_forces: np.ndarray
    spring_torques: dict[str, float]

    def __post_init__(self):
        for name in ("q", "torques", "contact_forces", "loop_forces"):
            a = np.array(getattr(self, name), dtype=float)
            a.setflags(write=False)
            object.__setattr__(self, name, a)


# ----------------------------------------------------------------------------------------------- SDF
def find_cassie_sdf() -> Path:
    """Path of ``cassie_v2.sdf``: ``$SRBD_CASSIE_SDF`` if set, else from the files of the installed
    example-robot-data distribution (the pip/cmeel wheel), else under ``$CONDA_PREFIX``/``sys.prefix``
    /``/opt/openrobots`` (conda, robotpkg installs)."""
    if os.environ.get("SRBD_CASSIE_SDF"):
        return Path(os.environ["SRBD_CASSIE_SDF"]).resolve()
    try:
        files = importlib.metadata.files("example-robot-data") or []
    except importlib.metadata.PackageNotFoundError:
        files = []
    for f in files:
        if str(f).replace("\\", "/").endswith(SDF_RELATIVE):
            return Path(f.locate()).resolve()
    prefixes = [os.environ.get("CONDA_PREFIX"), sys.prefix, "/opt/openrobots"]
    searched = [Path(pre) / SDF_RELATIVE for pre in prefixes if pre]
    for candidate in searched:
        if candidate.is_file():
            return candidate.resolve()
    raise SdfError(f"cannot find cassie_v2.sdf: example-robot-data (pip package 'example-robot-data') is not "
                   f"installed, or has no {SDF_RELATIVE}; also searched {[str(c) for c in searched]}; "
                   "set SRBD_CASSIE_SDF to the file")


def _resolve_mesh(uri: str, sdf_path: Path) -> Path:
    rel = uri[len("model://"):] if uri.startswith("model://") else uri
    if os.path.isabs(rel):
        return Path(rel)
    for base in [sdf_path.parent, *sdf_path.parents]:
        candidate = base / rel
        if candidate.is_file():
            return candidate.resolve()
    raise SdfError(f"{sdf_path}: mesh {uri!r} not found in any parent directory of the SDF")


# ------------------------------------------------------------------------------------- URDF writing
def _fmt(v) -> str:
    return " ".join(f"{float(x):.17g}" for x in np.atleast_1d(v))


def _origin(parent: ET.Element, X: pin.SE3) -> None:
    ET.SubElement(parent, "origin", xyz=_fmt(X.translation), rpy=_fmt(pin.rpy.matrixToRpy(X.rotation)))


def _geometry_elem(parent: ET.Element, g: SdfGeometry, sdf_path: Path) -> None:
    geom = ET.SubElement(parent, "geometry")
    if g.kind == "mesh":
        ET.SubElement(geom, "mesh", filename=str(_resolve_mesh(g.mesh_uri, sdf_path)), scale=_fmt(g.scale))
    elif g.kind == "sphere":
        ET.SubElement(geom, "sphere", radius=_fmt(g.radius))
    elif g.kind == "cylinder":
        ET.SubElement(geom, "cylinder", radius=_fmt(g.radius), length=_fmt(g.length))
    elif g.kind == "box":
        ET.SubElement(geom, "box", size=_fmt(g.size))
    else:  # pragma: no cover - parse_sdf rejects other kinds
        raise SdfError(f"{sdf_path}: geometry kind {g.kind!r}")


def _link_elem(robot: ET.Element, name: str, sdf: SdfModel | None, primitive: bool,
               offset: pin.SE3 | None = None) -> None:
    """Write a URDF link; ``offset`` maps SDF link-relative poses into the URDF link frame."""
    link = ET.SubElement(robot, "link", name=name)
    inertial = ET.SubElement(link, "inertial")
    if sdf is None or name not in sdf.links:  # massless intermediate link (spherical joint)
        _origin(inertial, pin.SE3.Identity())
        ET.SubElement(inertial, "mass", value="0")
        ET.SubElement(inertial, "inertia", ixx="0", ixy="0", ixz="0", iyy="0", iyz="0", izz="0")
        return
    s = sdf.links[name]
    off = offset if offset is not None else pin.SE3.Identity()
    _origin(inertial, off * s.inertial_pose)
    ET.SubElement(inertial, "mass", value=_fmt(s.mass))
    I = s.inertia
    ET.SubElement(inertial, "inertia", ixx=_fmt(I[0, 0]), ixy=_fmt(I[0, 1]), ixz=_fmt(I[0, 2]),
                  iyy=_fmt(I[1, 1]), iyz=_fmt(I[1, 2]), izz=_fmt(I[2, 2]))
    visuals = s.collisions if primitive else s.visuals
    for i, g in enumerate(visuals):
        vis = ET.SubElement(link, "visual", name=f"{name}_visual_{i}")
        _origin(vis, off * g.pose)
        _geometry_elem(vis, g, sdf.path)
        mat = ET.SubElement(vis, "material", name=f"{name}_material_{i}")
        ET.SubElement(mat, "color", rgba=_fmt(g.rgba))
    for i, g in enumerate(s.collisions):
        col = ET.SubElement(link, "collision", name=f"{name}_collision_{i}")
        _origin(col, off * g.pose)
        _geometry_elem(col, g, sdf.path)


def _joint_elem(robot: ET.Element, name: str, jtype: str, parent: str, child: str, origin: pin.SE3,
                axis=None, lower=None, upper=None, effort=0.0, velocity=30.0) -> None:
    j = ET.SubElement(robot, "joint", name=name, type=jtype)
    ET.SubElement(j, "parent", link=parent)
    ET.SubElement(j, "child", link=child)
    _origin(j, origin)
    if jtype != "fixed":
        ET.SubElement(j, "axis", xyz=_fmt(axis))
        lo = -np.pi if lower is None else lower
        hi = np.pi if upper is None else upper
        ET.SubElement(j, "limit", lower=_fmt(lo), upper=_fmt(hi), effort=_fmt(effort),
                      velocity=_fmt(velocity))


def _parallelogram_poses(sdf: SdfModel, side: str, foot_angle: float) -> tuple[pin.SE3, pin.SE3]:
    """Model-frame poses of the foot crank and plantar rod when the foot joint is at ``foot_angle``
    (tarsus at its SDF pose): the crank turns with the foot, the plantar rod (coupler) translates."""
    crank = sdf.links[f"{side}-foot-crank"].pose
    rod = sdf.links[f"{side}-plantar-rod"].pose
    foot_j = sdf.joints[f"{side}-foot-op"]
    crank_j = sdf.joints[f"{side}-tarsus-crank-joint"]
    # rotation of the foot about its joint axis (expressed in the model frame, through the joint origin)
    foot_frame = sdf.joint_frame(foot_j.name)
    crank_frame = sdf.joint_frame(crank_j.name)
    R_foot = foot_frame.rotation @ pin.exp3(foot_j.axis * foot_angle) @ foot_frame.rotation.T
    # crank angle such that crank->rod pivot stays parallel to foot->ball (exact parallelogram coupling):
    # at zero the two vectors differ by the foot's rotation relative to the crank (0 left, 0.02 rad right).
    ball = sdf.joint_frame(f"{side}-plantar-foot-joint").translation
    v_foot0 = ball - foot_frame.translation
    v_crank0 = rod.translation - crank_frame.translation
    axis_w = crank_frame.rotation @ crank_j.axis
    v_foot = R_foot @ v_foot0
    # rotate v_crank0 about axis_w to align with v_foot (projected on the plane normal to the axis)
    a = v_crank0 - axis_w * (axis_w @ v_crank0)
    b = v_foot - axis_w * (axis_w @ v_foot)
    angle = np.arctan2(axis_w @ np.cross(a, b), a @ b)
    R_crank = pin.exp3(axis_w * angle)
    pivot = crank_frame.translation
    crank_new = pin.SE3(R_crank @ crank.rotation, pivot + R_crank @ (crank.translation - pivot))
    rod_new = pin.SE3(rod.rotation, rod.translation + (R_crank @ v_crank0 - v_crank0))
    return crank_new, rod_new


def _achilles_axes(heel_point: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Three orthonormal axes (rod frame) of the spherical joint: swing (≈ rod z), second, spin (along
    the ball->heel line)."""
    u = heel_point / np.linalg.norm(heel_point)
    ez = np.array([0.0, 0.0, 1.0])
    a1 = ez - u * (u @ ez)
    a1 /= np.linalg.norm(a1)
    a2 = np.cross(u, a1)
    return a1, a2, u


def generate_urdf(sdf_path: Path | str, springs: str = "locked", primitive: bool = False,
                  foot_angle: float = NOMINAL_FOOT_ANGLE) -> str:
    """URDF text of Cassie from ``sdf_path`` (see the module docstring for the modelling choices)."""
    if springs not in ("locked", "free"):
        raise ValueError(f"springs must be 'locked' or 'free', got {springs!r}")
    sdf_path = Path(sdf_path)
    sdf = parse_sdf(sdf_path)
    needed = ["pelvis"] + [f"{s}-{n}" for s in SIDES for n in (
        "hip-roll", "hip-yaw", "hip-pitch", "achilles-rod", "knee", "shin", "tarsus", "heel-spring",
        "foot-crank", "plantar-rod", "foot")]
    missing = [n for n in needed if n not in sdf.links]
    if missing:
        raise SdfError(f"{sdf_path}: not a Cassie SDF, missing links {missing}")
    robot = ET.Element("robot", name="cassie")
    robot.append(ET.Comment(f" generated by srbd.cassie v{GENERATOR_VERSION} from {sdf_path} "))
    L = sdf.links

    def rel(parent: str, X_child: pin.SE3) -> pin.SE3:
        return L[parent].pose.inverse() * X_child

    _link_elem(robot, "pelvis", sdf, primitive)
    for side in SIDES:
        limits = dict(zip(_ACTUATED, [m * g for m, g in zip(_MOTOR_LIMITS, _GEARS)]))

        def revolute(jname: str, effort: float = 0.0, side=side, jtype="revolute"):
            j = sdf.joints[f"{side}-{jname}"]
            if not j.pose.isIdentity(1e-12):
                raise SdfError(f"{sdf_path}: joint {j.name} has a non-identity pose; not supported")
            _link_elem(robot, j.child, sdf, primitive)
            _joint_elem(robot, j.name, jtype, j.parent, j.child, rel(j.parent, L[j.child].pose), j.axis,
                        j.lower, j.upper, effort)

        revolute("roll-op", limits["roll-op"])
        revolute("yaw-op", limits["yaw-op"])
        revolute("pitch-op", limits["pitch-op"])
        # achilles rod: universal joint at the rod origin = two revolutes (axes in the rod frame); the
        # spin about the ball->heel line (third axis) is left out, see the module docstring
        rod = L[f"{side}-achilles-rod"]
        heel_in_rod = sdf.joints[f"{side}-achilles-spring-joint"].pose.translation
        axes = _achilles_axes(heel_in_rod)
        parents = [f"{side}-hip-pitch", f"{side}-achilles-ball-link-1"]
        children = [f"{side}-achilles-ball-link-1", rod.name]
        origins = [rel(f"{side}-hip-pitch", rod.pose), pin.SE3.Identity()]
        for k in range(2):
            _link_elem(robot, children[k], sdf, primitive)
            _joint_elem(robot, f"{side}-achilles-ball-{k + 1}", "revolute", parents[k], children[k],
                        origins[k], axes[k])
        revolute("knee-op", limits["knee-op"])
        revolute("knee-shin-joint", jtype="fixed" if springs == "locked" else "revolute")
        revolute("shin-tarsus-joint")
        revolute("tarsus-spring-joint", jtype="fixed" if springs == "locked" else "revolute")
        revolute("foot-op", limits["foot-op"])
        # plantar-rod parallelogram: crank and rod frozen on the tarsus at the nominal foot angle
        crank_pose, rod_pose = _parallelogram_poses(sdf, side, foot_angle)
        tarsus = f"{side}-tarsus"
        for name, X in ((f"{side}-foot-crank", crank_pose), (f"{side}-plantar-rod", rod_pose)):
            _link_elem(robot, name, sdf, primitive)
            _joint_elem(robot, f"{name}-fixed", "fixed", tarsus, name, rel(tarsus, X))
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


def _cache_dir(cache_dir: Path | str | None) -> Path:
    if cache_dir is not None:
        d = Path(cache_dir)
    elif os.environ.get("SRBD_CACHE_DIR"):
        d = Path(os.environ["SRBD_CACHE_DIR"])
    else:
        d = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "srbd"
    try:
        d.mkdir(parents=True, exist_ok=True)
        if not os.access(d, os.W_OK):
            raise PermissionError(d)
    except OSError:
        d = Path(tempfile.gettempdir()) / "srbd-cache"
        d.mkdir(parents=True, exist_ok=True)
    return d


def cached_urdf(sdf_path: Path | str, springs: str = "locked", primitive: bool = False,
                cache_dir: Path | str | None = None) -> Path:
    """Path of the generated URDF for these options, (re)generated if the SDF or the generator changed."""
    sdf_path = Path(sdf_path)
    if not sdf_path.is_file():
        raise SdfError(f"SDF file not found: {sdf_path}")
    h = hashlib.sha256()
    h.update(sdf_path.read_bytes())
    h.update(f"{GENERATOR_VERSION}|{springs}|{primitive}|{NOMINAL_FOOT_ANGLE}|{sdf_path.resolve()}".encode())
    variant = "primitive" if primitive else "mesh"
    path = _cache_dir(cache_dir) / f"cassie_{springs}_{variant}_{h.hexdigest()[:16]}.urdf"
    if not path.is_file():
        text = generate_urdf(sdf_path, springs=springs, primitive=primitive)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.stem, suffix=".tmp")
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)  # atomic: concurrent loaders never see a partial file
    return path


# --------------------------------------------------------------------------------------- the model
@dataclass(frozen=True)
class Cassie:
    """Cassie description (build it with :func:`load_cassie`).

    ``model`` is a Pinocchio model with a free-flyer root at the pelvis (``q[:7]`` = pelvis position and
    quaternion xyzw in the world, ``v[:6]`` = pelvis twist in the pelvis frame, Pinocchio's convention);
    frames carry the SDF link names (``"pelvis"``, ``"left-foot"``, ...).
    """

    model: pin.Model
    urdf_path: Path
    urdf_primitive_path: Path
    sdf_path: Path
    spring_mode: str
    loops: tuple[LoopConstraint, ...]
    contact_points: dict[str, tuple[str, np.ndarray]]
    actuated_joints: tuple[str, ...]
    torque_limits: np.ndarray
    gear_ratios: np.ndarray
    springs: dict[str, tuple[float, float]]
    spring_parameters: dict[str, tuple[float, float]]
    passive_joints: tuple[str, ...]
    urdf_generation_time: float = 0.0
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    # ---------------------------------------------------------------- indices
    def frame_id(self, name: str) -> int:
        if not self.model.existFrame(name):
            raise ValueError(f"no frame {name!r} in the Cassie model")
        return self.model.getFrameId(name)

    def _joint(self, name: str) -> int:
        if not self.model.existJointName(name):
            raise ValueError(f"no joint {name!r} in the Cassie model (springs={self.spring_mode!r})")
        return self.model.getJointId(name)

    def joint_q_index(self, name: str) -> int:
        """Index in ``q`` of a 1-DoF joint."""
        return self.model.joints[self._joint(name)].idx_q

    def joint_v_index(self, name: str) -> int:
        """Index in ``v`` of a 1-DoF joint."""
        return self.model.joints[self._joint(name)].idx_v

    @property
    def q_labels(self) -> tuple[str, ...]:
        """(nq,) name of every configuration coordinate: ``base_x, base_y, base_z, base_qx, base_qy,
        base_qz, base_qw``, then one joint name per 1-DoF joint."""
        base = tuple(f"base_{c}" for c in ("x", "y", "z", "qx", "qy", "qz", "qw"))
        return base + tuple(self.model.names[j] for j in range(2, self.model.njoints))

    @property
    def v_labels(self) -> tuple[str, ...]:
        """(nv,) name of every velocity coordinate: ``base_vx..base_wz`` (pelvis frame), then joints."""
        base = tuple(f"base_{c}" for c in ("vx", "vy", "vz", "wx", "wy", "wz"))
        return base + tuple(self.model.names[j] for j in range(2, self.model.njoints))

    @property
    def actuated_v_indices(self) -> np.ndarray:
        """(10,) indices in ``v`` of :attr:`actuated_joints`."""
        return np.array([self.joint_v_index(j) for j in self.actuated_joints])

    @property
    def data(self) -> pin.Data:
        """A Pinocchio data workspace owned by this object (used by the helpers below)."""
        if "data" not in self._cache:
            self._cache["data"] = self.model.createData()
        return self._cache["data"]

    # ---------------------------------------------------------------- kinematics
    def _fk(self, q: np.ndarray) -> pin.Data:
        q = np.asarray(q, dtype=float)
        if q.shape != (self.model.nq,):
            raise ValueError(f"q must have shape ({self.model.nq},), got {q.shape}")
        d = self.data
        pin.framesForwardKinematics(self.model, d, q)
        return d

    def point_world(self, q: np.ndarray, link: str, point: np.ndarray) -> np.ndarray:
        """World position (3,) of ``point`` (3,) given in the URDF frame of ``link``."""
        d = self._fk(q)
        return d.oMf[self.frame_id(link)].act(np.asarray(point, dtype=float))

    def loop_residual(self, q: np.ndarray) -> np.ndarray:
        """(n_loops, 3) world vector from point_b to point_a of each loop (m)."""
        return self._loop_residual_data(self._fk(q))

    def _loop_residual_data(self, d: pin.Data) -> np.ndarray:
        fa = [d.oMf[self.frame_id(c.link_a)].act(c.point_a) for c in self.loops]
        fb = [d.oMf[self.frame_id(c.link_b)].act(c.point_b) for c in self.loops]
        return np.array(fa) - np.array(fb)

    def loop_error(self, q: np.ndarray) -> np.ndarray:
        """(n_loops,) distance (m) between the two points of each loop constraint."""
        return np.linalg.norm(self.loop_residual(q), axis=1)

    def contact_positions(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """World positions (3,) of the named foot contact points."""
        d = self._fk(q)
        return {k: d.oMf[self.frame_id(link)].act(p) for k, (link, p) in self.contact_points.items()}

    def point_jacobian(self, q: np.ndarray, frame: str) -> np.ndarray:
        """(3, nv) Jacobian of the world position of ``frame``'s origin: ``d(position)/dt = J v``.
        The model has an operational frame at every contact point (``"left_toe"``, ..., the keys of
        :attr:`contact_points`) and at both ends of every loop (``"<loop name>-a"``, ``"<loop name>-b"``)."""
        q = np.asarray(q, dtype=float)
        J = pin.computeFrameJacobian(self.model, self.data, q, self.frame_id(frame), pin.LOCAL_WORLD_ALIGNED)
        return J[:3].copy()

    def contact_jacobian(self, q: np.ndarray, names=None) -> np.ndarray:
        """(3k, nv) stacked :meth:`point_jacobian` of contact points ``names`` (default: all four, in the
        order of :attr:`contact_points`)."""
        names = list(self.contact_points) if names is None else list(names)
        return np.vstack([self.point_jacobian(q, n) for n in names])

    def loop_jacobian(self, q: np.ndarray) -> np.ndarray:
        """(3 n_loops, nv) Jacobian of :meth:`loop_residual` (raveled): loops stay closed iff ``J v = 0``."""
        return np.vstack([self.point_jacobian(q, f"{c.name}-a") - self.point_jacobian(q, f"{c.name}-b")
                          for c in self.loops])

    def sdf_zero_configuration(self) -> np.ndarray:
        """q at which every frame named after an SDF link sits at its SDF model-frame pose: the pelvis at
        its SDF pose, all joints zero. Not physically consistent (feet outside their joint range)."""
        q = pin.neutral(self.model)
        pelvis = parse_sdf(self.sdf_path).links["pelvis"].pose
        q[:7] = pin.SE3ToXYZQUAT(pelvis)
        return q

    # ---------------------------------------------------------------- loops and standing
    def _leg_joints(self, side: str) -> list[str]:
        return [f"{side}-{j}" for j in ("roll-op", "yaw-op", "pitch-op", "knee-op", "shin-tarsus-joint",
                                        "foot-op", "achilles-ball-1", "achilles-ball-2")]

    def close_loops(self, q: np.ndarray, tol: float = 1e-10) -> np.ndarray:
        """Copy of ``q`` with the passive tarsus and achilles-ball joints solved so that the loops close
        (every other coordinate held; joint limits not enforced). Raises RuntimeError if it cannot
        (error > 1e-6 m)."""
        q = np.array(q, dtype=float)
        idx = [self.joint_q_index(f"{s}-{j}") for s in SIDES
               for j in ("shin-tarsus-joint", "achilles-ball-1", "achilles-ball-2")]

        def res(x):
            qq = q.copy()
            qq[idx] = x
            return self.loop_residual(qq).ravel()

        sol = least_squares(res, q[idx], xtol=tol, ftol=tol, gtol=tol, method="lm")
        q[idx] = sol.x
        err = self.loop_error(q).max()
        if err > 1e-6:
            raise RuntimeError(f"close_loops: loop error {err:.3g} m; the actuated pose has no closure")
        return q

    def standing_configuration(self, height: float = DEFAULT_HEIGHT,
                               foot_spread: float = DEFAULT_FOOT_SPREAD) -> np.ndarray:
        """(nq,) pose standing on flat ground z = 0: pelvis level (identity orientation) at ``height`` m,
        both feet flat (toe and heel contact points at z = 0, foot yaw 0) with their centres (toe-heel
        midpoints) at y = ±``foot_spread``/2 m, both feet at the same x, CoM above the feet midpoint which
        is the world origin, loops closed (< 1e-6 m), springs at zero deflection.
        All joints within their limits (RuntimeError if no such pose). Defaults: 0.95 m, 0.27 m (the
        hip-roll joints are 0.27 m apart). Cached per argument pair."""
        height, foot_spread = float(height), float(foot_spread)
        if not (0.5 <= height <= 1.1):
            raise ValueError(f"height must be in [0.5, 1.1] m, got {height}")
        if not (0.0 <= foot_spread <= 0.6):
            raise ValueError(f"foot_spread must be in [0, 0.6] m, got {foot_spread}")
        key = ("standing", height, foot_spread)
        if key in self._cache:
            return self._cache[key].copy()
        m = self.model
        idx = [self.joint_q_index(j) for s in SIDES for j in self._leg_joints(s)]
        q0 = pin.neutral(m)
        q0[2] = height
        x0 = np.zeros(len(idx) + 1)
        for k, j in enumerate(self._leg_joints("left") * 2):
            if j.endswith("foot-op"):
                x0[k] = NOMINAL_FOOT_ANGLE
            if j.endswith("knee-op"):
                x0[k] = -0.3

        def unpack(x):
            q = q0.copy()
            q[idx] = x[:-1]
            q[0] = x[-1]
            return q

        def res(x):
            return self._standing_residual(unpack(x), foot_spread)

        lo = np.r_[m.lowerPositionLimit[idx], -1.0]
        hi = np.r_[m.upperPositionLimit[idx], 1.0]
        sol = least_squares(res, np.clip(x0, lo, hi), bounds=(lo, hi), xtol=1e-15, ftol=1e-15, gtol=1e-15,
                            max_nfev=2000)
        q = unpack(sol.x)
        err = self.loop_error(q).max()
        if err > 1e-6 or np.abs(sol.fun).max() > 1e-6:
            raise RuntimeError(f"standing_configuration(height={height}, foot_spread={foot_spread}): no pose "
                               f"within the joint limits (loop error {err:.3g} m, max residual "
                               f"{np.abs(sol.fun).max():.3g})")
        self._cache[key] = q
        return q.copy()

    def _standing_residual(self, q: np.ndarray, foot_spread: float) -> np.ndarray:
        """(17,) kinematic standing conditions (m): loops (6); per foot toe z, heel z, centre y, yaw (8);
        feet at the same x, feet midpoint x = 0, CoM x = 0 (3)."""
        m, d = self.model, self.data
        pin.framesForwardKinematics(m, d, q)
        c = {k: d.oMf[self.frame_id(link)].act(p) for k, (link, p) in self.contact_points.items()}
        com = pin.centerOfMass(m, d, q, False)
        mid = {s: 0.5 * (c[f"{s}_toe"] + c[f"{s}_heel"]) for s in SIDES}
        r = [self._loop_residual_data(d).ravel()]
        for s, sign in (("left", 1.0), ("right", -1.0)):
            r.append([c[f"{s}_toe"][2], c[f"{s}_heel"][2], mid[s][1] - sign * 0.5 * foot_spread,
                      c[f"{s}_toe"][1] - c[f"{s}_heel"][1]])
        r.append([mid["left"][0] - mid["right"][0], 0.5 * (mid["left"][0] + mid["right"][0]), com[0]])
        return np.concatenate([np.ravel(v) for v in r])

    def standing_equilibrium(self, height: float = DEFAULT_HEIGHT,
                             foot_spread: float = DEFAULT_FOOT_SPREAD) -> StandingEquilibrium:
        """Static equilibrium of the standing pose under gravity (9.81 m/s², Pinocchio's default).

        Same kinematic conditions as :meth:`standing_configuration`; with ``springs="free"`` the spring
        deflections are solved too, so that spring torques (``-k q``) balance the load (the *preloaded*
        pose). Contact forces are vertical (none tangential is needed on flat ground), one per contact
        point; the one internal force mode of four vertical forces (left toe + right heel vs left heel +
        right toe) is set to zero. Returns the pose, the actuated joint torques (10,) N·m, the contact
        forces (4,) N in :attr:`contact_points` order, the loop forces (n_loops, 3) N (world, on link_a)
        and the spring torques. Cached per argument pair."""
        height, foot_spread = float(height), float(foot_spread)
        key = ("equilibrium", height, foot_spread)
        if key in self._cache:
            return self._cache[key]
        q_kin = self.standing_configuration(height, foot_spread)
        m, d = self.model, self.data
        names = list(self.contact_points)
        spring_joints = list(self.springs)
        idx = [self.joint_q_index(j) for s in SIDES for j in self._leg_joints(s)]
        idx += [self.joint_q_index(j) for j in spring_joints]
        iv_spring = np.array([self.joint_v_index(j) for j in spring_joints], dtype=int)
        k_spring = np.array([self.springs[j][0] for j in spring_joints])
        act_v = self.actuated_v_indices
        unactuated = np.setdiff1d(np.arange(m.nv), act_v)  # base rows and passive joints (incl. springs)
        n_pose, n_loop, n_c = len(idx) + 1, 3 * len(self.loops), len(names)
        toe_heel = np.zeros(n_c)
        for k, sign in (("left_toe", 1), ("left_heel", -1), ("right_toe", -1), ("right_heel", 1)):
            toe_heel[names.index(k)] = sign

        def unpack(x):
            q = q_kin.copy()
            q[idx] = x[: n_pose - 1]
            q[0] = x[n_pose - 1]
            return q, x[n_pose:n_pose + n_loop], x[n_pose + n_loop:]

        def generalized(q, lam, fz):
            """g(q) - J_c^T f - J_l^T λ - τ_spring: must equal S^T τ (zero on unactuated rows)."""
            g = pin.computeGeneralizedGravity(m, d, q)
            Jz = self.contact_jacobian(q)[2::3]
            Jl = self.loop_jacobian(q)
            tau_s = np.zeros(m.nv)
            tau_s[iv_spring] = -k_spring * q[[self.joint_q_index(j) for j in spring_joints]]
            return g - Jz.T @ fz - Jl.T @ lam - tau_s

        def res(x):
            q, lam, fz = unpack(x)
            gen = generalized(q, lam, fz)
            return np.concatenate([self._standing_residual(q, foot_spread), 1e-3 * gen[unactuated],
                                   [1e-3 * toe_heel @ fz]])

        # initial guess: kinematic pose, forces from the linear (least-squares) equilibrium there
        g0 = pin.computeGeneralizedGravity(m, d, q_kin)
        A = np.hstack([self.loop_jacobian(q_kin).T, self.contact_jacobian(q_kin)[2::3].T])[unactuated]
        lf = np.linalg.lstsq(np.vstack([A, np.r_[np.zeros(n_loop), toe_heel]]), np.r_[g0[unactuated], 0],
                             rcond=None)[0]
        x0 = np.r_[q_kin[idx], q_kin[0], lf]
        lo = np.r_[m.lowerPositionLimit[idx], -1.0, np.full(n_loop + n_c, -np.inf)]
        hi = np.r_[m.upperPositionLimit[idx], 1.0, np.full(n_loop + n_c, np.inf)]
        sol = least_squares(res, np.clip(x0, lo, hi), bounds=(lo, hi), xtol=1e-15, ftol=1e-15, gtol=1e-15,
                            max_nfev=2000)
        q, lam, fz = unpack(sol.x)
        gen = generalized(q, lam, fz)
        kin = np.abs(self._standing_residual(q, foot_spread)).max()
        if kin > 1e-6 or np.abs(gen[unactuated]).max() > 1e-4 or np.any(fz < 0):
            raise RuntimeError(f"standing_equilibrium(height={height}, foot_spread={foot_spread}) failed: "
                               f"kinematic residual {kin:.3g} m, force residual "
                               f"{np.abs(gen[unactuated]).max():.3g} N·m, contact forces {fz}")
        tau_s = {j: float(-kv * q[self.joint_q_index(j)]) for j, kv in zip(spring_joints, k_spring)}
        out = StandingEquilibrium(q=q, torques=gen[act_v], contact_forces=fz,
                                  loop_forces=lam.reshape(len(self.loops), 3), spring_torques=tau_s)
        self._cache[key] = out
        return out

    # ---------------------------------------------------------------- centroidal
    def centroidal(self, q: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """(mass kg, CoM (3,) m world, composite inertia (3, 3) kg·m² about the CoM, world axes) at ``q``."""
        q = np.asarray(q, dtype=float)
        d = self.data
        pin.ccrba(self.model, d, q, np.zeros(self.model.nv))
        com = pin.centerOfMass(self.model, d, q, False)
        return float(d.Ig.mass), np.array(com), np.array(d.Ig.inertia)


def _contact_points(sdf: SdfModel) -> dict[str, tuple[str, np.ndarray]]:
    out = {}
    for side in SIDES:
        foot = sdf.links[f"{side}-foot"]
        cyl = [g for g in foot.collisions if g.kind == "cylinder"]
        if len(cyl) != 1:
            raise SdfError(f"{sdf.path}: {foot.name} must have one cylinder collision")
        g = cyl[0]
        centre = g.pose.translation
        axis = g.pose.rotation[:, 2]
        joint_axis = sdf.joints[f"{side}-foot-op"].axis
        down = np.cross(joint_axis, axis)  # perpendicular to the cylinder axis, away from the ankle pivot
        down -= axis * (axis @ down)
        down /= np.linalg.norm(down)
        if down @ centre < 0:
            down = -down
        # at the flat standing pose, centre + axis * L/2 points backwards (checked by the tests)
        out[f"{side}_heel"] = (foot.name, centre + 0.5 * g.length * axis + g.radius * down)
        out[f"{side}_toe"] = (foot.name, centre - 0.5 * g.length * axis + g.radius * down)
    for _, point in out.values():
        point.setflags(write=False)
    return out


@functools.lru_cache(maxsize=8)
def _load(springs: str, sdf_path: Path, cache_dir: Path | None) -> Cassie:
    t0 = time.perf_counter()
    urdf = cached_urdf(sdf_path, springs, primitive=False, cache_dir=cache_dir)
    urdf_prim = cached_urdf(sdf_path, springs, primitive=True, cache_dir=cache_dir)
    t_gen = time.perf_counter() - t0
    sdf = parse_sdf(sdf_path)
    model = pin.buildModelFromUrdf(str(urdf), pin.JointModelFreeFlyer())
    loops = []
    for side in SIDES:
        j = sdf.joints[f"{side}-achilles-spring-joint"]
        heel_w = sdf.joint_frame(j.name).translation
        rod, spring = sdf.links[j.child], sdf.links[j.parent]
        loops.append(LoopConstraint(f"{side}-achilles", rod.name, rod.pose.inverse().act(heel_w),
                                    spring.name, spring.pose.inverse().act(heel_w)))
    contacts = _contact_points(sdf)
    points = [(k, link, p) for k, (link, p) in contacts.items()]
    for c in loops:
        points += [(f"{c.name}-a", c.link_a, c.point_a), (f"{c.name}-b", c.link_b, c.point_b)]
    for name, link, p in points:  # operational frames for Jacobians
        parent = model.frames[model.getFrameId(link)]
        placement = parent.placement * pin.SE3(np.eye(3), np.asarray(p, dtype=float))
        model.addFrame(pin.Frame(name, parent.parentJoint, model.getFrameId(link), placement,
                                 pin.FrameType.OP_FRAME))
    actuated = tuple(f"{s}-{a}" for s in SIDES for a in _ACTUATED)
    gears = np.array(_GEARS * 2)
    limits = np.array(_MOTOR_LIMITS * 2) * gears
    spring_params = {f"{s}-{n}": (sdf.joints[f"{s}-{n}"].stiffness, sdf.joints[f"{s}-{n}"].damping)
                     for s in SIDES for n in _SPRING_JOINTS}
    springs_present = {} if springs == "locked" else dict(spring_params)
    names = [model.names[i] for i in range(2, model.njoints)]
    passive = tuple(n for n in names if n not in actuated)
    for a in (limits, gears):
        a.setflags(write=False)
    return Cassie(model=model, urdf_path=urdf, urdf_primitive_path=urdf_prim, sdf_path=sdf_path,
                  spring_mode=springs, loops=tuple(loops), contact_points=contacts,
                  actuated_joints=actuated, torque_limits=limits, gear_ratios=gears, springs=springs_present,
                  spring_parameters=spring_params, passive_joints=passive, urdf_generation_time=t_gen)


def load_cassie(springs: str = "locked", sdf_path: Path | str | None = None,
                cache_dir: Path | str | None = None) -> Cassie:
    """Load Cassie (cached per arguments: the same object is returned for the same arguments).

    springs: ``"locked"`` (default; knee-shin and heel springs are fixed joints) or ``"free"`` (revolute
    joints; stiffness/damping in :attr:`Cassie.springs`). sdf_path: defaults to example-robot-data's
    ``cassie_v2.sdf``; a missing or malformed file raises :class:`SdfError` (a ValueError) naming it.
    """
    if springs not in ("locked", "free"):
        raise ValueError(f"springs must be 'locked' or 'free', got {springs!r}")
    path = find_cassie_sdf() if sdf_path is None else Path(sdf_path).resolve()
    parse_sdf(path)  # validate first: clear error naming the file
    return _load(springs, path, None if cache_dir is None else Path(cache_dir))
