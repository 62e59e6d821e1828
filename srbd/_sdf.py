"""Minimal SDFormat (1.6/1.7) reader for what ``srbd.cassie`` needs: links, inertials, visuals,
collisions and joints of one ``<model>``.

Conventions (SDFormat 1.6): a link's ``<pose>`` is in the model frame; an ``<inertial>``, ``<visual>``
or ``<collision>`` pose is relative to its link; a joint's ``<pose>`` is relative to its *child* link; a
joint axis is expressed in the joint frame unless ``<use_parent_model_frame>true`` (1.6) or
``expressed_in="__model__"`` (1.7) says it is in the model frame. All poses are ``pinocchio.SE3`` with
``R = Rz(yaw) Ry(pitch) Rx(roll)``, the same roll-pitch-yaw convention as URDF.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin


class SdfError(ValueError):
    """The SDF file is missing, unreadable or lacks something the converter needs (message names the file)."""


@dataclass(frozen=True)
class SdfGeometry:
    """A visual or collision: ``kind`` in {"mesh", "sphere", "cylinder", "box"}; ``pose`` relative to
    the link."""

    name: str
    kind: str
    pose: pin.SE3
    mesh_uri: str | None = None
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    radius: float = 0.0
    length: float = 0.0
    size: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rgba: tuple[float, float, float, float] = (0.7, 0.7, 0.7, 1.0)


@dataclass(frozen=True)
class SdfLink:
    """One link: ``pose`` in the model frame, ``inertial_pose`` relative to the link, ``inertia`` (3, 3)
    kg·m² about the CoM in the inertial frame."""

    name: str
    pose: pin.SE3
    mass: float
    inertial_pose: pin.SE3
    inertia: np.ndarray
    visuals: tuple[SdfGeometry, ...] = ()
    collisions: tuple[SdfGeometry, ...] = ()


@dataclass(frozen=True)
class SdfJoint:
    """One joint: ``pose`` relative to the child link, ``axis`` (3,) unit vector in the joint frame."""

    name: str
    type: str
    parent: str
    child: str
    pose: pin.SE3
    axis: np.ndarray
    lower: float | None = None
    upper: float | None = None
    damping: float = 0.0
    stiffness: float = 0.0
    spring_reference: float = 0.0


@dataclass(frozen=True)
class SdfModel:
    name: str
    path: Path
    links: dict[str, SdfLink] = field(default_factory=dict)
    joints: dict[str, SdfJoint] = field(default_factory=dict)

    @property
    def total_mass(self) -> float:
        return float(sum(link.mass for link in self.links.values()))

    def joint_frame(self, joint: str) -> pin.SE3:
        """World (model-frame) pose of a joint frame at the SDF's zero configuration."""
        j = self.joints[joint]
        return self.links[j.child].pose * j.pose


def _floats(text: str | None, n: int, what: str, path: Path) -> np.ndarray:
    try:
        values = np.array([float(v) for v in (text or "").split()], dtype=float)
    except ValueError as exc:
        raise SdfError(f"{path}: cannot parse {what} {text!r}: {exc}") from exc
    if values.shape != (n,) or not np.all(np.isfinite(values)):
        raise SdfError(f"{path}: {what} must have {n} finite numbers, got {text!r}")
    return values


def _pose(elem: ET.Element | None, path: Path, what: str) -> pin.SE3:
    if elem is None:
        return pin.SE3.Identity()
    pose_elem = elem.find("pose")
    if pose_elem is None:
        return pin.SE3.Identity()
    frame = pose_elem.get("frame") or pose_elem.get("relative_to") or ""
    if frame not in ("",):
        raise SdfError(f"{path}: {what}: poses relative to frame {frame!r} are not supported")
    v = _floats(pose_elem.text, 6, f"pose of {what}", path)
    return pin.SE3(pin.rpy.rpyToMatrix(v[3], v[4], v[5]), v[:3])


def _float(elem: ET.Element | None, tag: str, path: Path, what: str, default: float | None = None):
    child = None if elem is None else elem.find(tag)
    if child is None or child.text is None:
        if default is None:
            raise SdfError(f"{path}: {what}: missing <{tag}>")
        return default
    return float(_floats(child.text, 1, f"<{tag}> of {what}", path)[0])


def _geometry(elem: ET.Element, path: Path, link: str) -> SdfGeometry:
    name = elem.get("name", "")
    what = f"{elem.tag} {name!r} of link {link!r}"
    geom = elem.find("geometry")
    if geom is None or len(geom) == 0:
        raise SdfError(f"{path}: {what}: missing <geometry>")
    shape = geom[0]
    rgba = (0.7, 0.7, 0.7, 1.0)
    ambient = elem.find("material/ambient")
    if ambient is not None and ambient.text:
        rgba = tuple(float(x) for x in _floats(ambient.text, 4, f"ambient of {what}", path))
    pose = _pose(elem, path, what)
    if shape.tag == "mesh":
        uri = shape.findtext("uri")
        if not uri:
            raise SdfError(f"{path}: {what}: mesh without <uri>")
        scale = shape.findtext("scale")
        s = tuple(_floats(scale, 3, f"scale of {what}", path)) if scale else (1.0, 1.0, 1.0)
        return SdfGeometry(name, "mesh", pose, mesh_uri=uri.strip(), scale=s, rgba=rgba)
    if shape.tag == "sphere":
        return SdfGeometry(name, "sphere", pose, radius=_float(shape, "radius", path, what), rgba=rgba)
    if shape.tag == "cylinder":
        return SdfGeometry(name, "cylinder", pose, radius=_float(shape, "radius", path, what),
                           length=_float(shape, "length", path, what), rgba=rgba)
    if shape.tag == "box":
        size = tuple(_floats(shape.findtext("size"), 3, f"box size of {what}", path))
        return SdfGeometry(name, "box", pose, size=size, rgba=rgba)
    raise SdfError(f"{path}: {what}: unsupported geometry <{shape.tag}>")


