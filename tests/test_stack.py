"""Controller stack and closed loop (srbd.stack, srbd.closed_loop) on the PyBullet Cassie.

Oracles: the report's closed-form linearization (eq 5) for the recorded nominal predictions and labels, the
raw per-foot contact readout for the recorded estimator inputs, a batch ridge regression (numpy) on the
preceding samples for the recorded out-of-sample residual predictions, and a second identical run for
determinism.
"""

import numpy as np
import pytest

from srbd.closed_loop import BEST_STACK, run_closed_loop, simulate, stack_config
from srbd.stack import ControllerStack, StackConfig

DURATION = 1.3  # take-over at 1.1 s: 0.2 s of MPC single stance


@pytest.fixture(scope="module")
def short_run():
    cfg = stack_config(BEST_STACK, speed=0.3)
    result, stack, sim = simulate(cfg, DURATION)
    sim.close()
    return result, stack


def _skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _closed_form(params, stance):
    """Report eq 5: A (12x15), B (12x5), b (12) about p*, r*_s, f*_s."""
    s = 0 if stance == "left" else 1
    m, inv = params.mass, np.linalg.inv(params.inertia)
    p, r, f = params.com, params.feet[s], params.force[s]
    A = np.zeros((12, 15))
    A[0:3, 6:9] = np.eye(3)
    A[3:6, 9:12] = np.eye(3)
    A[9:12, 0:3] = inv @ _skew(f)
    A[9:12, 12:15] = -inv @ _skew(f)
    B = np.zeros((12, 5))
    B[6:9, 0:3] = np.eye(3) / m
    B[9:12, 0:3] = inv @ _skew(r - p)
    B[9:12, 3:5] = inv @ np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    b = np.zeros(12)
    b[6:9] = -params.gravity
    b[9:12] = -inv @ np.cross(r - p, f)
    return A, B, b


def test_stack_config_validation():
    with pytest.raises(ValueError, match="mpc_rate"):
        StackConfig(mpc_rate=10.0)
    with pytest.raises(ValueError, match="residual_structure"):
        StackConfig(residual_structure="diagonal")
    with pytest.raises(ValueError, match="window"):
        StackConfig(window=0)
    with pytest.raises(ValueError, match="no field"):
        stack_config("not_a_field=1")
    for name, bad in (("foothold_search_radius", 0.0), ("foothold_fallback_radius", -0.1),
                      ("foothold_min_width", -0.01), ("foothold_retries", 1.5), ("foothold_region", -1.0),
                      ("lane_lookahead", 0.0), ("lateral_error_limit", float("nan")),
                      ("swing_down_speed", 0.0), ("touchdown_force_ramp", -0.01), ("osc_friction", 0.0)):
        with pytest.raises(ValueError, match=name):
            StackConfig(**{name: bad})
    lanes = stack_config("lane_offsets=0;0.15;-0.15,lateral_error_limit=0.1")
    assert lanes.lane_offsets == (0.0, 0.15, -0.15) and lanes.lateral_error_limit == 0.1
    cfg = stack_config("stance_force=track,com_tracking=true,mpc__knots_per_mode=4,ridge=0.5")
    assert cfg.stance_force == "track" and cfg.com_tracking and cfg.ridge == 0.5
    assert cfg.mpc.knots_per_mode == 4
    assert cfg.to_dict()["mpc"]["knots_per_mode"] == 4
    assert StackConfig().start_time == pytest.approx(1.1)


def test_swing_down_speed_and_osc_friction_reach_the_osc():
    from ocp.osc import OscConfig

    assert StackConfig().swing_down_speed == OscConfig().swing_down_speed  # the defaults are the OSC's
    assert StackConfig().osc_friction == OscConfig().friction
    stack = ControllerStack(stack_config("swing_down_speed=1.0,osc_friction=0.9"))
    assert stack.osc.config.swing_down_speed == 1.0 and stack.osc.config.friction == 0.9


def test_run_reaches_mpc_and_records(short_run):
    result, _ = short_run
    L = result.log
    n = len(L["t"])
    assert n == int(round(DURATION / 0.0005))
    assert not result.fell
    assert L["mpc_solved"].sum() >= 0.2 * 50 * 0.9  # MPC at >= 45 Hz over the 0.2 s of single stance
    assert (L["mode"][L["t"] >= 1.1] != 0).all() and (L["mode"][L["t"] < 1.1] == 0).all()
    # per-component timings present; the sim share is measured
    assert {"sim", "osc", "mpc", "estimator"} <= set(result.timings)
    assert result.summary()["real_time_factor"] > 0


