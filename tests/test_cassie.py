"""Tests of srbd.cassie against independent oracles: the SDF file itself (masses, inertials, model-frame
poses, joint axes), rigid-body sums with parallel-axis shifts written here in numpy, PyBullet's own loading
of the generated URDF, and geometry (the foot cylinder's lowest points)."""

from __future__ import annotations

import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from srbd._sdf import SdfError, parse_sdf
from srbd.cassie import (
    DEFAULT_FOOT_SPREAD,
    DEFAULT_HEIGHT,
    NOMINAL_FOOT_ANGLE,
    cached_urdf,
    find_cassie_sdf,
    load_cassie,
)

SIDES = ("left", "right")
LUMPED = tuple(f"{s}-{n}" for s in SIDES for n in ("foot-crank", "plantar-rod"))


@pytest.fixture(scope="module")
def cassie():
    return load_cassie()


@pytest.fixture(scope="module")
def cassie_free():
    return load_cassie(springs="free")


@pytest.fixture(scope="module")
def sdf():
    return parse_sdf(find_cassie_sdf())


@pytest.fixture(scope="module")
def standing(cassie):
    return cassie.standing_configuration()


def _composite(parts):
    """(mass, com, inertia about com) of rigid parts given as (m, com_world (3,), I_world about own com)."""
    m = sum(p[0] for p in parts)
    c = sum(p[0] * p[1] for p in parts) / m
    inertia = np.zeros((3, 3))
    for mi, ci, Ii in parts:
        d = ci - c
        inertia += Ii + mi * (d @ d * np.eye(3) - np.outer(d, d))
    return m, c, inertia


def _sdf_parts(sdf, link_poses):
    """Rigid parts from the SDF inertials, the links posed at ``link_poses`` (name -> world SE3)."""
    parts = []
    for name, link in sdf.links.items():
        X = link_poses[name] * link.inertial_pose
        parts.append((link.mass, X.translation, X.rotation @ link.inertia @ X.rotation.T))
    return parts


def _random_q(model, rng):
    q = pin.neutral(model)
    q[:3] = rng.uniform(-0.5, 0.5, 3) + [0, 0, 1]
    q[3:7] = pin.Quaternion(pin.exp3(rng.normal(size=3) * 0.5)).coeffs()
    lo, hi = model.lowerPositionLimit[7:], model.upperPositionLimit[7:]
    q[7:] = rng.uniform(np.maximum(lo, -1.5), np.minimum(hi, 1.5))
    return q


# ------------------------------------------------------------------------------------------ mass, SDF
def test_total_mass_equals_sdf(cassie, cassie_free, sdf):
    assert sdf.total_mass == pytest.approx(32.94, abs=1e-9)
    for c in (cassie, cassie_free):
        assert sum(i.mass for i in c.model.inertias) == pytest.approx(sdf.total_mass, abs=1e-10)
        assert c.centroidal(c.standing_configuration())[0] == pytest.approx(sdf.total_mass, abs=1e-10)


def test_frames_at_sdf_zero_configuration_match_sdf_poses(cassie, sdf):
    q = cassie.sdf_zero_configuration()
    d = cassie.model.createData()
    pin.framesForwardKinematics(cassie.model, d, q)
    for name, link in sdf.links.items():
        if name in LUMPED:
            continue
        X = d.oMf[cassie.frame_id(name)]
        np.testing.assert_allclose(X.translation, link.pose.translation, atol=1e-9, err_msg=name)
        np.testing.assert_allclose(X.rotation, link.pose.rotation, atol=1e-9, err_msg=name)


