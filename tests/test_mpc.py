"""Collocation MPC (issue 5): checked against a second solver, KKT conditions, the transcribed dynamics
recomputed in numpy from ``SrbdModel.linearize``, the constraint sets, closed loop on the nonlinear SRBD."""

import dataclasses

import numpy as np
import pytest

import ocp
from ocp import GaitSchedule, MpcConfig, SrbdMpc
from srbd import SrbdModel

G = 9.81


@pytest.fixture(scope="module")
def params(cassie_rounded_params):
    return cassie_rounded_params


@pytest.fixture(scope="module")
def model(params):
    return SrbdModel(params)


@pytest.fixture(scope="module")
def mpc_soc(model):
    return SrbdMpc(model, MpcConfig())


@pytest.fixture(scope="module")
def mpc_pyr(model):
    return SrbdMpc(model, MpcConfig(cone="pyramid"))


@pytest.fixture(scope="module")
def mpc_osqp(model):
    return SrbdMpc(model, MpcConfig(cone="pyramid"), solver="osqp")


def perturbed_state(model, rng, scale=1.0):
    x0, _, _ = model.nominal("left")
    x0 = x0 + scale * np.concatenate([rng.normal(0, 0.01, 3), rng.normal(0, 0.02, 3), rng.normal(0, 0.1, 3),
                                      rng.normal(0, 0.1, 3)])
    return x0


def random_residuals(rng, scale=0.05):
    return rng.normal(0, scale, (12, 15)), rng.normal(0, scale * 1e-2, (12, 5)), rng.normal(0, scale, 12)


def physical_defects(model, config, sol, residuals=None):
    """Trapezoidal defects (T×12) of the returned plan, recomputed from the numpy linearization."""
    K = config.knots_per_mode
    xs = np.vstack([sol.x0, sol.x])
    h = np.diff(np.concatenate([[0.0], sol.knot_times]))
    out = []
    for t in range(len(sol.u)):
        i = t // K
        a, b_mat, c = (np.array(v) for v in model.linearize(sol.stances[i]))
        if residuals is not None:
            a, b_mat, c = a + residuals[0], b_mat + residuals[1], c + residuals[2]
        r = sol.footholds[i]
        f0 = a @ np.concatenate([xs[t], r]) + b_mat @ sol.u[t] + c
        f1 = a @ np.concatenate([xs[t + 1], r]) + b_mat @ sol.u[t] + c
        out.append(xs[t + 1] - xs[t] - 0.5 * h[t] * (f0 + f1))
    return np.array(out)


# ---------------------------------------------------------------------------------------------------------
def test_gait_schedule():
    gait = GaitSchedule(mode_duration=0.35, knots_per_mode=5, n_modes=3)
    plan = gait.plan(0.1, "right")
    assert plan.stances == ("right", "left", "right")
    np.testing.assert_allclose(plan.h[:5], 0.05)
    np.testing.assert_allclose(plan.h[5:], 0.07)
    assert plan.touchdown_time == pytest.approx(0.25)
    np.testing.assert_allclose(plan.knot_times[-1], 0.25 + 0.7)
    np.testing.assert_allclose(plan.mode_start, [-0.1, 0.25, 0.6])
    late = gait.plan(0.5, "left")  # foot late: the current mode keeps min_remaining
    assert late.touchdown_time == pytest.approx(gait.min_remaining)
    with pytest.raises(ValueError):
        gait.plan(-0.1, "left")
    with pytest.raises(ValueError):
        GaitSchedule(n_modes=1)


def test_clarabel_and_osqp_agree_and_kkt(model, mpc_pyr, mpc_osqp):
    rng = np.random.default_rng(0)
    for trial in range(3):
        x0 = perturbed_state(model, rng)
        res = random_residuals(rng)
        kwargs = dict(phase=0.05 * trial, velocity=(0.4, 0.05), residuals=res)
        a = mpc_pyr.solve(x0, **kwargs)
        b = mpc_osqp.solve(x0, **kwargs)
        assert a.status == "solved" and b.status in ("solved", "solved_inaccurate")
        data = mpc_pyr.qp_data()
        w_a, w_b = a.info["w"], b.info["w"]
        assert data.objective(w_a) == pytest.approx(data.objective(w_b), rel=1e-5, abs=1e-5)
        assert np.abs(w_a - w_b).max() < 1e-3
        np.testing.assert_allclose(a.u, b.u, atol=0.5)  # newtons, out of ~320
        np.testing.assert_allclose(a.footholds, b.footholds, atol=1e-3)
        # KKT of the Clarabel solution: Pw + q + Aᵀz = 0, s = b − Aw ∈ K, z ∈ K*, sᵀz = 0
        z = a.info["y"]
        p_full = data.P + data.P.T - np.diag(data.P.diagonal())
        stationarity = p_full @ w_a + data.q + data.A.T @ z
        assert np.abs(stationarity).max() < 1e-5
        assert data.cone_violation(w_a) < 1e-6
        s = data.b - data.A @ w_a
        assert abs(s @ z) < 1e-7 * max(1.0, abs(a.objective))  # the duality gap, at Clarabel tol
        n_zero = data.cones[0][1]
        n_nonneg = data.cones[1][1]
        assert z[n_zero : n_zero + n_nonneg].min() > -1e-8