def test_recorded_inputs_and_labels_match_independent_recomputation(short_run):
    result, stack = short_run
    L = result.log
    sel = np.flatnonzero(L["sample"] > 0)
    assert len(sel) > 300
    for k in sel[::37]:
        stance = "left" if L["mode"][k] > 0 else "right"
        i = 0 if stance == "left" else 1
        r = L["foot"][k, i]
        f = L["force"][k, i]
        moment = np.cross(L["cop"][k, i] - r, f) if L["contact"][k, i] > 0 else np.zeros(3)
        np.testing.assert_allclose(L["r"][k], r)
        np.testing.assert_allclose(L["u"][k], np.concatenate([f, moment[1:3]]), atol=1e-9)
        A, B, b = _closed_form(stack.params, stance)
        pred = A @ np.concatenate([L["x"][k], L["r"][k]]) + B @ L["u"][k] + b
        np.testing.assert_allclose(L["pred_nominal"][k], pred, rtol=1e-9, atol=1e-8)
    # xdot pairs with the state before the step: the CoM velocity after it is the next tick's state
    np.testing.assert_allclose(L["xdot"][:-1, 0:3], L["x"][1:, 6:9], atol=1e-12)


def test_out_of_sample_residual_prediction_equals_batch_ridge(short_run):
    result, stack = short_run
    L = result.log
    cfg = stack.config
    sel = np.flatnonzero(L["sample"] > 0)
    N, lam = cfg.window, cfg.ridge
    Z = np.hstack([L["x"][sel], L["r"][sel], L["u"][sel], np.ones((len(sel), 1))])
    Y = L["xdot"][sel] - L["pred_nominal"][sel]
    for j in (N + 5, N + 200, len(sel) - 1):
        Zw, Yw = Z[j - N:j], Y[j - N:j]  # the N samples before j: out of sample
        W = np.linalg.solve(Zw.T @ Zw + lam * np.eye(21), Zw.T @ Yw).T
        expected = L["pred_nominal"][sel[j]] + W @ Z[j]
        np.testing.assert_allclose(L["pred_dense"][sel[j]], expected, rtol=1e-7, atol=1e-7)


def test_same_config_same_run(short_run):
    result, stack = short_run
    again = ControllerStack(stack.config, cassie=stack.cassie)
    from srbd.closed_loop import make_sim

    sim = make_sim(stack.config, cassie=stack.cassie)
    second = run_closed_loop(again, sim, DURATION)
    sim.close()
    for key in ("x", "u", "tau", "u_cmd", "pred_dense", "pred_sparse", "mode"):
        np.testing.assert_array_equal(result.log[key], second.log[key], err_msg=key)
    assert result.steps == second.steps


