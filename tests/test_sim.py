"""sim: PyBullet Cassie vs Pinocchio, loops, contacts, falls, logging, depth camera, terrains."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from perception.camera import PinholeCamera
from sim import CassieSim, SimConfig, Terrain, TickLogger, read_log
from sim.mapping import pose_matrix


@pytest.fixture(scope="module")
def sim():
    s = CassieSim(Terrain.flat())
    yield s
    s.close()


def _random_q(sim, rng):
    m = sim.model
    q = sim.default_configuration()
    for j in range(2, m.njoints):
        iq = m.joints[j].idx_q
        lo, hi = max(m.lowerPositionLimit[iq], -2.0), min(m.upperPositionLimit[iq], 2.0)
        q[iq] = rng.uniform(lo, hi)
    q[:3] = rng.normal(size=3)
    q[3:7] = pin.Quaternion(pin.exp3(rng.normal(size=3))).coeffs()
    return q


def _bullet_links(sim):
    """Per PyBullet link (base first): (name, mass, COM world (3,), link frame pose (4, 4), link velocity)."""
    p, body = sim.p, sim.robot
    out = []
    pos, orn = p.getBasePositionAndOrientation(body)
    lin, ang = p.getBaseVelocity(body)
    T = pose_matrix(pos, orn) @ sim.map.base_com_from_link
    out.append(("base", p.getDynamicsInfo(body, -1)[0], np.array(pos), T, None))
    for i in range(p.getNumJoints(body)):
        ls = p.getLinkState(body, i, computeLinkVelocity=True, computeForwardKinematics=True)
        name = p.getJointInfo(body, i)[12].decode()
        out.append((name, p.getDynamicsInfo(body, i)[0], np.array(ls[0]), pose_matrix(ls[4], ls[5]),
                    (np.array(ls[6]), np.array(ls[7]))))
    return out


def test_mass_com_and_link_poses_agree_with_pinocchio(sim):
    rng = np.random.default_rng(0)
    m, d = sim.model, sim.model.createData()
    for _ in range(5):
        q = _random_q(sim, rng)
        v = rng.normal(size=m.nv)
        sim.map.write(q, v)
        links = _bullet_links(sim)
        mass = sum(lk[1] for lk in links)
        assert mass == pytest.approx(pin.computeTotalMass(m), rel=1e-9)
        com = sum(lk[1] * lk[2] for lk in links) / mass
        np.testing.assert_allclose(com, pin.centerOfMass(m, d, q), atol=1e-6)
        pin.forwardKinematics(m, d, q, v)
        pin.updateFramePlacements(m, d)
        for name, _, _, T, vel in links[1:]:
            fid = m.getFrameId(name)
            np.testing.assert_allclose(T[:3, 3], d.oMf[fid].translation, atol=1e-6, err_msg=name)
            np.testing.assert_allclose(T[:3, :3], d.oMf[fid].rotation, atol=1e-6, err_msg=name)
            # PyBullet's link velocity is that of the link COM; Pinocchio's at the frame origin
            tw = pin.getFrameVelocity(m, d, fid, pin.LOCAL_WORLD_ALIGNED)
            com_l = links[[lk[0] for lk in links].index(name)][2]
            v_com = tw.linear + np.cross(tw.angular, com_l - T[:3, 3])
            np.testing.assert_allclose(vel[1], tw.angular, atol=1e-5, err_msg=name)
            np.testing.assert_allclose(vel[0], v_com, atol=1e-5, err_msg=name)
        # foot contact points: PyBullet link frames vs Pinocchio
        for _, (link, point) in sim.cassie.contact_points.items():
            T = [lk[3] for lk in links if lk[0] == link][0]
            np.testing.assert_allclose(T[:3, :3] @ point + T[:3, 3], sim.cassie.point_world(q, link, point),
                                       atol=1e-6)


def test_primitive_and_mesh_urdfs_have_the_same_dynamics(sim):
    """The sim loads the collision-primitive URDF (fast rendering); its dynamics must equal the mesh one's."""
    import pybullet as pb

    other = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(sim.cassie.urdf_path), flags=pb.URDF_USE_INERTIA_FROM_FILE,
                           physicsClientId=other)
        n = sim.p.getNumJoints(sim.robot)
        assert pb.getNumJoints(body, physicsClientId=other) == n
        for i in range(-1, n):
            # mass, local inertia diagonal, inertial position and orientation (friction is set by the sim)
            a = [sim.p.getDynamicsInfo(sim.robot, i)[k] for k in (0, 2, 3, 4)]
            b = [pb.getDynamicsInfo(body, i, physicsClientId=other)[k] for k in (0, 2, 3, 4)]
            np.testing.assert_allclose(np.hstack([np.ravel(x) for x in a]),
                                       np.hstack([np.ravel(x) for x in b]), atol=1e-12)
            if i >= 0:
                ja, jb = sim.p.getJointInfo(sim.robot, i), pb.getJointInfo(body, i, physicsClientId=other)
                assert ja[1:3] == jb[1:3] and ja[8:10] == jb[8:10] and ja[13:16] == jb[13:16]
    finally:
        pb.disconnect(other)
    assert sim.describe()["mass"] == pytest.approx(32.94, abs=0.01)