def test_standing(model, params, mpc_soc):
    """From rest at the nominal pose with no command: the forces carry the weight, nothing moves forward,
    the sway is caught by the next step (single stance only) and the next foot lands at its nominal offset
    from where the CoM comes to rest."""
    x0, _, _ = model.nominal("left")
    sol = mpc_soc.solve(x0)
    assert sol.ok
    h = np.diff(np.concatenate([[0.0], sol.knot_times]))
    mean_fz = (sol.u[:, 2] * h).sum() / h.sum()
    assert mean_fz == pytest.approx(params.mass * G, rel=0.02)
    np.testing.assert_allclose(sol.x[:, 6], 0.0, atol=1e-4)  # no forward velocity
    np.testing.assert_allclose(sol.x[:, 0], 0.0, atol=1e-4)
    assert np.abs(sol.x[-1, 6:12]).max() < 0.1  # at rest again at the end of the horizon
    assert np.abs(sol.x[:, 3:6]).max() < 0.02  # level
    assert np.abs(sol.x[:, 2] - params.com[2]).max() < 0.04
    np.testing.assert_allclose(sol.footholds[0], params.feet[0])
    offset = sol.footholds[1] - sol.x[-1, 0:3]
    np.testing.assert_allclose(offset, params.feet[1] - params.com, atol=0.03)
    assert sol.swing_target is not None and sol.touchdown_time == pytest.approx(0.35)


def test_forward_velocity_moves_foothold_forward(model):
    """Without the foothold regularizer (pure eq 6), the dynamics alone put the next foot further forward
    for a forward command."""
    mpc = SrbdMpc(model, MpcConfig(foothold_weight=0.0))
    x0, _, _ = model.nominal("left")
    still = mpc.solve(x0, velocity=(0.0, 0.0))
    fwd = mpc.solve(x0, velocity=(0.5, 0.0))
    moving = x0.copy()
    moving[6] = 0.5
    fwd_moving = mpc.solve(moving, velocity=(0.5, 0.0))
    assert still.ok and fwd.ok and fwd_moving.ok
    assert fwd.footholds[1, 0] > still.footholds[1, 0] + 0.02
    assert fwd_moving.footholds[1, 0] > still.footholds[1, 0] + 0.05
    assert fwd.x[-1, 6] > 0.3


@pytest.mark.parametrize("cone", ["soc", "pyramid"])
def test_reach_box_and_friction_cone_hold(model, params, cone):
    config = MpcConfig(cone=cone, mu=0.3, n_modes=3)
    mpc = SrbdMpc(model, config)
    rng = np.random.default_rng(1)
    x0 = perturbed_state(model, rng, scale=0.5)
    x0[6] = -0.2  # backwards, commanded 1 m/s forwards on low friction: the cone binds
    sol = mpc.solve(x0, phase=0.12, velocity=(1.0, 0.0), ground_height=lambda x, y: 0.02 * x)
    assert sol.ok
    f = sol.u[:, :3]
    tol = 1e-5 * params.weight
    if cone == "soc":
        margin = config.mu * f[:, 2] - np.linalg.norm(f[:, :2], axis=1)
    else:
        mp = config.mu / np.sqrt(2)
        margin = np.minimum(mp * f[:, 2] - np.abs(f[:, 0]), mp * f[:, 2] - np.abs(f[:, 1]))
    assert margin.min() > -tol
    assert margin.min() < 1e-2 * params.weight  # the cone is active somewhere: the check is not vacuous
    assert f[:, 2].min() > config.fz_min - tol and f[:, 2].max() < config.fz_max + tol
    assert np.abs(sol.u[:, 3]).max() <= config.tau_max[0] + 1e-4
    K = config.knots_per_mode
    for i in range(1, config.n_modes):
        stance = sol.stances[i]
        offset = params.feet[0 if stance == "left" else 1] - params.com
        lo = offset + np.array(config.reach_lower)
        hi = offset + np.array(config.reach_upper)
        if stance == "right":
            lo[1], hi[1] = offset[1] - config.reach_upper[1], offset[1] - config.reach_lower[1]
        for k in (i * K, (i + 1) * K):
            rel = sol.footholds[i] - sol.x[k - 1, 0:3]
            assert np.all(rel >= lo - 1e-6) and np.all(rel <= hi + 1e-6)
        assert sol.footholds[i, 2] == pytest.approx(0.02 * sol.footholds[i, 0], abs=0.02)