def test_offset_residual_is_the_estimate_at_the_last_sample_of_the_same_stance(short_run):
    _, stack = short_run
    cfg = stack_config("residual_use=offset,residual_structure=dense", residuals=True, window=30)
    residual = ControllerStack(cfg, cassie=stack.cassie).residual
    rng = np.random.default_rng(3)
    A, B, b = residual.model.linearize("left")
    true_W = 0.1 * rng.standard_normal((12, 21))  # a known affine residual, as the estimator's regressors

    def feed(stance):
        """One random sample of the synthetic system into the estimator; returns its (x, r, u)."""
        x, r, u = rng.standard_normal(12), rng.standard_normal(3), rng.standard_normal(5)
        z = np.concatenate([x, r, u, [1.0]])
        residual.update(0.0, stance, x, r, u, A @ z[:15] + B @ u + b + true_W @ z)
        return x, r, u

    for _ in range(60):
        x, r, u = feed("left")
    a_hat, b_hat, c_hat = residual.residuals_for_mpc(("left", "right", "left"))
    assert not a_hat.any() and not b_hat.any()  # an offset: no state or input dependence
    z_last = np.concatenate([x, r, u, [1.0]])
    Ahat, Bhat, chat = residual._get(cfg.residual_structure, "left").estimate()
    np.testing.assert_allclose(c_hat[0], Ahat @ z_last[:15] + Bhat @ u + chat, atol=1e-12)
    np.testing.assert_allclose(c_hat[0], true_W @ z_last, atol=0.05)  # the window has learnt the residual
    # just after a switch the last sample is the other stance's: still used by default, none with "none"
    switched = residual.residuals_for_mpc(("right", "left", "right"))
    Ahat, Bhat, chat = residual._get(cfg.residual_structure, "right").estimate()
    np.testing.assert_allclose(switched[2][0], Ahat @ z_last[:15] + Bhat @ u + chat, atol=1e-12)
    cfg_none = cfg.replace(offset_at_switch="none")
    residual.config = cfg_none
    assert residual.residuals_for_mpc(("right", "left", "right")) is None
    np.testing.assert_allclose(residual.residuals_for_mpc(("left", "right", "left"))[2], c_hat, atol=1e-12)
    # "hold": the first solve after the switch gets the last within-stance solve's offset, not the estimate
    # at the samples the old stance logged after it (its foot unloading)
    residual.config = cfg.replace(offset_at_switch="hold")
    held = residual.residuals_for_mpc(("left", "right", "left"))[2]
    x2, r2, u2 = feed("left")
    np.testing.assert_array_equal(residual.residuals_for_mpc(("right", "left", "right"))[2], held)
    Ahat, Bhat, chat = residual._get(cfg.residual_structure, "right").estimate()
    extrapolated = Ahat @ np.concatenate([x2, r2]) + Bhat @ u2 + chat  # "last_sample" at this switch
    assert np.abs(extrapolated - held[0]).max() > 1e-3
    with pytest.raises(ValueError, match="offset_at_switch"):
        StackConfig(offset_at_switch="zero")
    # "stride": the first within-stance offset of the same foot's previous stance; none before it had one
    residual.config = cfg.replace(offset_at_switch="stride")
    residual.reset()
    solves = []
    for k in range(40):
        feed("left")
        if k >= 20:  # the MPC's solves within the left stance
            solves.append(residual.residuals_for_mpc(("left", "right", "left"))[2])
    first_left = solves[0]
    assert np.abs(solves[-1] - first_left).max() > 1e-3  # later solves differ: the prior is the first
    assert residual.residuals_for_mpc(("right", "left", "right")) is None  # no right stance yet
    for _ in range(5):
        feed("right")
        residual.residuals_for_mpc(("right", "left", "right"))
    np.testing.assert_array_equal(residual.residuals_for_mpc(("left", "right", "left"))[2], first_left)
    with pytest.raises(ValueError, match="per_stance"):
        StackConfig(offset_at_switch="hold", per_stance=True)


def test_per_stance_offsets_are_each_stances_fit_at_its_own_latest_sample(short_run):
    """``per_stance`` with ``residual_use=offset``: two synthetic stances with different known residuals;
    each mode's offset is its own stance's fit at that stance's latest sample, which recovers that stance's
    residual there, and a stance with no sample yet gets none."""
    _, stack = short_run
    cfg = stack_config("residual_use=offset,residual_structure=dense,per_stance=true", residuals=True,
                       window=30)
    residual = ControllerStack(cfg, cassie=stack.cassie).residual
    rng = np.random.default_rng(4)
    true_W = {s: 0.1 * rng.standard_normal((12, 21)) for s in ("left", "right")}
    last = {}

    def feed(stance, n):
        A, B, b = residual.model.linearize(stance)
        for _ in range(n):
            x, r, u = rng.standard_normal(12), rng.standard_normal(3), rng.standard_normal(5)
            z = np.concatenate([x, r, u, [1.0]])
            residual.update(0.0, stance, x, r, u, A @ z[:15] + B @ u + b + true_W[stance] @ z)
            last[stance] = z

    feed("left", 60)
    offs = residual.residuals_for_mpc(("left", "right", "left"))[2]
    assert not offs[1].any()  # no right-stance sample yet
    np.testing.assert_allclose(offs[0], true_W["left"] @ last["left"], atol=0.05)
    np.testing.assert_array_equal(offs[0], offs[2])
    feed("right", 60)
    offs = residual.residuals_for_mpc(("right", "left", "right"))[2]
    for k, s in enumerate(("right", "left")):
        Ahat, Bhat, chat = residual._get("dense", s).estimate()
        z = last[s]
        np.testing.assert_allclose(offs[k], Ahat @ z[:15] + Bhat @ z[15:20] + chat, atol=1e-12)
        np.testing.assert_allclose(offs[k], true_W[s] @ z, atol=0.05)