def _link(elem: ET.Element, path: Path) -> SdfLink:
    name = elem.get("name")
    if not name:
        raise SdfError(f"{path}: <link> without a name")
    what = f"link {name!r}"
    inertial = elem.find("inertial")
    if inertial is None:
        mass, inertia, ipose = 0.0, np.zeros((3, 3)), pin.SE3.Identity()
    else:
        mass = _float(inertial, "mass", path, what)
        ine = inertial.find("inertia")
        if ine is None:
            raise SdfError(f"{path}: {what}: <inertial> without <inertia>")
        c = {k: _float(ine, k, path, what, default=0.0) for k in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")}
        inertia = np.array([[c["ixx"], c["ixy"], c["ixz"]],
                            [c["ixy"], c["iyy"], c["iyz"]],
                            [c["ixz"], c["iyz"], c["izz"]]])
        ipose = _pose(inertial, path, f"inertial of {what}")
        if mass < 0 or np.any(np.linalg.eigvalsh(inertia) < -1e-12):
            raise SdfError(f"{path}: {what}: negative mass or inertia")
    return SdfLink(
        name=name,
        pose=_pose(elem, path, what),
        mass=mass,
        inertial_pose=ipose,
        inertia=inertia,
        visuals=tuple(_geometry(v, path, name) for v in elem.findall("visual")),
        collisions=tuple(_geometry(c, path, name) for c in elem.findall("collision")),
    )


def _joint(elem: ET.Element, path: Path, links: dict[str, SdfLink]) -> SdfJoint:
    name = elem.get("name")
    jtype = elem.get("type")
    what = f"joint {name!r}"
    parent, child = elem.findtext("parent"), elem.findtext("child")
    if not name or not jtype or not parent or not child:
        raise SdfError(f"{path}: {what}: needs a name, a type, <parent> and <child>")
    parent, child = parent.strip(), child.strip()
    for lk in (parent, child):
        if lk not in links and lk != "world":
            raise SdfError(f"{path}: {what} refers to unknown link {lk!r}")
    pose = _pose(elem, path, what)
    axis_elem = elem.find("axis")
    axis = np.array([0.0, 0.0, 1.0])
    lower = upper = None
    damping = stiffness = reference = 0.0
    if axis_elem is not None:
        xyz = axis_elem.find("xyz")
        if xyz is None:
            raise SdfError(f"{path}: {what}: <axis> without <xyz>")
        axis = _floats(xyz.text, 3, f"axis of {what}", path)
        norm = np.linalg.norm(axis)
        if norm < 1e-12:
            raise SdfError(f"{path}: {what}: zero axis")
        axis = axis / norm
        in_model = (axis_elem.findtext("use_parent_model_frame") or "").strip().lower() in ("1", "true")
        in_model |= xyz.get("expressed_in") == "__model__"
        if in_model:  # rotate the model-frame axis into the joint frame
            axis = (links[child].pose * pose).rotation.T @ axis
        limit = axis_elem.find("limit")
        if limit is not None:
            lower = _float(limit, "lower", path, what, default=np.nan)
            upper = _float(limit, "upper", path, what, default=np.nan)
            lower = None if np.isnan(lower) else lower
            upper = None if np.isnan(upper) else upper
        dyn = axis_elem.find("dynamics")
        damping = _float(dyn, "damping", path, what, default=0.0)
        stiffness = _float(dyn, "spring_stiffness", path, what, default=0.0)
        reference = _float(dyn, "spring_reference", path, what, default=0.0)
    return SdfJoint(name, jtype, parent, child, pose, axis, lower, upper, damping, stiffness, reference)


def parse_sdf(path: str | Path, model: str | None = None) -> SdfModel:
    """Read one ``<model>`` of an SDF file. Raises :class:`SdfError` (a ``ValueError``) naming ``path``
    if the file is missing, not XML, or malformed."""
    path = Path(path)
    if not path.is_file():
        raise SdfError(f"SDF file not found: {path}")
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise SdfError(f"cannot parse SDF file {path}: {exc}") from exc
    if root.tag != "sdf":
        raise SdfError(f"{path}: root element is <{root.tag}>, expected <sdf>")
    models = root.findall("model")
    if model is not None:
        models = [m for m in models if m.get("name") == model]
    if not models:
        raise SdfError(f"{path}: no <model>{'' if model is None else ' named ' + repr(model)} found")
    m = models[0]
    links: dict[str, SdfLink] = {}
    for elem in m.findall("link"):
        link = _link(elem, path)
        if link.name in links:
            raise SdfError(f"{path}: duplicate link {link.name!r}")
        links[link.name] = link
    joints: dict[str, SdfJoint] = {}
    for elem in m.findall("joint"):
        joint = _joint(elem, path, links)
        if joint.name in joints:
            raise SdfError(f"{path}: duplicate joint {joint.name!r}")
        joints[joint.name] = joint
    if not links:
        raise SdfError(f"{path}: model {m.get('name')!r} has no links")
    return SdfModel(name=m.get("name", ""), path=path, links=links, joints=joints)