def test_joint_axes_rotate_subtrees_about_sdf_axes(cassie, sdf):
    """Turning one joint by 0.3 rad rotates exactly the frames of its subtree about the SDF axis (joint
    frame -> model frame) through the SDF joint origin; everything else stays."""
    m = cassie.model
    q0 = cassie.sdf_zero_configuration()
    d0 = m.createData()
    pin.framesForwardKinematics(m, d0, q0)
    d = m.createData()
    angle = 0.3
    for jid in range(2, m.njoints):
        name = m.names[jid]
        if name not in sdf.joints:  # achilles ball joints: checked by the loop tests
            continue
        j = sdf.joints[name]
        Xj = sdf.joint_frame(name)
        axis_w = Xj.rotation @ j.axis
        R = pin.exp3(axis_w * angle)
        q = q0.copy()
        q[m.joints[jid].idx_q] += angle
        pin.framesForwardKinematics(m, d, q)
        subtree = set(m.subtrees[jid])
        for fid, frame in enumerate(m.frames):
            if frame.type != pin.FrameType.BODY:
                continue
            X0 = d0.oMf[fid]
            if frame.parentJoint in subtree:
                expected = pin.SE3(R @ X0.rotation, Xj.translation + R @ (X0.translation - Xj.translation))
            else:
                expected = X0
            np.testing.assert_allclose(d.oMf[fid].homogeneous, expected.homogeneous, atol=1e-9,
                                       err_msg=f"{name} -> {frame.name}")


def test_plantar_parallelogram_closes_at_nominal_foot_angle(cassie, sdf):
    """The frozen crank/plantar rod are where the parallelogram puts them at the nominal foot angle:
    the SDF's rod-foot ball point on the rod meets the one on the foot (left: to the SDF's 5-digit
    rounding; the SDF's right leg is itself ~1 mm inconsistent: its foot and rod are 0.02 rad rotated
    w.r.t. the crank)."""
    q = cassie.sdf_zero_configuration()
    for s in SIDES:
        q[cassie.joint_q_index(f"{s}-foot-op")] = NOMINAL_FOOT_ANGLE
    d = cassie.model.createData()
    pin.framesForwardKinematics(cassie.model, d, q)
    for s, tol in (("left", 1e-5), ("right", 2e-3)):
        ball0 = sdf.joint_frame(f"{s}-plantar-foot-joint").translation
        on_rod = sdf.links[f"{s}-plantar-rod"].pose.inverse().act(ball0)
        on_foot = sdf.links[f"{s}-foot"].pose.inverse().act(ball0)
        gap = (d.oMf[cassie.frame_id(f"{s}-plantar-rod")].act(on_rod)
               - d.oMf[cassie.frame_id(f"{s}-foot")].act(on_foot))
        assert np.linalg.norm(gap) < tol, (s, gap)
        # the coupler (plantar rod) keeps its SDF orientation relative to the tarsus
        Xt, Xr = d.oMf[cassie.frame_id(f"{s}-tarsus")], d.oMf[cassie.frame_id(f"{s}-plantar-rod")]
        R0 = sdf.links[f"{s}-tarsus"].pose.rotation.T @ sdf.links[f"{s}-plantar-rod"].pose.rotation
        np.testing.assert_allclose(Xt.rotation.T @ Xr.rotation, R0, atol=1e-12)


def test_composite_inertia_at_zero_and_standing_equals_sdf_sum(cassie, sdf, standing):
    d = cassie.model.createData()
    for q, from_sdf in ((cassie.sdf_zero_configuration(), True), (standing, False)):
        pin.framesForwardKinematics(cassie.model, d, q)
        poses = {}
        for name, link in sdf.links.items():
            # at zero, take the poses straight from the SDF (the lumped crank/rod from the model: they are
            # frozen at the nominal foot angle, checked above); standing: the model's frame placements
            # (checked against the SDF poses and axes above), with the SDF's own inertials
            use_sdf = from_sdf and name not in LUMPED
            poses[name] = link.pose if use_sdf else d.oMf[cassie.frame_id(name)]
        m_ref, c_ref, I_ref = _composite(_sdf_parts(sdf, poses))
        m, c, inertia = cassie.centroidal(q)
        assert m == pytest.approx(m_ref, abs=1e-10)
        np.testing.assert_allclose(c, c_ref, atol=1e-10)
        np.testing.assert_allclose(inertia, I_ref, atol=1e-10)