def test_pin_reach_slack_replans_only_an_infeasible_pin(cassie_rounded_params):
    """``pin_reach_slack``: every feasible solve is the hard reach box's, bitwise; a foothold pinned out of
    reach, infeasible with the hard box (the plain module keeps the previous plan), is planned with the soft
    box: the foot where it was pinned, the reach violation reported."""
    from ocp import MpcConfig
    from srbd import SrbdModel
    from srbd.stack import MpcModule

    params = cassie_rounded_params
    model = SrbdModel(params)
    mpc = MpcConfig(n_modes=3)
    plain = MpcModule(StackConfig(mpc=mpc), model)
    soft = MpcModule(StackConfig(mpc=mpc, pin_reach_slack=1e4), model)
    assert plain.soft_mpc is None and soft.soft_mpc.config.reach_slack == 1e4
    x0, _, _ = model.nominal("left")

    def solve(module, footholds=None):
        return module.update(0.0, x0, "left", 0.1, params.feet[0], None, None, 0.0, footholds,
                             velocity=(0.3, 0.0))

    free_a, free_b = solve(plain), solve(soft)
    np.testing.assert_array_equal(free_a.u, free_b.u)
    near = [free_a.footholds[1] + np.array([0.05, 0.02, 0.0])]
    pin_a, pin_b = solve(plain, near), solve(soft, near)
    assert pin_a.ok and soft.soft_solves == 0
    np.testing.assert_array_equal(pin_a.u, pin_b.u)
    far = [free_a.footholds[1] + np.array([1.5, 0.0, 0.0])]
    far_a, far_b = solve(plain, far), solve(soft, far)
    assert far_a.status == "infeasible" and far_a.shifted
    assert far_b.ok and soft.soft_solves == 1 and soft.solution is far_b
    assert np.abs(far_b.footholds[1, :2] - far[0][:2]).max() <= mpc.foothold_tolerance + 1e-7
    assert far_b.info["reach_violation"] > 0.1
    with pytest.raises(ValueError, match="pin_reach_slack"):
        StackConfig(pin_reach_slack=-1.0)


def test_reach_slack_free_replans_an_infeasible_free_solve(cassie_rounded_params):
    """``reach_slack_free``: a free solve that is infeasible with the hard box (the CoM 0.5 m too high, the
    footholds below the box's z range at every knot) is shifted without it, and planned with the soft box with
    it, the violation reported; a feasible free solve is the hard box's, bitwise."""
    from ocp import MpcConfig
    from srbd import SrbdModel
    from srbd.stack import MpcModule

    params = cassie_rounded_params
    model = SrbdModel(params)
    mpc = MpcConfig(n_modes=3)
    plain = MpcModule(StackConfig(mpc=mpc), model)
    pins_only = MpcModule(StackConfig(mpc=mpc, pin_reach_slack=1e4), model)
    free = MpcModule(StackConfig(mpc=mpc, pin_reach_slack=1e4, reach_slack_free=True), model)
    x0, _, _ = model.nominal("left")

    def solve(module, x):
        return module.update(0.0, x, "left", 0.165, params.feet[0], None, None, 0.0, None,
                             velocity=(0.5, 0.0))

    np.testing.assert_array_equal(solve(plain, x0).u, solve(free, x0).u)
    assert free.soft_solves == 0
    high = x0 + np.eye(12)[2] * 0.5
    a, b, c = solve(plain, high), solve(pins_only, high), solve(free, high)
    assert a.status == "infeasible" and a.shifted and b.shifted and pins_only.soft_solves == 0
    assert c.ok and free.soft_solves == 1 and free.solution is c
    assert c.info["reach_violation"] > 0.05
    with pytest.raises(ValueError, match="reach_slack_free"):
        StackConfig(reach_slack_free=True)