def test_fz_min_floors_the_planned_normal_force(model):
    """A CoM rising at 0.6 m/s: the free plan unloads the stance foot below 100 N to stop it; with
    ``fz_min=100`` every knot carries at least 100 N, the floor binds, and the plan still meets the
    dynamics recomputed in numpy."""
    x0, _, _ = model.nominal("left")
    x0 = x0.copy()
    x0[8] = 0.6
    free = SrbdMpc(model, MpcConfig(n_modes=3)).solve(x0, phase=0.0, velocity=(0.5, 0.0))
    config = MpcConfig(n_modes=3, fz_min=100.0)
    floored = SrbdMpc(model, config).solve(x0, phase=0.0, velocity=(0.5, 0.0))
    assert free.ok and floored.ok
    assert free.u[:, 2].min() < 90.0  # not vacuous: without the floor the plan goes below it
    assert floored.u[:, 2].min() > 100.0 - 1e-4
    assert floored.u[:, 2].min() < 100.0 + 1e-2  # active
    assert np.abs(physical_defects(model, config, floored)).max() < 1e-6


def test_soc_never_worse_than_pyramid(model):
    rng = np.random.default_rng(2)
    soc = SrbdMpc(model, MpcConfig(mu=0.3))
    pyr = SrbdMpc(model, MpcConfig(mu=0.3, cone="pyramid"))
    gaps = []
    for _ in range(4):
        x0 = perturbed_state(model, rng, scale=3.0)
        v = (rng.uniform(-1.0, 1.0), rng.uniform(-0.3, 0.3))
        a, b = soc.solve(x0, velocity=v), pyr.solve(x0, velocity=v)
        assert a.ok and b.ok
        gaps.append(b.objective - a.objective)
        scale = max(abs(a.objective), 1.0)
    assert min(gaps) > -1e-6 * scale  # equal up to the solvers' relative gap tolerance (1e-7)
    assert max(gaps) > 1e-4  # the inscribed pyramid is strictly more restrictive in some case


@pytest.mark.parametrize("structure", ["dense", "sparse"])
def test_trajectory_satisfies_transcribed_dynamics(model, structure):
    config = MpcConfig(residual_structure=structure, knots_per_mode=4, n_modes=3)
    mpc = SrbdMpc(model, config)
    rng = np.random.default_rng(3)
    x0 = perturbed_state(model, rng)
    res = random_residuals(rng)
    if structure == "sparse":  # keep the residual inside the pattern
        mask = model.feature_mask
        res = (res[0] * mask[:, :15], res[1] * mask[:, 15:20], res[2] * mask[:, 20])
    sol = mpc.solve(x0, phase=0.2, stance="right", velocity=(0.3, -0.1), residuals=res)
    assert sol.ok and sol.stances == ("right", "left", "right")
    defects = physical_defects(model, config, sol, res)
    assert np.abs(defects).max() < 1e-6
    assert sol.info["dropped_residual"] == 0.0
    # without the residual the same plan violates the nominal dynamics: the residual is really used
    assert np.abs(physical_defects(model, config, sol)).max() > 1e-3


def test_sparse_structure_matches_dense_inside_the_pattern(model):
    dense = SrbdMpc(model, MpcConfig(residual_structure="dense"))
    sparse = SrbdMpc(model, MpcConfig(residual_structure="sparse"))
    assert sparse.qp.nnz_A < dense.qp.nnz_A / 2
    assert sparse.qp.row_nnz_dynamics.max() < dense.qp.row_nnz_dynamics.max()
    rng = np.random.default_rng(4)
    mask = model.feature_mask
    full = random_residuals(rng)
    inside = (full[0] * mask[:, :15], full[1] * mask[:, 15:20], full[2] * mask[:, 20])
    x0 = perturbed_state(model, rng)
    a, b = dense.solve(x0, residuals=inside), sparse.solve(x0, residuals=inside)
    np.testing.assert_allclose(a.info["w"], b.info["w"], atol=1e-5)
    c = sparse.solve(x0, residuals=full)
    outside = np.hstack([full[0], full[1], full[2][:, None]])[~mask]
    assert c.info["dropped_residual"] == pytest.approx(np.linalg.norm(outside))


def test_residual_formats(model, mpc_soc):
    rng = np.random.default_rng(5)
    x0 = perturbed_state(model, rng)
    res = random_residuals(rng)
    T, M = mpc_soc.T, mpc_soc.M
    one = mpc_soc.solve(x0, residuals=res)
    per_interval = mpc_soc.solve(x0, residuals=tuple(np.broadcast_to(r, (T,) + r.shape) for r in res))
    per_mode = mpc_soc.solve(x0, residuals=tuple(np.broadcast_to(r, (M,) + r.shape) for r in res))
    np.testing.assert_allclose(per_interval.info["w"], one.info["w"], atol=1e-8)
    np.testing.assert_allclose(per_mode.info["w"], one.info["w"], atol=1e-8)
    with pytest.raises(ValueError, match="residual"):
        mpc_soc.solve(x0, residuals=(np.zeros((12, 14)), np.zeros((12, 5)), np.zeros(12)))