def test_state_round_trip(sim):
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = _random_q(sim, rng)
        v = rng.normal(size=sim.model.nv)
        sim.reset(q, v)
        q2, v2 = sim.state()
        np.testing.assert_allclose(q2[:3], q[:3], atol=1e-9)
        # quaternion up to sign
        assert min(np.abs(q2[3:7] - q[3:7]).max(), np.abs(q2[3:7] + q[3:7]).max()) < 1e-9
        np.testing.assert_allclose(q2[7:], q[7:], atol=1e-9)
        np.testing.assert_allclose(v2, v, atol=1e-9)


def test_srbd_state_matches_pinocchio(sim):
    rng = np.random.default_rng(2)
    q = _random_q(sim, rng)
    v = rng.normal(size=sim.model.nv)
    sim.reset(q, v)
    x = sim.srbd_state()
    d = sim.model.createData()
    np.testing.assert_allclose(x[0:3], pin.centerOfMass(sim.model, d, q, v), atol=1e-9)
    np.testing.assert_allclose(x[6:9], d.vcom[0], atol=1e-9)
    R = pin.Quaternion(q[3:7]).toRotationMatrix()
    roll, pitch, yaw = x[3:6]
    axes = (((1, 0, 0), roll), ((0, 1, 0), pitch), ((0, 0, 1), yaw))
    Rx, Ry, Rz = (pin.exp3(np.array(a, dtype=float) * s) for a, s in axes)
    np.testing.assert_allclose(Rz @ Ry @ Rx, R, atol=1e-9)
    np.testing.assert_allclose(x[9:12], R @ v[3:6], atol=1e-9)


def test_hanging_fixed_base_keeps_loops_closed_and_limits():
    with CassieSim(Terrain.flat(), config=SimConfig(fixed_base=True)) as s:
        q0 = s.default_configuration()
        q0[2] += 0.3
        s.reset(q0)
        m = s.model
        lo, hi = m.lowerPositionLimit[7:], m.upperPositionLimit[7:]
        worst_loop, worst_limit = 0.0, 0.0
        for _ in range(4000):  # 2 s at 2 kHz
            s.step(np.zeros(10))
            q, v = s.state()
            assert np.all(np.isfinite(q)) and np.all(np.isfinite(v))
            worst_loop = max(worst_loop, s.loop_errors().max())
            worst_limit = max(worst_limit, np.max(np.maximum(lo - q[7:], q[7:] - hi)))
        assert worst_loop < 1e-4
        # PyBullet's joint limits are soft (error reduction): swinging feet overshoot by ~0.012 rad
        assert worst_limit < 0.02
        np.testing.assert_allclose(q[:3], q0[:3], atol=1e-9)  # base held
        assert s.cassie.loop_error(q).max() < 1e-4  # Pinocchio agrees on the closure


def test_drop_falls_contacts_and_logs(tmp_path):
    log = TickLogger(tmp_path / "log", chunk_ticks=500)
    with CassieSim(Terrain.flat(), logger=log) as s:
        q0 = s.default_configuration()
        q0[2] += 0.05
        s.reset(q0)
        assert not s.contact_forces()["left"].in_contact
        n = 0
        saw_contact = False
        worst_loop = 0.0
        while not s.fallen and n < 4000:
            s.step(np.zeros(10))
            n += 1
            worst_loop = max(worst_loop, s.loop_errors().max())
            c = s.contact_forces()
            saw_contact |= c["left"].in_contact and c["right"].in_contact
        assert s.fallen and "pelvis" in s.fall_reason
        assert worst_loop < 1e-4  # through the impact (measured 3e-5 m)
        assert saw_contact
        kinds = [(e.foot, e.kind) for e in s.events]
        assert ("left", "touchdown") in kinds and ("right", "touchdown") in kinds
        # first touchdown after ~ free fall time of 5 cm
        first = min(e.time for e in s.events if e.kind == "touchdown")
        assert abs(first - np.sqrt(2 * 0.05 / 9.81)) < 0.01
        # logger flushed at the fall: the file already holds every tick
        data = read_log(tmp_path / "log")
        assert len(data["t"]) == n
        np.testing.assert_allclose(data["t"], s.dt * np.arange(1, n + 1))
        assert data["q"].shape == (n, s.model.nq) and data["force"].shape == (n, 2, 3)
        assert data["fallen"][-1] == 1.0 and data["fallen"][:-1].max() == 0.0


