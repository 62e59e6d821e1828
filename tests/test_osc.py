"""OSC QP on a toy floating-base model (pinocchio's sample humanoid with a hand-to-hand loop).

Oracles: the dynamics and constraint equations recomputed with pinocchio's RNEA / frame accelerations, a
second QP solver (OSQP), finite differences of the swing trajectory, the plain contact-Jacobian transpose.
"""

import numpy as np
import pinocchio as pin
import pytest

from ocp.osc import LowLevelController, OscConfig, PointLoop, RobotSpec, make_plan, swing_trajectory

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def _toy(seed=0):
    model = pin.buildSampleModelHumanoid(True)
    model.addFrame(pin.Frame("base", 1, 0, pin.SE3.Identity(), pin.FrameType.BODY))
    rng = np.random.default_rng(seed)
    q = pin.neutral(model)
    q[7:] = rng.uniform(-0.4, 0.4, model.nq - 7)
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    # a loop between the two hands, closed at q
    fa, fb = model.getFrameId("rarm_effector_body"), model.getFrameId("larm_effector_body")
    pa = np.array([0.05, 0.0, 0.02])
    world = data.oMf[fa].act(pa)
    pb = data.oMf[fb].actInv(world)
    loop = PointLoop("hands", "rarm_effector_body", tuple(pa), "larm_effector_body", tuple(pb))
    cps = {
        "left_toe": ("lleg_effector_body", (0.1, 0.0, 0.0)),
        "left_heel": ("lleg_effector_body", (-0.1, 0.0, 0.0)),
        "right_toe": ("rleg_effector_body", (0.1, 0.0, 0.0)),
        "right_heel": ("rleg_effector_body", (-0.1, 0.0, 0.0)),
    }
    act = tuple(n for n in list(model.names)[2:])
    spec = RobotSpec(model=model, contact_points=cps, feet={"left": ("left_toe", "left_heel"),
                                                            "right": ("right_toe", "right_heel")},
                     loops=(loop,), actuated_joints=act, torque_limits=(1e4,) * len(act), base_link="base")
    # a velocity consistent with the loop and with all four contact points at rest (physical contacts)
    model2 = pin.Model(model)
    data2 = model2.createData()
    pin.computeJointJacobians(model2, data2, q)
    pin.framesForwardKinematics(model2, data2, q)
    rows = []
    for link, pt in cps.values():
        J = pin.getFrameJacobian(model2, data2, model2.getFrameId(link), LWA)
        r = data2.oMf[model2.getFrameId(link)].rotation @ np.asarray(pt)
        rows.append(J[:3] - pin.skew(r) @ J[3:])
    Ja = pin.getFrameJacobian(model2, data2, fa, LWA)
    Jb = pin.getFrameJacobian(model2, data2, fb, LWA)
    rows.append(Ja[:3] - pin.skew(world - data2.oMf[fa].translation) @ Ja[3:]
                - Jb[:3] + pin.skew(world - data2.oMf[fb].translation) @ Jb[3:])
    C = np.vstack(rows)
    null = np.linalg.svd(C)[2][np.linalg.matrix_rank(C):].T
    v = null @ rng.normal(0, 0.5, null.shape[1])
    return spec, q, v


