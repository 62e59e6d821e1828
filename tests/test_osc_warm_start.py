"""Warm-started OSC active set (``OscConfig.warm_start``): the previous solve's active set, verified by the
optimality conditions, gives the same optimum as the cold dual active-set solve and as Clarabel (an
independent interior-point solver on the same QP, ``active_set_iterations=0``), and a stale active set is
rejected (the cold solve decides)."""

import numpy as np
import pytest

from ocp.osc import OscConfig, WholeBodyQp

NV, NA, K = 12, 6, 2  # velocity dofs, actuated joints, contact points (one line foot)


def _problem(seed: int):
    """A feasible QP: a feasible point (accelerations, forces inside the cone, torques inside the limits)
    fixes ``h`` and the contact drift; random task targets far from it make inequalities active."""
    rng = np.random.default_rng(seed)
    L = rng.normal(size=(NV, NV))
    M = L @ L.T + NV * np.eye(NV)
    S = np.zeros((NV, NA))
    S[NV - NA + np.arange(NA), np.arange(NA)] = 1.0
    Jc = rng.normal(size=(3 * K, NV))
    vdot = rng.normal(size=NV)
    lam = np.tile([5.0, -3.0, 60.0], K)
    tau_limit = np.full(NA, 40.0)
    tau = rng.uniform(-20.0, 20.0, NA)
    h = S @ tau + Jc.T @ lam - M @ vdot
    dc = Jc @ vdot
    Jt = rng.normal(size=(NV, NV))
    at = rng.normal(scale=200.0, size=NV)
    return dict(M=M, h=h, S=S, Jc=Jc, dc=dc, Jl=np.zeros((0, NV)), dl=np.zeros(0), tau_limit=tau_limit,
                tasks=[(Jt, at, 1.0)])


def _solve(qp, p, targets=None):
    tasks = p["tasks"] if targets is None else [(p["tasks"][0][0], targets, 1.0)]
    return qp.solve(p["M"], p["h"], p["S"], p["Jc"], p["dc"], p["Jl"], p["dl"], tasks, p["tau_limit"],
                    force_scale=50.0)


def _active_problem():
    for seed in range(50):
        p = _problem(seed)
        if _solve(WholeBodyQp(OscConfig(warm_start=False)), p).path == "active-set":
            return p
    raise AssertionError("no seed gives an active-set problem")


@pytest.mark.parametrize("step", [1e-3, 1e-1])
def test_warm_start_equals_cold_and_clarabel(step):
    p = _active_problem()
    warm = WholeBodyQp(OscConfig())
    assert _solve(warm, p).path == "active-set" and warm.warm_hits == 0  # cold, records its active set
    rng = np.random.default_rng(7)
    targets = p["tasks"][0][1] + step * rng.normal(size=NV)  # the next tick: slightly different targets
    sol = _solve(warm, p, targets)
    cold = _solve(WholeBodyQp(OscConfig(warm_start=False)), p, targets)
    ref = _solve(WholeBodyQp(OscConfig(active_set_iterations=0)), p, targets)
    assert sol.path == cold.path == "active-set" and ref.path == "clarabel"
    assert warm.warm_hits == 1  # the small change kept the active set
    for a, b in ((sol.vdot, cold.vdot), (sol.contact_forces, cold.contact_forces), (sol.tau, cold.tau)):
        assert np.allclose(a, b, rtol=1e-9, atol=1e-7)
    assert np.allclose(sol.tau, ref.tau, atol=1e-3 * np.max(p["tau_limit"]))
    assert np.allclose(sol.contact_forces, ref.contact_forces, atol=1e-3 * 60.0)


def test_stale_active_set_is_rejected():
    p = _active_problem()
    warm = WholeBodyQp(OscConfig())
    _solve(warm, p)
    # a very different tick: the previous active set is not optimal any more
    targets = -p["tasks"][0][1]
    sol = _solve(warm, p, targets)
    cold = _solve(WholeBodyQp(OscConfig(warm_start=False)), p, targets)
    assert warm.warm_hits == 0
    assert sol.path == cold.path
    assert np.allclose(sol.tau, cold.tau, rtol=1e-9, atol=1e-7)
    assert np.allclose(sol.vdot, cold.vdot, rtol=1e-9, atol=1e-7)