def test_srbd_derivative_against_finite_differences(sim):
    """Force-based CoM acceleration equals the CoM-velocity difference (momentum balance incl. friction and a
    push), and ẋ matches finite differences of x."""
    q0 = sim.default_configuration()
    q0[2] += 0.01
    v0 = np.zeros(sim.model.nv)
    v0[0] = 0.5  # sliding touchdown: friction forces appear
    sim.reset(q0, v0)
    rng = np.random.default_rng(3)
    xs, xds_force, xds_diff = [sim.srbd_state()], [], []
    for k in range(600):
        if k == 300:
            sim.apply_push([40.0, -30.0, 0.0], 0.05)
        sim.step(rng.uniform(-5, 5, size=10))
        xs.append(sim.srbd_state())
        xds_force.append(sim.srbd_state_derivative("force"))
        xds_diff.append(sim.srbd_state_derivative("difference"))
    xs, xf, xd = np.array(xs), np.array(xds_force), np.array(xds_diff)
    contact_rows = np.abs(xf[:, 6:9] + [0, 0, 9.81]).max(axis=1) > 1.0
    assert contact_rows.sum() > 100
    np.testing.assert_allclose(xf[:, 6:9], xd[:, 6:9], atol=0.02 * np.abs(xd[:, 6:9]).max())
    fd = np.diff(xs, axis=0) / sim.dt
    scale = np.abs(fd).max(axis=0) + 1e-3
    err = np.abs(fd - xf) / scale
    assert np.median(err[:, 0:6]) < 0.01
    np.testing.assert_allclose(fd[:, 6:12], xd[:, 6:12], atol=1e-9)


def test_torque_clipping_reported(sim):
    sim.reset()
    tau = np.zeros(10)
    tau[3] = 1e4
    sim.step(tau)
    assert sim.last_clipped[3] and sim.last_clipped.sum() == 1
    assert sim.applied_torques[3] == pytest.approx(sim.torque_limits[3])
    assert sim.clip_count == 1
    with pytest.raises(ValueError):
        sim.step(np.zeros(9))
    with pytest.raises(ValueError):
        sim.step(np.full(10, np.nan))


def test_depth_image_reads_box_height():
    h = 0.12
    terrain = Terrain(boxes=np.array([[0.55, 1.05, -0.4, 0.4, h]]), name="box")
    cam = PinholeCamera.from_fov(64, 48, 60.0, near=0.05, far=5.0)
    with CassieSim(terrain, config=SimConfig(camera=cam)) as s:
        q = s.default_configuration()
        q[0] -= 0.3
        s.reset(q)
        frame = s.depth_image()
        assert frame.depth.shape == (48, 64)
        pts = cam.deproject(frame.depth)
        T = frame.world_from_camera
        np.testing.assert_allclose(T, s.pelvis_pose() @ s.config.camera_extrinsics.matrix())
        world = pts @ T[:3, :3].T + T[:3, 3]
        hit = frame.depth.ravel() < cam.far * 0.999
        x, y, z = world[hit].T
        on_top = (x > 0.6) & (x < 1.0) & (np.abs(y) < 0.35) & (z > 0.5 * h)
        assert on_top.sum() > 30
        assert np.median(np.abs(z[on_top] - h)) < 1e-3  # measured ~1e-7 m
        ground = (z < 0.5 * h) & ((x < 0.5) | (x > 1.1)) & (x > 0.2)
        assert ground.sum() > 30
        assert np.median(np.abs(z[ground])) < 1e-3
        # every hit point agrees with the terrain's ground truth, except edges and the robot itself
        err = np.abs(z - terrain.height(x, y))
        assert np.mean(err < 0.005) > 0.9


def test_terrain_height_matches_pybullet_ray_casts():
    terrains = [Terrain.steps((0.05, 0.10, -0.05)), Terrain.potholes(seed=4, depth=0.06),
                Terrain.random_blocks(seed=5, max_height=0.08)]
    rng = np.random.default_rng(6)
    for terrain in terrains:
        with CassieSim(terrain) as s:
            xy = np.column_stack([rng.uniform(-1.0, 6.0, 300), rng.uniform(-0.9, 0.9, 300)])
            src = np.column_stack([xy, np.full(300, 2.0)])
            dst = np.column_stack([xy, np.full(300, -2.0)])
            hits = s.p.rayTestBatch(src.tolist(), dst.tolist())
            z_ray = np.array([hit[3][2] if hit[0] in s._terrain_bodies else np.nan for hit in hits])
            b = terrain.boxes
            near_edge = np.zeros(len(xy), dtype=bool)
            for col, lo, hi in ((0, 0, 1), (1, 2, 3)):  # within 2 mm of a box side: float32 edges
                dist = np.minimum(np.abs(xy[:, [col]] - b[:, lo]), np.abs(xy[:, [col]] - b[:, hi]))
                near_edge |= (dist < 2e-3).any(axis=1) if len(b) else False
            keep = np.isfinite(z_ray) & ~near_edge
            assert keep.mean() > 0.9, terrain.name  # the robot stands at the origin and hides a few rays
            np.testing.assert_allclose(terrain.height(xy[keep, 0], xy[keep, 1]), z_ray[keep], atol=1e-4,
                                       err_msg=terrain.name)