def test_step_timing_advance_moves_the_touchdown_earlier_only_on_an_active_lateral_face():
    """``step_timing_advance``: a plan whose next foothold is on a lateral face of the reach box at
    touchdown moves the FSM's planned touchdown earlier by the advance, never before the minimum swing nor
    within one MPC period of now; an inner margin, a forward-only face, a shifted plan or a swing up a step
    leave it."""
    from types import SimpleNamespace

    stack = ControllerStack(StackConfig(step_timing_advance=0.03, step_timing_min_swing=0.2))
    fsm = stack.gait.fsm
    fsm.swing_start, fsm.planned_touchdown = 1.0, 1.35

    stack._liftoff_ground = 0.0

    def plan(lateral_margin, along_margin=0.1, ok=True, shifted=False, height=0.004):
        margin = np.full((2, 2, 3), 0.1)
        margin[0, 0, 0], margin[0, 0, 1] = along_margin, lateral_margin
        return SimpleNamespace(ok=ok, shifted=shifted, info={"reach_margin": margin},
                               swing_target=np.array([0.3, -0.1, height]))

    stack._advance_touchdown(1.05, plan(0.02))
    stack._advance_touchdown(1.05, plan(0.1, along_margin=0.0))
    stack._advance_touchdown(1.05, plan(0.0, shifted=True))
    stack._advance_touchdown(1.05, plan(0.0, height=0.05))  # up a step
    assert fsm.planned_touchdown == 1.35 and stack.touchdowns_advanced == 0
    stack._advance_touchdown(1.05, plan(0.001))
    assert fsm.planned_touchdown == pytest.approx(1.32) and stack.touchdowns_advanced == 1
    for t in (1.07, 1.09, 1.11, 1.13):
        stack._advance_touchdown(t, plan(0.0))
    assert fsm.planned_touchdown == pytest.approx(1.2)  # the minimum swing
    assert stack.touchdown_advance_s == pytest.approx(0.15) and stack.touchdowns_advanced == 1
    fsm.planned_touchdown = 1.3
    stack._advance_touchdown(1.27, plan(0.0))
    assert fsm.planned_touchdown == pytest.approx(1.29)  # one MPC period (50 Hz) from now
    fsm.swing_start, fsm.planned_touchdown = 1.35, 1.7  # the next stance counts again
    stack._advance_touchdown(1.4, plan(0.0))
    assert stack.touchdowns_advanced == 2
    for bad in ({"step_timing_advance": -0.01}, {"step_timing_min_swing": 0.0},
                {"step_timing_min_swing": 0.5}):
        with pytest.raises(ValueError, match="step_timing"):
            StackConfig(**bad)


def test_swing_to_safe_foothold_sends_the_foot_to_the_pin_only_when_its_replan_is_infeasible():
    """``swing_to_safe_foothold``: a pinned re-plan that fails leaves the swing foot's target at the pinned
    safe foothold (the plan's own stays with the option off); a feasible re-plan, or the MPC's own foothold
    found safe, clears it; the next swing does not inherit it."""
    from types import SimpleNamespace

    calls = []

    def replan_with(ok):
        def replan(footholds=None, regions=None):
            calls.append(footholds)
            return SimpleNamespace(ok=ok)
        return replan

    own = np.array([0.40, -0.10, 0.0])  # the MPC's foothold, in a hole
    safe = np.array([0.43, -0.21, 0.0])  # the nearest whole-foot safe spot
    free = SimpleNamespace(swing_target=own)
    stance = np.array([0.2, 0.1, 0.0])  # the left stance foot
    for option in (False, True):
        stack = ControllerStack(StackConfig(foothold_footprint=0.12, swing_to_safe_foothold=option))
        stack.gait.fsm.swing_start = 1.0
        stack.perception.footprint_candidates = lambda *a, **k: np.array([safe, safe + [0.3, 0, 0]])
        stack._perceive_foothold(replan_with(False), "left", stance, free, 0.0)
        assert np.array_equal(calls[-1], safe[None, :])  # the pin was tried (no retries: once)
        np.testing.assert_array_equal(stack._swing_target_of(free), safe if option else own)
        assert stack.safe_swing_stances == int(option)
        stack._perceive_foothold(replan_with(False), "left", stance, free, 0.0)
        assert stack.safe_swing_stances == int(option)  # one count per stance
        stack.gait.fsm.swing_start = 1.35  # the next swing
        np.testing.assert_array_equal(stack._swing_target_of(free), own)
        stack.gait.fsm.swing_start = 1.0
        stack._perceive_foothold(replan_with(True), "left", stance, free, 0.0)
        np.testing.assert_array_equal(stack._swing_target_of(free), own)
    stack._perceive_foothold(replan_with(False), "left", stance, free, 0.0)
    stack.perception.footprint_candidates = lambda *a, **k: np.array([own])
    stack._perceive_foothold(replan_with(False), "left", stance, free, 0.0)
    np.testing.assert_array_equal(stack._swing_target_of(free), own)  # the own foothold is safe now