def test_pattern_unchanged_when_residuals_change(model):
    mpc = SrbdMpc(model, MpcConfig())
    x0, _, _ = model.nominal("left")
    first = mpc.solve(x0)
    data0 = mpc.qp_data()
    rng = np.random.default_rng(6)
    res = random_residuals(rng)
    res[0][:, :] = 0.0  # exact zeros stay structural
    second = mpc.solve(x0, phase=0.2, stance="right", residuals=res, velocity=(0.5, 0.0))
    data1 = mpc.qp_data()
    for m0, m1 in ((data0.A, data1.A), (data0.P, data1.P)):
        np.testing.assert_array_equal(m0.indices, m1.indices)
        np.testing.assert_array_equal(m0.indptr, m1.indptr)
    assert data0.cones == data1.cones
    assert not np.allclose(data0.A.data, data1.A.data)  # the numbers did change ...
    assert first.ok and second.ok
    assert np.abs(second.info["w"] - first.info["w"]).max() > 1e-2  # ... and the solver used them
    # a freshly built solver on the updated data gives the same answer as the updated one
    fresh = ocp.ClarabelAdapter(data1, tol=1e-9).solve()
    np.testing.assert_allclose(fresh.w, second.info["w"], atol=1e-3)
    assert data1.objective(fresh.w) == pytest.approx(data1.objective(second.info["w"]), rel=1e-6)


def test_infeasible_request_returns_status_and_shifted_plan(model):
    mpc = SrbdMpc(model, MpcConfig())
    x0, _, _ = model.nominal("left")
    good = mpc.solve(x0, phase=0.0, velocity=(0.3, 0.0))
    assert good.ok
    bad = mpc.solve(x0, phase=0.1, velocity=(0.3, 0.0), ground_height=5.0)  # ground out of reach
    assert bad.status == "infeasible" and bad.shifted and not bad.ok
    assert bad.x.shape == good.x.shape and bad.u.shape == good.u.shape
    # the fallback is the previous plan 0.1 s later
    np.testing.assert_allclose(bad.x[-1], good.state_at(0.1 + bad.knot_times[-1]))
    np.testing.assert_allclose(bad.x[0], good.state_at(0.1 + bad.knot_times[0]))
    np.testing.assert_allclose(bad.footholds, good.footholds)
    nan_state = x0.copy()
    nan_state[3] = np.nan
    assert mpc.solve(nan_state).status == "invalid_input"
    assert mpc.solve(x0, ground_height=lambda x, y: 1 / 0).status == "invalid_input"
    fresh = SrbdMpc(model, MpcConfig())
    hold = fresh.solve(x0, ground_height=5.0)  # no previous plan: hold still on the weight
    assert hold.status == "infeasible" and hold.shifted
    np.testing.assert_allclose(hold.u[:, 2], model.params.mass * G)
    assert mpc.solve(x0).ok  # and it recovers


def test_solution_units_and_interpolation(model, mpc_soc):
    x0, _, _ = model.nominal("left")
    sol = mpc_soc.solve(x0, phase=0.1)
    assert sol.u.shape == (10, 5) and sol.x.shape == (10, 12) and sol.footholds.shape == (2, 3)
    assert 200 < sol.u[0, 2] < 500  # newtons
    np.testing.assert_allclose(sol.input_at(0.0), sol.u[0])
    np.testing.assert_allclose(sol.input_at(sol.knot_times[0] + 1e-6), sol.u[1])
    np.testing.assert_allclose(sol.state_at(0.0), x0)
    np.testing.assert_allclose(sol.state_at(sol.knot_times[3]), sol.x[3])
    assert sol.touchdown_time == pytest.approx(0.25)
    np.testing.assert_allclose(sol.swing_target, sol.footholds[1])


def test_qp_data_bounds_and_objective(mpc_soc, mpc_pyr):
    data = mpc_soc.qp_data()
    with pytest.raises(ValueError, match="second-order"):
        data.bounds()
    lower, upper = mpc_pyr.qp_data().bounds()
    n_zero = mpc_pyr.qp_data().cones[0][1]
    np.testing.assert_array_equal(lower[:n_zero], upper[:n_zero])
    assert np.all(np.isinf(lower[n_zero:]))
    rng = np.random.default_rng(7)
    w = rng.normal(size=data.n)
    dense = data.P.toarray()
    full = dense + dense.T - np.diag(np.diag(dense))
    assert data.objective(w) == pytest.approx(0.5 * w @ full @ w + data.q @ w)
    assert np.allclose(dense, np.triu(dense))


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"mode_duration": 0.0}, "mode_duration"),
        ({"knots_per_mode": 0}, "knots_per_mode"),
        ({"n_modes": 1}, "n_modes"),
        ({"q_diag": (1.0,) * 11}, "q_diag"),
        ({"r_diag": (0.0,) * 5}, "r_diag"),
        ({"mu": -0.1}, "mu"),
        ({"cone": "cube"}, "cone"),
        ({"fz_min": 10.0, "fz_max": 5.0}, "fz_min"),
        ({"reach_lower": (0.5, 0.0, 0.0)}, "reach_lower"),
        ({"cop_limit": -0.01}, "cop_limit"),
        ({"residual_structure": "banded"}, "residual_structure"),
        ({"clarabel_tol": 0.0}, "clarabel_tol"),
    ],
)
def test_config_validation(changes, message):
    with pytest.raises(ValueError, match=message):
        MpcConfig(**changes)