def test_terrain_factories_and_validation():
    t = Terrain.steps((0.05, 0.1), start=1.0, length=0.5)
    np.testing.assert_allclose(t.height([0.5, 1.2, 1.7, 5.0], 0.0), [0.0, 0.05, 0.1, 0.1])
    p = Terrain.potholes(holes=[(2.0, 0.0, 0.2, 0.2)], depth=0.05)
    np.testing.assert_allclose(p.height([2.0, 1.5, 2.0], [0.0, 0.0, 0.5]), [-0.05, 0.0, 0.0])
    # the recorded holes agree with the boxes' ground: a point is in a hole where the ground is the floor
    rng = np.random.default_rng(0)
    q = Terrain.potholes(seed=3, depth=0.05)
    xs, ys = rng.uniform(0.0, 8.0, 400), rng.uniform(-0.9, 0.9, 400)
    floor = q.height(xs, ys) < -0.025
    assert floor.any() and not floor.all()
    assert [q.in_hole(x, y) for x, y in zip(xs, ys)] == list(floor)
    assert not Terrain.flat().in_hole(0.0, 0.0)
    assert np.shape(Terrain.flat().height(np.zeros((3, 4)), 0.0)) == (3, 4)
    a, b = Terrain.random_blocks(seed=1), Terrain.random_blocks(seed=1)
    np.testing.assert_array_equal(a.boxes, b.boxes)
    with pytest.raises(ValueError):
        Terrain(boxes=np.array([[1.0, 0.0, 0.0, 1.0, 0.1]]))
    with pytest.raises(ValueError):
        Terrain.make("lava")
    np.testing.assert_array_equal(Terrain.make("random_blocks", seed=1).boxes, a.boxes)
    with pytest.raises(ValueError):
        SimConfig(springs="loose")
    with pytest.raises(ValueError):
        SimConfig(fall_height=-1.0)


def test_logger_keeps_complete_chunks_when_interrupted(tmp_path):
    log = TickLogger(tmp_path / "l", chunk_ticks=3, compress=True)
    for k in range(7):
        log.record(t=k * 0.1, q=np.full(4, k))
    data = read_log(tmp_path / "l")  # not closed: the two complete chunks are on disk
    np.testing.assert_allclose(data["t"], 0.1 * np.arange(6))
    log.close()
    data = read_log(tmp_path / "l")
    assert data["q"].shape == (7, 4) and data["q"][-1, 0] == 6
    only_t = read_log(tmp_path / "l", names=("t", "absent"))
    assert list(only_t) == ["t"] and np.array_equal(only_t["t"], data["t"])
    with pytest.raises(ValueError):
        TickLogger(tmp_path / "y", chunk_ticks=0)
    other = TickLogger(tmp_path / "x")
    other.record(t=0.0)
    with pytest.raises(ValueError):
        other.record(t=0.1, extra=1.0)


def test_free_springs_load_and_hang():
    with CassieSim(Terrain.flat(), config=SimConfig(springs="free", fixed_base=True)) as s:
        assert len(s.spring_joints) == 4
        q0 = s.default_configuration()
        q0[2] += 0.3
        s.reset(q0)
        for _ in range(400):
            s.step(np.zeros(10))
        q, v = s.state()
        assert np.all(np.isfinite(q)) and s.loop_errors().max() < 1e-3


def test_gif_recorder(sim, tmp_path):
    import imageio.v2 as imageio

    from sim.video import GifRecorder

    sim.reset()
    rec = GifRecorder(sim, fps=20, width=80, height=60)
    for _ in range(200):  # 0.1 s
        sim.step(np.zeros(10))
        rec.capture()
    assert len(rec.frames) == 2
    frames = imageio.mimread(rec.save(tmp_path / "a.gif"))
    assert len(frames) == 2 and frames[0].shape[:2] == (60, 80)


def test_benchmark_reports_rates():
    from sim.benchmark import sim_rate

    r = sim_rate(0.05, camera_every=0.01)
    assert r["steps"] == 100 and r["steps_per_s"] > 0 and r["frames"] == 5