def _check_equations(ctrl, q, v, stance_feet, tol):
    sol = ctrl.last
    model = ctrl.model
    data = model.createData()
    # dynamics: rnea(q, v, vdot) = S tau + Jc^T lam + Jl^T lam_l
    tau_id = pin.rnea(model, data, q, v, sol.vdot)
    pin.computeJointJacobians(model, data, q)
    pin.forwardKinematics(model, data, q, v, sol.vdot)
    pin.updateFramePlacements(model, data)
    Jc = np.vstack([pin.getFrameJacobian(model, data, f, LWA)[:3] for foot in stance_feet
                    for f in ctrl.foot_points(foot)])
    fa, fb = ctrl._loop_frames[0]
    Jl = pin.getFrameJacobian(model, data, fa, LWA)[:3] - pin.getFrameJacobian(model, data, fb, LWA)[:3]
    gen = ctrl.S @ sol.tau + Jc.T @ sol.contact_forces.ravel() + Jl.T @ sol.loop_forces
    assert np.max(np.abs(tau_id - gen)) < tol * max(1.0, np.max(np.abs(tau_id)))
    # contact points do not accelerate (kd_contact = 0), loop acceleration zero (kp = kd = 0)
    for foot in stance_feet:
        for f in ctrl.foot_points(foot):
            a = pin.getFrameClassicalAcceleration(model, data, f, LWA).linear
            assert np.max(np.abs(a)) < tol * 100
    aa = pin.getFrameClassicalAcceleration(model, data, fa, LWA).linear
    ab = pin.getFrameClassicalAcceleration(model, data, fb, LWA).linear
    assert np.max(np.abs(aa - ab)) < tol * 100
    return sol


@pytest.mark.parametrize("stance", ["double", "left"])
def test_kkt_satisfies_dynamics_and_constraints(stance):
    spec, q, v = _toy()
    cfg = OscConfig(kd_contact=0.0, kp_loop=0.0, kd_loop=0.0, fallback=False)  # the exact equality QP
    ctrl = LowLevelController(spec, cfg)
    plan = make_plan(stance=stance, com_height=0.5, swing_target=[0.0, 0.1, 0.1], touchdown_time=0.3)
    ctrl.update(0.0, q, v, plan)
    assert ctrl.last.path.startswith("kkt")
    feet = ["left", "right"] if stance == "double" else ["left"]
    _check_equations(ctrl, q, v, feet, 1e-9)


@pytest.mark.parametrize("iterations,path", [(0, "clarabel"), (40, "active-set")])
def test_inequality_path_matches_osqp_and_respects_cone(iterations, path):
    osqp = pytest.importorskip("osqp")
    import scipy.sparse as sp

    spec, q, v = _toy(1)
    cfg = OscConfig(kd_contact=0.0, kp_loop=0.0, kd_loop=0.0, friction=0.3, min_normal_force=5.0,
                    active_set_iterations=iterations)
    ctrl = LowLevelController(spec, cfg)
    # a strong lateral CoM demand forces the unconstrained optimum out of the friction pyramid
    plan = make_plan(stance="double", com_height=0.3, com_xy=[0.5, 0.5])
    ctrl.update(0.0, q, v, plan)
    sol = ctrl.last
    assert sol.path == path
    f = sol.contact_forces
    mu = 0.3 / np.sqrt(2)
    assert np.all(f[:, 2] >= 5.0 - 1e-5)
    assert np.all(np.abs(f[:, :2]) <= mu * f[:, 2:3] + 1e-4)
    _check_equations(ctrl, q, v, ["left", "right"], 1e-6)
    # same QP with OSQP, rebuilt from the controller's own pieces through a recording hook
    captured = {}
    orig = ctrl.qp._clarabel

    def spy(H, g, A, b, n, nv, nc, nl, na, *rest):
        captured.update(H=H, g=g, A=A, b=b, n=n, nv=nv, nc=nc, nl=nl, na=na)
        return orig(H, g, A, b, n, nv, nc, nl, na, *rest)

    ctrl.qp._clarabel = spy
    ctrl.qp.config = OscConfig(**{**cfg.__dict__, "active_set_iterations": 0})
    ctrl.update(0.0, q, v, plan)
    ctrl.qp.config = cfg
    ctrl.update(0.0, q, v, plan)
    c = captured
    k = c["nc"] // 3
    rows, lo, hi = [c["A"]], [c["b"]], [c["b"]]
    for j in range(k):
        for ax in (0, 1):
            for sgn in (1, -1):
                r = np.zeros(c["n"])
                r[c["nv"] + 3 * j + ax] = sgn
                r[c["nv"] + 3 * j + 2] = -mu
                rows.append(r[None])
                lo.append([-np.inf])
                hi.append([0.0])
        r = np.zeros(c["n"])
        r[c["nv"] + 3 * j + 2] = 1.0
        rows.append(r[None])
        lo.append([5.0])
        hi.append([np.inf])
    Aq = sp.csc_matrix(np.vstack(rows))
    solver = osqp.OSQP()
    solver.setup(sp.csc_matrix(np.triu(c["H"])), c["g"], Aq, np.concatenate(lo), np.concatenate(hi),
                 verbose=False, eps_abs=1e-10, eps_rel=1e-10, max_iter=200000, polishing=True)
    res = solver.solve()
    z_ref = res.x
    last = ctrl.last
    z = np.concatenate([last.vdot, last.contact_forces.ravel(), last.loop_forces, last.tau])
    cost = lambda x: 0.5 * x @ c["H"] @ x + c["g"] @ x  # noqa: E731
    assert cost(z) <= cost(z_ref) + 1e-5 * abs(cost(z_ref)) + 1e-6
    assert np.allclose(z[c["nv"]:c["nv"] + c["nc"]], z_ref[c["nv"]:c["nv"] + c["nc"]], atol=1e-2)