def test_config_round_trip_and_solver_checks(model):
    config = MpcConfig(knots_per_mode=7, cone="pyramid")
    assert MpcConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ValueError, match="unknown"):
        MpcConfig.from_dict({"knots": 3})
    with pytest.raises(ValueError, match="pyramid"):
        SrbdMpc(model, MpcConfig(), solver="osqp")
    with pytest.raises(ValueError, match="solver"):
        SrbdMpc(model, MpcConfig(), solver="gurobi")
    assert dataclasses.is_dataclass(config)


def walk_srbd(model, plant_params, duration=3.0, velocity=(0.5, 0.0), residuals=None):
    """Closed loop on the full nonlinear SRBD (Euler-rate map, rotated inertia) with ``plant_params``, RK4 at
    500 Hz, MPC at 50 Hz, the swing foot landing exactly at the planned target at the planned time.
    Returns the state history (n, 12)."""
    plant = SrbdModel(plant_params, variant="full")
    mpc = SrbdMpc(model, MpcConfig())
    dt, every = 0.002, 10
    x, _, _ = model.nominal("left")
    stance, phase, foot = "left", 0.0, model.params.feet[0].copy()
    sol, t_sol, history = None, 0.0, []
    for k in range(int(duration / dt)):
        t = k * dt
        if k % every == 0 or sol is None:
            sol = mpc.solve(x, phase=phase, stance=stance, stance_foot=foot, velocity=velocity,
                            residuals=residuals)
            t_sol = t
            assert sol.ok, sol.status
        u = sol.input_at(t - t_sol)
        k1 = plant(x, foot, u)
        k2 = plant(x + dt / 2 * k1, foot, u)
        k3 = plant(x + dt / 2 * k2, foot, u)
        k4 = plant(x + dt * k3, foot, u)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        history.append(x)
        phase += dt
        if phase >= mpc.config.mode_duration - 1e-9:
            foot, phase, sol = sol.swing_target.copy(), 0.0, None
            stance = "right" if stance == "left" else "left"
    return np.array(history)


def test_closed_loop_walks_on_the_nonlinear_srbd(params, model):
    duration = 3.0
    xs = walk_srbd(model, params, duration)
    assert np.abs(xs[:, 3:5]).max() < 0.1 and np.abs(xs[:, 2] - params.com[2]).max() < 0.1
    assert xs[-1, 0] / duration == pytest.approx(0.5 * (duration - 0.5) / duration, abs=0.1)
    assert abs(xs[-1, 6] - 0.5) < 0.15


def test_exact_residual_removes_mass_mismatch(params, model):
    """The plant is 10% heavier: the nominal MPC sags; the exact residual B̂ = (1/m_true − 1/m) in the ṗ rows
    (what a perfect estimator would find) brings the CoM height back."""
    heavy = params.replace(mass=params.mass * 1.1)
    b_hat = np.zeros((12, 5))
    b_hat[6:9, 0:3] = np.eye(3) * (1 / heavy.mass - 1 / params.mass)
    sag = params.com[2] - walk_srbd(model, heavy, 2.5)[-250:, 2].mean()
    corrected = walk_srbd(model, heavy, 2.5, residuals=(np.zeros((12, 15)), b_hat, np.zeros(12)))
    fixed = params.com[2] - corrected[-250:, 2].mean()
    assert sag > 0.01
    assert abs(fixed) < 0.3 * sag


def test_benchmark_function_reports_numbers(params):
    """Smoke test of the latency benchmark (no timing assertion): every step solved, close to the tight
    reference."""
    from ocp.benchmark import mpc_latency

    r = mpc_latency(modes=2, knots=3, solver="clarabel", cone="soc", repeats=6, params=params)
    for key in ("median_ms", "p99_ms", "median_cpu_ms", "iterations", "force_err_N", "n", "nnz_A"):
        assert key in r
    assert r["statuses"] == {"solved": 6}
    assert r["force_err_max_N"] < 1.0
    assert r["median_ms"] > 0


