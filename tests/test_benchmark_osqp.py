"""OSQP warm vs cold start (the benchmark's ``osqp_1e-7_cold_*`` rows): the option really changes where OSQP
starts, and cold- and warm-started OSQP reach the same solution as Clarabel on the same QP. No timing."""

from __future__ import annotations

import numpy as np
import pytest

from ocp.benchmark import _cassie_params, mpc_latency, record_scenario
from ocp.config import MpcConfig
from ocp.mpc import SrbdMpc
from ocp.solvers import ClarabelAdapter, OsqpAdapter
from srbd.model import SrbdModel

#: first-knot force agreement with tight Clarabel on the same QP (N); the benchmark's SAME_SOLUTION_N
FORCE_TOL_N = 1.0


@pytest.fixture(scope="module")
def qps():
    """Three recorded pyramid QPs of the 2 x 5 MPC (the benchmark's scenario) and the MPC that built them."""
    model = SrbdModel(_cassie_params())
    cfg = MpcConfig(n_modes=2, knots_per_mode=5, cone="pyramid")
    mpc = SrbdMpc(model, cfg, solver="clarabel")
    out = []
    for kwargs in record_scenario(model, cfg, 3, seed=1):
        mpc.solve(**kwargs)
        out.append(mpc.qp_data())
    return mpc, out


def test_cold_start_resets_iterates(qps):
    """Re-solving the same QP: warm OSQP starts at the solution and stops at its first termination check
    (25 iterations); cold OSQP starts from zero again and needs more; both return the same point."""
    _, datas = qps
    for data in datas:
        warm, cold = OsqpAdapter(data, warm_starting=True), OsqpAdapter(data, warm_starting=False)
        assert warm.warm_starting and not cold.warm_starting
        w1, w2 = warm.solve(), warm.solve()
        c1, c2 = cold.solve(), cold.solve()
        assert w1.status == w2.status == c1.status == c2.status == "solved"
        # the first solve starts from zero in both
        assert w1.iterations == c1.iterations
        np.testing.assert_allclose(w1.w, c1.w, atol=1e-12)
        assert w2.iterations <= 25 < c2.iterations
        np.testing.assert_allclose(c2.w, w2.w, atol=1e-6)


def test_cold_warm_clarabel_same_solution(qps):
    """Independent oracle: Clarabel at tol 1e-9 on the same QP; warm and cold OSQP (eps 1e-7, polishing)
    over a sequence of QPs (warm carries the previous QP's solution) agree with it."""
    mpc, datas = qps
    warm, cold = OsqpAdapter(datas[0], warm_starting=True), OsqpAdapter(datas[0], warm_starting=False)
    for data in datas:
        ref = ClarabelAdapter(data, tol=1e-9, max_iter=200).solve()
        assert ref.status == "solved"
        f_ref = mpc.qp.unpack(ref.w)[1][0, :3]  # newtons (the QP's forces are scaled)
        for adapter in (warm, cold):
            adapter.update(q=data.q, A_data=data.A.data, b=data.b)
            res = adapter.solve()
            assert res.status == "solved"
            f0 = mpc.qp.unpack(res.w)[1][0, :3]
            assert np.abs(f0 - f_ref).max() < FORCE_TOL_N, (adapter.warm_starting, f0, f_ref)
            assert res.objective == pytest.approx(ref.objective, rel=1e-4, abs=1e-6)


def test_mpc_latency_cold_row():
    """``mpc_latency(osqp_warm_start=False)``: flagged, every step solved, same solution as the reference."""
    r = mpc_latency(modes=2, knots=3, solver="osqp", cone="pyramid", repeats=4, osqp_warm_start=False)
    assert r["osqp_warm_start"] is False and r["statuses"] == {"solved": 4}
    assert r["force_err_max_N"] < FORCE_TOL_N
    assert len(r["times_ms"]) == 4 and r["p90_ms"] == pytest.approx(float(np.percentile(r["times_ms"], 90)))


@pytest.mark.parametrize("kwargs", [dict(solver="clarabel", cone="soc"),
                                    dict(solver="osqp", cone="pyramid", rebuild="solver")])
def test_mpc_latency_rejects_cold_without_osqp_update(kwargs):
    with pytest.raises(ValueError, match="osqp_warm_start"):
        mpc_latency(modes=2, knots=3, repeats=2, osqp_warm_start=False, **kwargs)


def test_mpc_latency_skip_times_the_steps_after_the_run_in():
    """``skip``: the timed steps are the scenario's steps after the run-in (recording ``skip + repeats``,
    dropping the first ``skip``): the reference comparison runs on those, and OSQP needs more iterations
    there than on the start from rest."""
    rest = mpc_latency(modes=2, knots=5, solver="osqp", cone="pyramid", repeats=6)
    walking = mpc_latency(modes=2, knots=5, solver="osqp", cone="pyramid", repeats=6, skip=25)
    assert walking["skip"] == 25 and len(walking["times_ms"]) == 6
    assert walking["statuses"] == {"solved": 6} and walking["force_err_max_N"] < FORCE_TOL_N
    assert walking["iterations"] > rest["iterations"]
    with pytest.raises(ValueError, match="skip"):
        mpc_latency(modes=2, knots=3, repeats=2, skip=-1)