def test_foothold_cost_gate_passes_over_a_pin_far_costlier_than_the_free_plan():
    """``foothold_cost_gate``: the nearest pin is taken unless its re-plan costs more than the gate times the
    free plan; then the next candidates (> 5 cm apart, at most ``foothold_gate_tries`` more) in order of
    distance, the first within the gate, else the cheapest feasible one, re-planned last."""
    from types import SimpleNamespace

    calls, kinds = [], []  # candidate index and "hard"/"soft" of each re-plan
    cands = np.array([[0.43, -0.05, 0.0], [0.45, -0.06, 0.0], [0.55, -0.20, 0.0], [0.30, -0.25, 0.0],
                      [0.60, -0.30, 0.0]])  # by distance; the second is within 5 cm of the first

    def replan_costing(costs, soft_cost=None):  # costs: candidate index -> cost (None = infeasible)
        def replan(footholds=None, regions=None, soft_box=False):
            k = int(np.argmin(np.linalg.norm(cands[:, :2] - footholds[0, :2], axis=1)))
            calls.append(k)
            kinds.append("soft" if soft_box else "hard")
            cost = soft_cost if soft_box else costs[k]
            return SimpleNamespace(ok=cost is not None, cost=cost)
        return replan

    free = SimpleNamespace(swing_target=np.array([0.40, -0.12, 0.0]), cost=20.0)  # own foothold in a hole
    stance = np.array([0.2, 0.1, 0.0])

    def run(costs, soft_cost=None, **changes):
        calls.clear()
        kinds.clear()
        stack = ControllerStack(StackConfig(foothold_footprint=0.12, **changes))
        stack.perception.footprint_candidates = lambda *a, **k: cands
        stack._perceive_foothold(replan_costing(costs, soft_cost), "left", stance, free, 0.0)
        return list(calls), stack

    costly = {0: 2000.0, 1: 2000.0, 2: 60.0, 3: 30.0, 4: 40.0}
    order, stack = run(costly)
    assert order == [0] and stack.gated_pins == 0  # off: the nearest feasible pin
    order, stack = run(costly, foothold_cost_gate=5.0)  # gate 100: candidate 1 is skipped (< 5 cm)
    assert order == [0, 2] and (stack.gated_pins, stack.gated_pins_replaced) == (1, 1)
    order, stack = run({0: 2000.0, 1: 0.0, 2: 500.0, 3: None, 4: 800.0}, foothold_cost_gate=5.0)
    assert order == [0, 2, 3, 4, 2]  # none within the gate: the cheapest (2) re-planned last
    assert (stack.gated_pins, stack.gated_pins_replaced) == (1, 1)
    order, stack = run({0: 300.0, 1: 0.0, 2: 500.0, 3: 30.0, 4: 0.0}, foothold_cost_gate=5.0,
                       foothold_gate_tries=1)
    assert order == [0, 2, 0] and stack.gated_pins_replaced == 0  # one more try, then the cheaper
    order, stack = run({0: 90.0, 1: 0.0, 2: 0.0, 3: 0.0, 4: 0.0}, foothold_cost_gate=5.0)
    assert order == [0] and stack.gated_pins == 0  # within the gate: as without it
    with pytest.raises(ValueError, match="foothold_cost_gate"):
        StackConfig(foothold_cost_gate=0.5)

    # with pin_reach_slack: the first gated pin re-planned with the soft box, kept if the cheapest
    for soft_cost, last in ((150.0, ("soft", 0)), (900.0, ("hard", 2))):
        order, stack = run({0: 2000.0, 1: 800.0, 2: 500.0, 3: 800.0, 4: 800.0}, soft_cost,
                           foothold_cost_gate=5.0, pin_reach_slack=1e4)
        steps = list(zip(kinds, order))
        assert steps[-1] == last and ("soft", 0) in steps and stack.gated_pins_soft == 1