def test_pinned_foothold(model, params):
    """A foothold given to solve (e.g. moved by perception) is where the plan puts the foot, with its height;
    the QP pattern does not change; a target out of reach is reported infeasible."""
    mpc = SrbdMpc(model, MpcConfig(n_modes=3))
    x0, _, _ = model.nominal("left")
    free = mpc.solve(x0, velocity=(0.3, 0.0))
    data_free = mpc.qp_data()
    target = free.footholds[1] + np.array([0.06, -0.03, 0.0])
    target[2] = 0.04
    pinned = mpc.solve(x0, velocity=(0.3, 0.0), footholds=[target])
    assert pinned.ok
    tol = mpc.config.foothold_tolerance
    assert np.all(np.abs(pinned.footholds[1, :2] - target[:2]) <= tol + 1e-7)
    assert pinned.footholds[1, 2] == pytest.approx(0.04, abs=1e-7)
    assert np.abs(pinned.footholds[1, :2] - target[:2]).max() > 0  # inside the box, not forced to its centre
    np.testing.assert_array_equal(mpc.qp_data().A.indices, data_free.A.indices)
    both = mpc.solve(x0, velocity=(0.3, 0.0), footholds=[[np.nan, np.nan], target[:2] + [0.3, 0.0]])
    assert both.ok and np.abs(both.footholds[2, :2] - target[:2] - [0.3, 0.0]).max() <= tol + 1e-7
    far = mpc.solve(x0, footholds=[free.footholds[1] + np.array([1.5, 0.0, 0.0])])
    assert far.status == "infeasible" and far.shifted
    with pytest.raises(ValueError, match="footholds"):
        mpc.solve(x0, footholds=np.zeros((3, 2)))


def test_foothold_region(model, params):
    """A foothold given a box is free inside it: a box around the free optimum changes nothing; a box that
    excludes it puts the foothold on the box, at a higher cost, and pinning the foothold there (a second,
    independent problem) gives the same plan; the box's height is the ground."""
    mpc = SrbdMpc(model, MpcConfig(n_modes=3))
    x0, _, _ = model.nominal("left")
    free = mpc.solve(x0, velocity=(0.3, 0.0))
    r1 = free.footholds[1]
    around = np.stack([r1[:2] - 0.05, r1[:2] + 0.05])[None]
    same = mpc.solve(x0, velocity=(0.3, 0.0), foothold_regions=around, footholds=[[np.nan, np.nan, r1[2]]])
    assert same.ok  # (the cost is flat near the optimum: an interior-point 1e-7 gap moves the foot ~1e-5 m)
    np.testing.assert_allclose(same.footholds, free.footholds, atol=1e-4)
    assert same.objective == pytest.approx(free.objective, rel=1e-6, abs=1e-6)
    # a box 8-18 cm ahead of the free foothold
    box = np.stack([r1[:2] + [0.08, -0.05], r1[:2] + [0.18, 0.05]])
    moved = mpc.solve(x0, velocity=(0.3, 0.0), foothold_regions=box[None],
                      footholds=[[np.nan, np.nan, r1[2]]])
    assert moved.ok and moved.objective > free.objective
    f = moved.footholds[1]
    assert np.all(f[:2] >= box[0] - 1e-7) and np.all(f[:2] <= box[1] + 1e-7)
    assert f[0] == pytest.approx(box[0, 0], abs=1e-5)  # on the near edge: the cost pulls it back
    higher = mpc.solve(x0, velocity=(0.3, 0.0), foothold_regions=box[None],
                       footholds=[[np.nan, np.nan, 0.02]])
    assert higher.ok and higher.footholds[1, 2] == pytest.approx(0.02, abs=1e-7)
    pinned = SrbdMpc(model, MpcConfig(n_modes=3, foothold_tolerance=1e-6)).solve(
        x0, velocity=(0.3, 0.0), footholds=[f])
    np.testing.assert_allclose(pinned.u, moved.u, atol=1e-2 * params.mass * 9.81)
    # a row given as NaN is free; bad shapes and lo > hi raise
    free2 = mpc.solve(x0, velocity=(0.3, 0.0), foothold_regions=np.full((1, 2, 2), np.nan))
    np.testing.assert_allclose(free2.footholds, free.footholds, atol=1e-4)
    with pytest.raises(ValueError, match="foothold_regions"):
        mpc.solve(x0, foothold_regions=np.zeros((3, 2, 2)))
    with pytest.raises(ValueError, match="lo <= hi"):
        mpc.solve(x0, foothold_regions=box[::-1][None])