def test_second_order_cone_path():
    spec, q, v = _toy(1)
    cfg = OscConfig(kd_contact=0.0, kp_loop=0.0, kd_loop=0.0, friction=0.3, min_normal_force=5.0, cone="soc")
    ctrl = LowLevelController(spec, cfg)
    ctrl.update(0.0, q, v, make_plan(stance="double", com_height=0.3, com_xy=[0.5, 0.5]))
    sol = ctrl.last
    assert sol.path == "clarabel"
    f = sol.contact_forces
    assert np.all(np.linalg.norm(f[:, :2], axis=1) <= 0.3 * f[:, 2] + 1e-5)
    assert np.all(f[:, 2] >= 5.0 - 1e-5)
    _check_equations(ctrl, q, v, ["left", "right"], 1e-6)


@pytest.mark.parametrize("stance", ["double", "right"])
def test_analytic_constraint_basis_equals_svd(stance):
    spec, q, v = _toy(3)
    plan = make_plan(stance=stance, com_height=0.5, swing_target=[0.0, 0.1, 0.1], touchdown_time=0.3)
    sols = []
    for basis in ("svd", "analytic"):
        ctrl = LowLevelController(spec, OscConfig(constraint_basis=basis, fallback=False))
        ctrl.update(0.0, q, v, plan)
        sols.append(ctrl.last)
    assert np.allclose(sols[0].vdot, sols[1].vdot, atol=1e-8)
    assert np.allclose(sols[0].tau, sols[1].tau, atol=1e-7)


def test_stance_torques_equal_jacobian_transpose_without_loops():
    spec, q, v = _toy(2)
    ctrl = LowLevelController(spec)
    ctrl.compute_terms(q, v)
    f = np.array([10.0, -5.0, 150.0])
    idx, tau = ctrl.stance_torques("left", f)
    pts = ctrl.foot_points("left")
    J = np.vstack([pin.getFrameJacobian(ctrl.model, ctrl.data, p, LWA)[:3] for p in pts])
    fp = np.concatenate([f / 2, f / 2])  # minimum-norm split of a pure force over two points
    ref = -(J.T @ fp)[ctrl.act_v[idx]]
    assert np.allclose(tau, ref, atol=1e-9)