# ---------------------------------------------------------------------------------------- standing
@pytest.mark.parametrize("height,spread", [(DEFAULT_HEIGHT, DEFAULT_FOOT_SPREAD), (0.88, 0.32)])
def test_standing_configuration(cassie, height, spread):
    q = cassie.standing_configuration(height, spread)
    assert cassie.loop_error(q).max() < 1e-6
    np.testing.assert_allclose(q[2], height)
    np.testing.assert_allclose(q[3:7], [0, 0, 0, 1], atol=1e-12)  # pelvis level, yaw 0
    lo, hi = cassie.model.lowerPositionLimit[7:], cassie.model.upperPositionLimit[7:]
    assert np.all(q[7:] >= lo) and np.all(q[7:] <= hi)
    c = cassie.contact_positions(q)
    for s, sign in (("left", 1), ("right", -1)):
        toe, heel = c[f"{s}_toe"], c[f"{s}_heel"]
        assert abs(toe[2]) < 1e-9 and abs(heel[2]) < 1e-9
        assert toe[0] > heel[0] + 0.15  # toe in front of the heel (pelvis faces +x)
        assert 0.5 * (toe[1] + heel[1]) == pytest.approx(sign * spread / 2, abs=1e-9)
    _, com, _ = cassie.centroidal(q)
    mid = np.mean([c[k] for k in c], axis=0)
    assert abs(com[0] - mid[0]) < 1e-9 and abs(com[1]) < 1e-3
    xs = [c[k][0] for k in c]
    assert min(xs) < com[0] < max(xs)


def test_contact_points_are_lowest_points_of_foot_cylinder(cassie, sdf, standing):
    """Independent geometry: sample the SDF foot collision cylinder's surface at the standing pose; its
    lowest point is at z = 0 and lies at the toe/heel ends."""
    d = cassie.model.createData()
    pin.framesForwardKinematics(cassie.model, d, standing)
    c = cassie.contact_positions(standing)
    phi = np.linspace(0, 2 * np.pi, 721)
    for s in SIDES:
        (g,) = [g for g in sdf.links[f"{s}-foot"].collisions if g.kind == "cylinder"]
        X = d.oMf[cassie.frame_id(f"{s}-foot")] * g.pose
        for end in (-0.5, 0.5):
            circle = np.stack([g.radius * np.cos(phi), g.radius * np.sin(phi),
                               np.full_like(phi, end * g.length)])
            pts = X.rotation @ circle + X.translation[:, None]
            low = pts[:, np.argmin(pts[2])]
            assert abs(low[2]) < 1e-5
            nearest = min(np.linalg.norm(low - c[f"{s}_{k}"]) for k in ("toe", "heel"))
            assert nearest < 2e-4


@pytest.mark.parametrize("side", SIDES)
def test_loops_close_across_knee_range(cassie, standing, side):
    m = cassie.model
    ik = cassie.joint_q_index(f"{side}-knee-op")
    q = standing.copy()
    for knee in np.concatenate([np.linspace(q[ik], m.lowerPositionLimit[ik], 8),
                                np.linspace(q[ik], m.upperPositionLimit[ik], 5)]):
        q[ik] = knee
        q = cassie.close_loops(q)
        assert cassie.loop_error(q).max() < 1e-6
        # independent: the heel point stays at the SDF rod length from the ball centre (rod origin)
        rod = cassie.loops[SIDES.index(side)]
        heel = cassie.point_world(q, rod.link_b, rod.point_b)
        ball = cassie.point_world(q, rod.link_a, np.zeros(3))
        assert np.linalg.norm(heel - ball) == pytest.approx(np.linalg.norm(rod.point_a), abs=1e-6)