def test_foothold_y_bounds(model, params):
    """The free footholds keep to ``foothold_y_bounds``: bounds round the free plan change nothing; bounds
    that exclude the next foothold's free y put it on the near bound at a higher cost, and pinning the
    footholds there (a second problem, the bounds off) gives the same plan; a pinned foothold is not bounded;
    bad bounds raise."""
    mpc = SrbdMpc(model, MpcConfig(n_modes=3))
    x0, _, _ = model.nominal("left")
    free = mpc.solve(x0, velocity=(0.3, 0.0))
    ys = free.footholds[1:, 1]
    loose = mpc.solve(x0, velocity=(0.3, 0.0), foothold_y_bounds=(ys.min() - 0.05, ys.max() + 0.05))
    np.testing.assert_allclose(loose.footholds, free.footholds, atol=1e-4)
    # the next foothold (the right foot, at negative y) kept 6 cm nearer the centre line than it wants
    lo = free.footholds[1, 1] + 0.06
    bounded = mpc.solve(x0, velocity=(0.3, 0.0), foothold_y_bounds=(lo, 1.0))
    assert bounded.ok and bounded.objective > free.objective
    assert np.all(bounded.footholds[1:, 1] >= lo - 1e-7) and np.all(bounded.footholds[1:, 1] <= 1.0 + 1e-7)
    assert bounded.footholds[1, 1] == pytest.approx(lo, abs=1e-5)
    pinned = SrbdMpc(model, MpcConfig(n_modes=3, foothold_tolerance=1e-6)).solve(
        x0, velocity=(0.3, 0.0), footholds=bounded.footholds[1:])
    np.testing.assert_allclose(pinned.u, bounded.u, atol=1e-2 * params.mass * 9.81)
    # a pin outside the bounds is where it is pinned (perception's choice; the bounds are for free ones)
    pin = free.footholds[1]
    kept = mpc.solve(x0, velocity=(0.3, 0.0), footholds=[pin], foothold_y_bounds=(lo, 1.0))
    assert kept.ok and abs(kept.footholds[1, 1] - pin[1]) <= mpc.config.foothold_tolerance + 1e-7
    assert np.all(kept.footholds[2:, 1] >= lo - 1e-7)
    for bad in ((0.2, -0.2), (np.nan, 1.0), (0.0, 1.0, 2.0)):
        with pytest.raises(ValueError, match="foothold_y_bounds"):
            mpc.solve(x0, foothold_y_bounds=bad)


def test_full_cost_is_the_transcribed_cost(model):
    """``MpcSolution.cost`` = the cost recomputed in numpy from the plan (states, inputs, footholds) against
    the reference, weights and nominal footholds; unlike ``objective`` it does not depend on which constant
    the QP dropped (a different ground height changes the reference)."""
    cfg = MpcConfig(n_modes=3)
    mpc = SrbdMpc(model, cfg)
    x0, _, _ = model.nominal("left")
    for ground in (0.0, 0.05):
        sol = mpc.solve(x0, velocity=(0.3, 0.0), ground_height=ground)
        prm = mpc.qp.params
        xdes, uref, rnom = (np.asarray(prm[k]) for k in ("xdes", "uref", "rnom"))  # (T, 12), (T, 5), (M-1, 3)
        scale = mpc.qp.input_scale
        q, qf, r = np.array(cfg.q_diag), np.array(cfg.qf_diag), np.array(cfg.r_diag)
        dx = sol.x - xdes
        du = sol.u / scale - uref  # the QP's inputs and their reference are scaled
        want = np.sum(dx ** 2 * q) + np.sum(dx[-1] ** 2 * qf) + np.sum(du ** 2 * r)  # every knot, plus final
        want += cfg.foothold_weight * np.sum((sol.footholds[1:, :2] - rnom[:, :2]) ** 2)
        assert sol.cost == pytest.approx(want, rel=1e-6)


def reach_box(config, params, stance):
    """The reach box ``(lo, hi)`` (3 each, m) of a foot on ``stance`` about the CoM, from the SRBD numbers."""
    offset = params.feet[0 if stance == "left" else 1] - params.com
    lo, hi = offset + np.array(config.reach_lower), offset + np.array(config.reach_upper)
    if stance == "right":
        lo[1], hi[1] = offset[1] - config.reach_upper[1], offset[1] - config.reach_lower[1]
    return lo, hi


def reach_excess(config, params, sol):
    """Largest reach-box violation (m) of a plan, recomputed from its footholds and CoM knots."""
    K, worst = config.knots_per_mode, 0.0
    for i in range(1, config.n_modes):
        lo, hi = reach_box(config, params, sol.stances[i])
        for k in (i * K, min((i + 1) * K, config.n_intervals)):
            rel = sol.footholds[i] - sol.x[k - 1, 0:3]
            worst = max(worst, float(np.max(np.maximum(lo - rel, rel - hi))))
    return worst