def test_swing_trajectory_endpoints_and_derivatives():
    p0, p1 = np.array([0.0, 0.1, 0.0]), np.array([0.2, 0.15, 0.03])
    t0, t1, apex = 1.0, 1.4, 0.1
    pos, vel, acc = swing_trajectory(p0, p1, t0, t1, t0, apex)
    assert np.allclose(pos, p0) and np.allclose(vel, 0) and np.allclose(acc, 0)
    pos, vel, _ = swing_trajectory(p0, p1, t0, t1, t1 - 1e-12, apex)
    assert np.allclose(pos, p1, atol=1e-9) and np.allclose(vel, 0, atol=1e-6)
    mid = swing_trajectory(p0, p1, t0, t1, 1.2, apex)[0]
    assert mid[2] == pytest.approx((p0[2] + p1[2]) / 2 + apex)
    eps = 1e-6
    for t in (1.05, 1.17, 1.33):
        p_plus, v_plus, _ = swing_trajectory(p0, p1, t0, t1, t + eps, apex)
        p_minus, v_minus, _ = swing_trajectory(p0, p1, t0, t1, t - eps, apex)
        _, vel, acc = swing_trajectory(p0, p1, t0, t1, t, apex)
        assert np.allclose((p_plus - p_minus) / (2 * eps), vel, atol=1e-6)
        assert np.allclose((v_plus - v_minus) / (2 * eps), acc, atol=1e-4)
    for speed in (0.3, 1.0):  # past t1 the point descends at down_speed below the target
        late, late_vel, _ = swing_trajectory(p0, p1, t0, t1, 1.5, apex, down_speed=speed)
        assert late[2] == pytest.approx(p1[2] - 0.1 * speed) and late_vel[2] == pytest.approx(-speed)
        assert np.allclose(late[:2], p1[:2])


def test_config_validation():
    with pytest.raises(ValueError, match="stance_force"):
        OscConfig(stance_force="magic")
    with pytest.raises(ValueError, match="cone"):
        OscConfig(cone="box")
    with pytest.raises(ValueError, match="kp_com"):
        OscConfig(kp_com=-1.0)


def test_impact_invariant_projection_removes_impact_directions():
    spec, q, v = _toy(4)
    ctrl = LowLevelController(spec, OscConfig(impact_invariant=True, impact_window=0.05, fallback=False))
    plan = make_plan(stance="left", com_height=0.5, swing_target=[0.0, 0.1, 0.0], touchdown_time=0.3)
    ctrl.update(0.29, q, v, plan)  # inside the window
    err, proj = ctrl.last_projection
    Jst = np.vstack([d[1] for d in ctrl._dterms])
    Bt = Jst @ ctrl._impact_B
    assert len(err) > Bt.shape[1]  # stacked tasks: more rows than impulse directions
    # the projected error has no component an impulse can produce, and projecting again changes nothing
    assert np.allclose(Bt.T @ proj, 0.0, atol=1e-8)
    assert np.allclose(proj - Bt @ np.linalg.lstsq(Bt, proj, rcond=1e-8)[0], proj, atol=1e-8)
    # a pure impact-induced error is removed entirely
    impulse = np.random.default_rng(0).normal(size=Bt.shape[1])
    e2 = Bt @ impulse
    assert np.allclose(e2 - Bt @ np.linalg.lstsq(Bt, e2, rcond=1e-8)[0], 0.0, atol=1e-9)
    # outside the window nothing is projected
    ctrl.update(0.2, q, v, plan)
    assert ctrl._impact_B is None


def test_jacobian_mode_fixes_the_stance_leg_torques():
    spec, q, v = _toy(5)
    ctrl = LowLevelController(spec, OscConfig(stance_force="jacobian", fallback=False))
    f = np.array([5.0, -3.0, 200.0])
    plan = make_plan(stance="left", force=f, moment=np.zeros(3), com_height=0.5,
                     swing_target=[0.0, 0.1, 0.1], touchdown_time=0.3)
    ctrl.update(0.0, q, v, plan)
    idx, tau_j = ctrl.stance_torques("left", f, np.zeros(3))
    assert len(idx) > 0
    assert np.allclose(ctrl.last.tau[idx], tau_j, atol=1e-8)
    # the other joints are free: they differ from the jacobian map's zero
    other = np.setdiff1d(np.arange(len(ctrl.act_v)), idx)
    assert np.max(np.abs(ctrl.last.tau[other])) > 1e-3