@pytest.mark.slow
def test_step_timing_advance_in_closed_loop_plans_to_the_advanced_touchdown():
    """Walking with a sideways push and ``step_timing_advance``: touchdowns are advanced, every MPC plan in
    single stance touches down at the FSM's planned touchdown as it was at the solve, and the swing foot
    lands early (the FSM's "early" touchdowns)."""
    from srbd.closed_loop import WALK_RESIDUALS, WALK_STACK, make_sim

    # the residual handling step timing was built and measured with (before the twelfth session's "stride",
    # which takes the 60 N push without an early touchdown)
    overrides = WALK_STACK + "," + WALK_RESIDUALS + ",offset_at_switch=last_sample,step_timing_advance=0.02"
    cfg = stack_config(overrides, speed=0.5, residuals=True)
    stack = ControllerStack(cfg)
    checked = []
    update = stack.mpc.update

    def checking_update(t, x, stance, phase, *args, **kwargs):
        planned = stack.gait.fsm.planned_touchdown
        sol = update(t, x, stance, phase, *args, **kwargs)
        if sol.ok and planned - t > cfg.mpc.min_remaining:
            checked.append(sol.touchdown_time - (planned - t))
        return sol

    stack.mpc.update = checking_update
    sim = make_sim(cfg, cassie=stack.cassie)
    result = run_closed_loop(stack, sim, 4.0, push=(2.5, np.array([0.0, 60.0, 0.0]), 0.1))
    sim.close()
    assert not result.fell
    assert stack.touchdowns_advanced > 0 and stack.touchdown_advance_s > 0
    assert len(checked) > 50 and np.abs(checked).max() < 1e-9
    assert sum(1 for e in result.fsm_events if e[1] == "early") > 0


def test_touchdown_force_ramp_blends_the_measured_touchdown_force_into_the_plan():
    """Walking with ``touchdown_force_ramp``: at every single-stance tick the wrench sent to the OSC is,
    within the ramp after a switch, the stance foot's measured force at the switch (the previous tick's
    readout) blended linearly into the MPC's input and the moment scaled from zero; after the ramp, the
    MPC's input."""
    from srbd.closed_loop import WALK_RESIDUALS, WALK_STACK
    from srbd.stack import MODE_CODE

    ramp = 0.02
    cfg = stack_config(WALK_STACK + "," + WALK_RESIDUALS + f",touchdown_force_ramp={ramp}", speed=0.5,
                       residuals=True)
    result, stack, sim = simulate(cfg, 1.9)
    sim.close()
    assert not result.fell
    L = result.log
    t, mode = L["t"], L["mode"]
    foot = {MODE_CODE["left"]: 0, MODE_CODE["right"]: 1}  # log mode code -> index in the per-foot arrays
    switches = [j for j in range(1, len(t)) if mode[j] != 0 and mode[j] != mode[j - 1]]
    assert len(switches) >= 3  # the first stance and at least two single-to-single switches
    inside = after = 0
    for a, b in zip(switches, switches[1:] + [len(t)]):
        f0 = L["force"][a - 1, foot[int(mode[a])]]
        for k in range(a, b):
            if mode[k] == 0:
                break
            s = min((t[k] - t[a]) / ramp, 1.0)
            expected = np.concatenate([f0 + s * (L["u_cmd"][k, :3] - f0), s * L["u_cmd"][k, 3:]])
            np.testing.assert_allclose(L["u_osc"][k], expected, rtol=1e-9, atol=1e-9)
            inside += s < 1
            after += s >= 1
    assert inside >= 3 * int(ramp / cfg.dt) - 3 and after > 1000
    # the blend is not idle: at every switch the measured force differs from the plan's by over 20 N
    for a in switches:
        assert np.abs(L["force"][a - 1, foot[int(mode[a])]] - L["u_cmd"][a, :3]).max() > 20.0


def test_without_a_touchdown_ramp_the_osc_gets_the_mpc_input(short_run):
    result, _ = short_run
    L = result.log
    single = L["mode"] != 0
    assert single.sum() > 300
    np.testing.assert_array_equal(L["u_osc"][single], L["u_cmd"][single])
    assert not L["u_osc"][~single].any()