def test_soft_reach_box(model, params):
    """``reach_slack`` > 0: a plan inside the box is the hard box's plan (exact penalty); a foothold pinned
    out of reach, infeasible with the hard box, gives a plan whose reported violation is the one recomputed
    from its footholds and CoM, and a larger penalty gives a smaller violation."""
    hard_cfg = MpcConfig(n_modes=3)
    hard = SrbdMpc(model, hard_cfg)
    soft_cfg = hard_cfg.replace(reach_slack=1e4)
    soft = SrbdMpc(model, soft_cfg)
    assert soft.qp.n == hard.qp.n + 2 * 2 * 3
    x0, _, _ = model.nominal("left")
    a, b = hard.solve(x0, velocity=(0.3, 0.0)), soft.solve(x0, velocity=(0.3, 0.0))
    assert a.ok and b.ok
    np.testing.assert_allclose(b.footholds, a.footholds, atol=1e-4)
    np.testing.assert_allclose(b.u, a.u, atol=1e-3 * params.weight)
    assert b.cost == pytest.approx(a.cost, rel=1e-5, abs=1e-5)
    assert b.info["reach_violation"] < 1e-6 and a.info["reach_violation"] == 0.0
    far = [a.footholds[1] + np.array([1.5, 0.0, 0.0])]  # 1.5 m ahead of the free foothold
    assert hard.solve(x0, velocity=(0.3, 0.0), footholds=far).status == "infeasible"
    violations = []
    for weight in (1e2, 1e4):
        mpc = SrbdMpc(model, hard_cfg.replace(reach_slack=weight))
        sol = mpc.solve(x0, velocity=(0.3, 0.0), footholds=far)
        assert sol.ok
        assert np.abs(sol.footholds[1, :2] - far[0][:2]).max() <= hard_cfg.foothold_tolerance + 1e-7
        recomputed = reach_excess(hard_cfg, params, sol)
        assert recomputed > 0.01
        assert sol.info["reach_violation"] == pytest.approx(recomputed, abs=1e-5)
        violations.append(recomputed)
    assert violations[1] < violations[0]
    with pytest.raises(ValueError, match="reach_slack"):
        MpcConfig(reach_slack=-1.0)


def test_reach_margin_marks_the_active_lateral_face(model, params):
    """``info["reach_margin"]``: the distance to the reach box's nearer face, equal to the one recomputed
    from the plan's footholds and CoM knots; a CoM swinging fast towards the swing foot's side puts the next
    foothold on the box's outer face (margin 0), and a wider box then lets the foot past that face."""
    cfg = MpcConfig(n_modes=3)
    mpc = SrbdMpc(model, cfg)
    x0, _, _ = model.nominal("left")  # left stance: the right foot swings, its outer side is -y
    K = cfg.knots_per_mode
    for vy, active in ((0.0, False), (-1.2, True)):
        x = x0.copy()
        x[7] = vy
        sol = mpc.solve(x, velocity=(0.3, 0.0), phase=0.1)
        assert sol.ok
        margin = sol.info["reach_margin"]
        assert margin.shape == (cfg.n_modes - 1, 2, 3)
        for i in range(1, cfg.n_modes):
            lo, hi = reach_box(cfg, params, sol.stances[i])
            for j, k in enumerate((i * K, min((i + 1) * K, cfg.n_intervals))):
                rel = sol.footholds[i] - sol.x[k - 1, 0:3]
                np.testing.assert_allclose(margin[i - 1, j], np.minimum(hi - rel, rel - lo), atol=1e-9)
        assert margin.min() > -1e-6  # the hard box holds
        assert (margin[0, 0, 1] < 1e-3) == active
    wide = SrbdMpc(model, cfg.replace(reach_upper=(0.4, 0.4, 0.1)))  # 0.25 m more outward
    free = wide.solve(x, velocity=(0.3, 0.0), phase=0.1)
    assert free.ok and free.footholds[1, 1] < sol.footholds[1, 1] - 0.02


def test_cop_limit_bounds_the_pitch_torque_by_the_normal_force(model, params):
    """|τ_y| ≤ c f_z (the centre of pressure on the line foot): two rows per interval, binding where the
    unconstrained plan puts its centre of pressure beyond c, and never cheaper than that plan."""
    rng = np.random.default_rng(3)
    x0 = perturbed_state(model, rng, scale=1.0)
    x0[4] = 0.15  # pitched forward: the plan corrects it with the stance foot's pitch torque
    free_cfg = MpcConfig(n_modes=3)
    cop_cfg = free_cfg.replace(cop_limit=0.03)
    free, cop = SrbdMpc(model, free_cfg), SrbdMpc(model, cop_cfg)
    assert cop.qp.m == free.qp.m + 2 * free.qp.T
    a = free.solve(x0, phase=0.05, velocity=(0.5, 0.0))
    b = cop.solve(x0, phase=0.05, velocity=(0.5, 0.0))
    assert a.ok and b.ok
    fz, tau_y = b.u[:, 2], b.u[:, 3]
    tol = 1e-5 * params.weight * cop_cfg.moment_scale
    assert np.all(np.abs(tau_y) <= cop_cfg.cop_limit * fz + tol)
    assert np.max(np.abs(a.u[:, 3]) / a.u[:, 2]) > 1.5 * cop_cfg.cop_limit  # the unconstrained plan breaks it
    assert np.min(cop_cfg.cop_limit * fz - np.abs(tau_y)) < 1e-3 * params.weight * cop_cfg.cop_limit  # active
    assert b.objective >= a.objective - 1e-6 * abs(a.objective)