@pytest.mark.parametrize("springs", ["locked", "free"])
def test_standing_equilibrium_by_virtual_work(springs, sdf):
    """Independent oracle: for any motion that keeps the feet and loops fixed, the actuator work equals
    the change of potential energy m g z_com + sum k q_s^2 / 2 (finite differences of the CoM height)."""
    cassie = load_cassie(springs=springs)
    eq = cassie.standing_equilibrium()
    m = cassie.model
    q = eq.q
    mid = np.mean(list(cassie.contact_positions(q).values()), axis=0)
    assert np.max(np.abs(cassie._standing_residual(q, DEFAULT_FOOT_SPREAD))) < 1e-9
    assert cassie.loop_error(q).max() < 1e-6 and abs(q[2] - DEFAULT_HEIGHT) < 1e-12 and abs(mid[0]) < 1e-9
    assert eq.contact_forces.sum() == pytest.approx(sdf.total_mass * 9.81, rel=1e-9)
    assert np.all(eq.contact_forces > 0)
    spring_q = [cassie.joint_q_index(j) for j in cassie.springs]
    k = np.array([v[0] for v in cassie.springs.values()])
    if springs == "free":  # preloaded: the springs carry load, deflected by the spring torque / k
        deflection = q[spring_q]
        assert np.all(deflection < -0.005)
        np.testing.assert_allclose(list(eq.spring_torques.values()), -k * deflection)

    def energy(qq):
        com = pin.centerOfMass(m, m.createData(), qq)
        return sdf.total_mass * 9.81 * com[2] + 0.5 * np.sum(k * qq[spring_q] ** 2)

    J = np.vstack([cassie.contact_jacobian(q), cassie.loop_jacobian(q)])
    _, sv, vt = np.linalg.svd(J)
    null = vt[np.sum(sv > 1e-9):]
    rng = np.random.default_rng(11)
    act = cassie.actuated_v_indices
    for _ in range(4):
        dv = null.T @ rng.normal(size=null.shape[0])
        dv /= np.linalg.norm(dv)
        h = 1e-5
        dU = (energy(pin.integrate(m, q, h * dv)) - energy(pin.integrate(m, q, -h * dv))) / (2 * h)
        assert eq.torques @ dv[act] == pytest.approx(dU, abs=1e-5 * (1 + abs(dU)))


# ------------------------------------------------------------------------------------- interface
def test_jacobians_match_finite_differences(cassie):
    rng = np.random.default_rng(7)
    m = cassie.model
    for _ in range(3):
        q = _random_q(m, rng)
        v = rng.normal(size=m.nv)
        h = 1e-6
        qp, qm = pin.integrate(m, q, h * v), pin.integrate(m, q, -h * v)
        cp, cm = cassie.contact_positions(qp), cassie.contact_positions(qm)
        fd = np.concatenate([(cp[k] - cm[k]) / (2 * h) for k in cassie.contact_points])
        np.testing.assert_allclose(cassie.contact_jacobian(q) @ v, fd, atol=1e-6)
        fd_loop = (cassie.loop_residual(qp) - cassie.loop_residual(qm)).ravel() / (2 * h)
        np.testing.assert_allclose(cassie.loop_jacobian(q) @ v, fd_loop, atol=1e-6)
    # at a closed pose, moving along the loop Jacobian's null space keeps the loops closed (2nd order)
    q = cassie.standing_configuration()
    J = cassie.loop_jacobian(q)
    null = np.linalg.svd(J)[2][J.shape[0]:]
    assert np.linalg.matrix_rank(J) == J.shape[0]  # universal joint: no redundant loop rows
    dq = null.T @ rng.normal(size=null.shape[0])
    dq *= 1e-3 / np.linalg.norm(dq)
    assert cassie.loop_error(pin.integrate(m, q, dq)).max() < 1e-5


def test_actuators_and_springs(cassie, cassie_free):
    assert cassie.actuated_joints == tuple(f"{s}-{j}" for s in SIDES for j in
                                           ("roll-op", "yaw-op", "pitch-op", "knee-op", "foot-op"))
    np.testing.assert_allclose(cassie.torque_limits, np.tile([112.5, 112.5, 195.2, 195.2, 45.0], 2))
    np.testing.assert_allclose(cassie.gear_ratios, np.tile([25, 25, 16, 16, 50], 2))
    for j, lim in zip(cassie.actuated_joints, cassie.torque_limits):
        assert cassie.model.effortLimit[cassie.joint_v_index(j)] == pytest.approx(lim)
    assert cassie.springs == {}
    sdf_springs = (("knee-shin-joint", (1500.0, 0.1)), ("tarsus-spring-joint", (1250.0, 0.0)))
    assert cassie_free.springs == {f"{s}-{n}": v for s in SIDES for n, v in sdf_springs}
    assert cassie.model.nq == 23 and cassie_free.model.nq == 27
    assert set(cassie.passive_joints).isdisjoint(cassie.actuated_joints)
    assert len(cassie.q_labels) == cassie.model.nq and len(cassie.v_labels) == cassie.model.nv
    for j in cassie.actuated_joints + cassie.passive_joints:
        assert cassie.q_labels[cassie.joint_q_index(j)] == j and cassie.v_labels[cassie.joint_v_index(j)] == j
    assert len(cassie.passive_joints) + 10 + 1 == cassie.model.njoints - 1
    with pytest.raises(ValueError, match="springs"):
        load_cassie(springs="loose")
    with pytest.raises(ValueError, match="no frame"):
        cassie.frame_id("left-toe")
    with pytest.raises(ValueError, match="height"):
        cassie.standing_configuration(height=2.0)
    with pytest.raises(ValueError, match="shape"):
        cassie.loop_error(np.zeros(5))


def test_free_springs_model_matches_locked_at_zero_deflection(cassie, cassie_free):
    q = cassie.standing_configuration()
    qf = cassie_free.standing_configuration()
    for s in SIDES:
        for n in ("knee-shin-joint", "tarsus-spring-joint"):
            assert qf[cassie_free.joint_q_index(f"{s}-{n}")] == 0.0
    np.testing.assert_allclose(cassie_free.centroidal(qf)[1], cassie.centroidal(q)[1], atol=1e-9)
    np.testing.assert_allclose(cassie_free.centroidal(qf)[2], cassie.centroidal(q)[2], atol=1e-9)
    for k, p in cassie.contact_positions(q).items():
        np.testing.assert_allclose(cassie_free.contact_positions(qf)[k], p, atol=1e-9)


# ------------------------------------------------------------------------------------------ errors
def test_missing_sdf_names_the_file(tmp_path):
    path = tmp_path / "no_such_cassie.sdf"
    with pytest.raises(SdfError, match="no_such_cassie.sdf"):
        load_cassie(sdf_path=path, cache_dir=tmp_path)
    assert issubclass(SdfError, ValueError)


def test_sdf_override_by_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("SRBD_CASSIE_SDF", str(tmp_path / "elsewhere_cassie.sdf"))
    with pytest.raises(SdfError, match="elsewhere_cassie.sdf"):
        load_cassie(cache_dir=tmp_path)


def test_corrupted_sdf_names_the_file(tmp_path):
    src = find_cassie_sdf().read_text()
    bad = tmp_path / "truncated_cassie.sdf"
    bad.write_text(src[: len(src) // 2])
    with pytest.raises(SdfError, match="truncated_cassie.sdf"):
        load_cassie(sdf_path=bad, cache_dir=tmp_path)
    nomass = tmp_path / "bad_mass_cassie.sdf"
    nomass.write_text(src.replace("<mass>10.33</mass>", "<mass>ten</mass>"))
    with pytest.raises(SdfError, match="bad_mass_cassie.sdf"):
        load_cassie(sdf_path=nomass, cache_dir=tmp_path)
    nolink = tmp_path / "no_foot_cassie.sdf"
    root = ET.fromstring(src[src.index("<sdf"):])
    model = root.find("model")
    model.remove(model.find("link[@name='left-foot']"))
    for j in list(model.findall("joint")):
        if "left-foot" in (j.findtext("child"), j.findtext("parent")):
            model.remove(j)
    nolink.write_text(ET.tostring(root, encoding="unicode"))
    with pytest.raises(SdfError, match="no_foot_cassie.sdf.*left-foot"):
        load_cassie(sdf_path=nolink, cache_dir=tmp_path)


def test_urdf_cache_regenerates_when_sdf_changes(tmp_path):
    src = find_cassie_sdf()
    # keep the mesh URIs resolvable: copy the SDF next to the original's package tree is not possible,
    # so copy the whole description tree
    share = src.parents[4]
    root = tmp_path / "share"
    shutil.copytree(share / "example-robot-data" / "robots" / "cassie_description",
                    root / "example-robot-data" / "robots" / "cassie_description")
    sdf_copy = root / "example-robot-data" / "robots" / "cassie_description" / "robots" / "cassie_v2.sdf"
    cache = tmp_path / "cache"
    p1 = cached_urdf(sdf_copy, cache_dir=cache)
    assert cached_urdf(sdf_copy, cache_dir=cache) == p1
    sdf_copy.write_text(sdf_copy.read_text().replace("<mass>10.33</mass>", "<mass>10.5</mass>"))
    p2 = cached_urdf(sdf_copy, cache_dir=cache)
    assert p2 != p1 and p2.is_file()
    masses = [float(e.get("value")) for e in ET.parse(p2).getroot().iter("mass")]
    assert sum(masses) == pytest.approx(32.94 + 0.17)
    # meshes are absolute paths into the copied tree and exist
    meshes = [e.get("filename") for e in ET.parse(p2).getroot().iter("mesh")]
    assert meshes and all(m.startswith(str(root)) for m in meshes)


def test_primitive_urdf_has_no_meshes(cassie, sdf):
    urdf = ET.parse(cassie.urdf_primitive_path).getroot()
    assert not list(urdf.iter("mesh"))
    assert len(list(urdf.iter("visual"))) == len(list(urdf.iter("collision"))) > 0
    meshes = [e.get("filename") for e in ET.parse(cassie.urdf_path).getroot().iter("mesh")]
    n_visuals = sum(len(link.visuals) for link in sdf.links.values())
    assert len(meshes) == n_visuals and all(Path(m).is_absolute() and Path(m).is_file() for m in meshes)


# ----------------------------------------------------------------------------------------- PyBullet
@pytest.fixture(scope="module")
def bullet():
    p = pytest.importorskip("pybullet")
    cid = p.connect(p.DIRECT)
    yield p, cid
    p.disconnect(cid)


def _bullet_set(p, cid, robot, cassie, q):
    """Put the PyBullet robot at Pinocchio configuration ``q``; returns {link name: PyBullet index}."""
    X = pin.XYZQUATToSE3(q[:7])
    info = p.getDynamicsInfo(robot, -1, physicsClientId=cid)
    Xc = X * pin.XYZQUATToSE3(np.r_[info[3], info[4]])  # base pose = pelvis inertial (COM) frame
    p.resetBasePositionAndOrientation(robot, Xc.translation, pin.SE3ToXYZQUAT(Xc)[3:], physicsClientId=cid)
    links = {p.getBodyInfo(robot, physicsClientId=cid)[0].decode(): -1}
    for i in range(p.getNumJoints(robot, physicsClientId=cid)):
        ji = p.getJointInfo(robot, i, physicsClientId=cid)
        links[ji[12].decode()] = i
        if ji[2] == p.JOINT_REVOLUTE:
            p.resetJointState(robot, i, q[cassie.joint_q_index(ji[1].decode())], physicsClientId=cid)
        else:
            assert ji[2] == p.JOINT_FIXED
    return links


def test_mesh_urdf_loads_in_pybullet_and_pinocchio(bullet, cassie, sdf):
    p, cid = bullet
    robot = p.loadURDF(str(cassie.urdf_path), flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)
    try:
        assert len(p.getVisualShapeData(robot, physicsClientId=cid)) == len(sdf.links)
    finally:
        p.removeBody(robot, physicsClientId=cid)
    geom = pin.buildGeomFromUrdf(cassie.model, str(cassie.urdf_path), pin.GeometryType.VISUAL)
    assert geom.ngeoms == sum(len(link.visuals) for link in sdf.links.values())


@pytest.mark.parametrize("springs", ["locked", "free"])
def test_pybullet_agrees_with_pinocchio(bullet, sdf, springs):
    p, cid = bullet
    cassie = load_cassie(springs=springs)
    robot = p.loadURDF(str(cassie.urdf_primitive_path), flags=p.URDF_USE_INERTIA_FROM_FILE,
                       useFixedBase=False, physicsClientId=cid)
    try:
        n_revolute = sum(p.getJointInfo(robot, i, physicsClientId=cid)[2] == p.JOINT_REVOLUTE
                         for i in range(p.getNumJoints(robot, physicsClientId=cid)))
        assert n_revolute == cassie.model.nv - 6
        rng = np.random.default_rng(3)
        for trial in range(4):
            q = cassie.standing_configuration() if trial == 0 else _random_q(cassie.model, rng)
            links = _bullet_set(p, cid, robot, cassie, q)
            d = cassie.model.createData()
            pin.framesForwardKinematics(cassie.model, d, q)
            parts = []
            for name, idx in links.items():
                dyn = p.getDynamicsInfo(robot, idx, physicsClientId=cid)
                mass, diag, lpos, lorn = dyn[0], np.array(dyn[2]), np.array(dyn[3]), np.array(dyn[4])
                R = np.array(p.getMatrixFromQuaternion(lorn)).reshape(3, 3)
                I_local = R @ np.diag(diag) @ R.T
                if name in sdf.links:  # per-link mass and inertial vs the SDF file
                    s = sdf.links[name]
                    assert mass == pytest.approx(s.mass, abs=1e-12), name
                    np.testing.assert_allclose(lpos, s.inertial_pose.translation, atol=1e-9, err_msg=name)
                    # PyBullet diagonalizes the tensor iteratively: ~1e-7 relative
                    np.testing.assert_allclose(I_local, s.inertia, atol=1e-6 * np.abs(s.inertia).max(),
                                               err_msg=name)
                else:
                    assert mass == 0.0, name
                if idx == -1:
                    pos, orn = p.getBasePositionAndOrientation(robot, physicsClientId=cid)
                    com_w, Rw = np.array(pos), np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
                    frame = pin.XYZQUATToSE3(q[:7])
                else:
                    st = p.getLinkState(robot, idx, computeForwardKinematics=True, physicsClientId=cid)
                    com_w, Rw = np.array(st[0]), np.array(p.getMatrixFromQuaternion(st[1])).reshape(3, 3)
                    frame = pin.XYZQUATToSE3(np.r_[st[4], st[5]])
                Xp = d.oMf[cassie.frame_id(name)]  # link frame: Pinocchio vs PyBullet
                np.testing.assert_allclose(frame.translation, Xp.translation, atol=1e-6, err_msg=name)
                np.testing.assert_allclose(frame.rotation, Xp.rotation, atol=1e-6, err_msg=name)
                parts.append((mass, com_w, Rw @ np.diag(diag) @ Rw.T))
            m_b, c_b, I_b = _composite(parts)
            m, c, inertia = cassie.centroidal(q)
            assert m_b == pytest.approx(m, abs=1e-9)
            np.testing.assert_allclose(c_b, c, atol=1e-6)
            np.testing.assert_allclose(I_b, inertia, atol=1e-6)
            for key, (link, point) in cassie.contact_points.items():
                st = p.getLinkState(robot, links[link], computeForwardKinematics=True, physicsClientId=cid)
                Xl = pin.XYZQUATToSE3(np.r_[st[4], st[5]])
                np.testing.assert_allclose(Xl.act(point), cassie.contact_positions(q)[key], atol=1e-6,
                                           err_msg=key)
    finally:
        p.removeBody(robot, physicsClientId=cid)
