"""MPC step latency (parameter refresh + solve) on a realistic sequence of problems; numbers, never a test.

``mpc_latency(modes, knots, solver, cone, repeats)`` replays ``repeats`` MPC steps recorded from walking at
0.5 m/s on the nonlinear SRBD (with random dense residuals, as an estimator would supply), through one
``SrbdMpc``, and reports the wall time of ``solve`` and how far the first-knot input is from a tight
(tol 1e-9) Clarabel reference on the same QP. ``rebuild="solver"`` sets a new solver up on every step instead
of updating it (for OSQP: setup, factorization and a cold start on every step, what a wrapper without a
persistent workspace does, e.g. Drake's stock ``OsqpSolver`` as dairlib's ``FastOsqpSolver`` notes
describe it); ``rebuild="all"`` also rebuilds the CasADi transcription. ``osqp_warm_start=False`` keeps one
OSQP workspace (data updated in place) but cold-starts its iterates on every solve.

    python -m ocp.benchmark            # a small table on stdout
"""

from __future__ import annotations

import time
from functools import lru_cache
from typing import Any

import numpy as np

from ocp.config import MpcConfig
from ocp.mpc import SrbdMpc
from ocp.solvers import OsqpAdapter
from srbd.model import SrbdModel
from srbd.params import SrbdParams


@lru_cache(maxsize=1)
def _cassie_params() -> SrbdParams:
    try:
        return SrbdParams.from_cassie()
    except Exception:  # pragma: no cover - falls back to Cassie's numbers if the description cannot load
        return SrbdParams(
            mass=32.94, inertia=[[2.037, 0.0, -0.421], [0.0, 1.740, 0.0], [-0.421, 0.0, 0.912]],
            com=[0.0, 0.0, 0.829], feet=[[0.0, 0.135, 0.0], [0.0, -0.135, 0.0]],
        )


def record_scenario(model: SrbdModel, config: MpcConfig, steps: int, seed: int = 0, mpc_dt: float = 0.02,
                    velocity: tuple[float, float] = (0.5, 0.0), residual_scale: float = 0.02) -> list[dict]:
    """``steps`` solve() keyword sets from a closed loop (Clarabel MPC on the full nonlinear SRBD, RK4 at
    1 kHz, MPC every ``mpc_dt`` s, feet landing on the plan) with seeded random residuals."""
    rng = np.random.default_rng(seed)
    plant = SrbdModel(model.params, variant="full")
    mpc = SrbdMpc(model, config.replace(cone="soc"), solver="clarabel")
    dt = 0.001
    x, _, _ = model.nominal("left")
    stance, phase, foot = "left", 0.0, model.params.feet[0].copy()
    out: list[dict] = []
    sol, t_sol, t = None, 0.0, 0.0
    every = max(int(round(mpc_dt / dt)), 1)
    k = 0
    while len(out) < steps:
        if k % every == 0 or sol is None:
            residuals = (
                rng.normal(0, residual_scale, (12, 15)),
                rng.normal(0, residual_scale * 1e-2, (12, 5)),
                rng.normal(0, residual_scale, 12),
            )
            kwargs = dict(x0=x.copy(), phase=phase, stance=stance, stance_foot=foot.copy(), velocity=velocity,
                          residuals=residuals)
            out.append(kwargs)
            sol, t_sol = mpc.solve(**{**kwargs, "residuals": None}), t
        u = sol.input_at(t - t_sol)
        k1 = plant(x, foot, u)
        k2 = plant(x + dt / 2 * k1, foot, u)
        k3 = plant(x + dt / 2 * k2, foot, u)
        k4 = plant(x + dt * k3, foot, u)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        phase += dt
        t += dt
        k += 1
        if phase >= config.mode_duration - 1e-9:
            foot, phase, sol = sol.swing_target.copy(), 0.0, None
            stance = "right" if stance == "left" else "left"
        if not np.all(np.isfinite(x)) or abs(x[3]) > 0.5 or abs(x[4]) > 0.5:  # fell: restart from rest
            x, _, _ = model.nominal("left")
            stance, phase, foot, sol = "left", 0.0, model.params.feet[0].copy(), None
    return out


def mpc_latency(modes: int = 2, knots: int = 5, solver: str = "clarabel", cone: str = "soc",
                repeats: int = 200, rebuild: str = "none", residual_structure: str = "dense", seed: int = 0,
                params: SrbdParams | None = None, osqp_warm_start: bool = True, skip: int = 0,
                **config_changes: Any) -> dict[str, Any]:
    """Latency of ``SrbdMpc.solve`` over ``repeats`` recorded steps (see the module docstring).

    ``skip`` > 0: record ``skip + repeats`` steps, solve the first ``skip`` in order untimed (the start from
    rest: the first stance, accelerating, is an easy stretch for OSQP, ~50 iterations against 150-1000 once
    walking) and time the rest, the solver state carried over as in a running loop. ``skip`` = 0: warm up on
    the first 5 steps, then time all from the first.

    ``osqp_warm_start=False`` (solver "osqp" only) replaces the MPC's OSQP adapter by one with
    ``warm_starting=False`` (same eps, polishing and iteration limit): every solve starts from zero.

    Returns ``median_ms``, ``p90_ms``, ``p99_ms``, ``mean_ms`` (wall time of one step), ``times_ms`` (every
    step's wall time, in order), ``median_cpu_ms``/``p90_cpu_ms``/``p99_cpu_ms``
    (process CPU time of one step: the machine is shared, so wall time includes waiting for a core),
    ``refresh_ms`` and ``solver_ms``
    (medians of the parts), ``iterations`` (median) and ``max_iterations``, ``statuses`` (counts),
    ``force_err_N`` (median and ``force_err_max_N``: |u[0] − u_ref[0]| over the force components against
    Clarabel at tol 1e-9 on the same QP), ``objective_rel_err`` (median), problem size ``n``, ``m``,
    ``nnz_A`` and ``build_s`` (construction time).
    """
    if rebuild not in ("none", "solver", "all"):
        raise ValueError(f"rebuild must be one of ('none', 'solver', 'all'), got {rebuild!r}")
    if int(skip) != skip or skip < 0:
        raise ValueError(f"skip must be a non-negative integer, got {skip!r}")
    skip = int(skip)
    if not osqp_warm_start and (solver != "osqp" or rebuild != "none"):
        raise ValueError("osqp_warm_start=False needs solver='osqp' and rebuild='none' (a rebuilt OSQP "
                         "solver starts cold anyway)")
    params = _cassie_params() if params is None else params
    model = SrbdModel(params)
    config = MpcConfig(n_modes=modes, knots_per_mode=knots, cone=cone, residual_structure=residual_structure,
                       **config_changes)
    scenario = record_scenario(model, config, skip + repeats, seed=seed)
    start = time.perf_counter()
    mpc = SrbdMpc(model, config, solver=solver, rebuild_solver=rebuild == "solver")
    if not osqp_warm_start:
        mpc.adapter = OsqpAdapter(mpc.qp.qp_data(), eps=config.osqp_eps, polishing=config.osqp_polishing,
                                  max_iter=config.osqp_max_iter, warm_starting=False)
    build_s = time.perf_counter() - start
    reference = SrbdMpc(model, config.replace(clarabel_tol=1e-9, max_iter=200), solver="clarabel")
    if skip:  # the run-in, untimed; the timed steps continue from it
        for kwargs in scenario[:skip]:
            mpc.solve(**kwargs)
        scenario = scenario[skip:]
    else:
        for kwargs in scenario[:5]:  # warm up caches and allocators
            mpc.solve(**kwargs)
        mpc.reset()

    times, cpu, refresh, solver_times, iters, statuses, force_err, obj_err = [], [], [], [], [], {}, [], []
    for kwargs in scenario:
        c0, t0 = time.process_time(), time.perf_counter()
        if rebuild == "all":
            mpc = SrbdMpc(model, config, solver=solver)
        sol = mpc.solve(**kwargs)
        cpu.append(time.process_time() - c0)
        times.append(time.perf_counter() - t0)
        refresh.append(sol.refresh_time)
        solver_times.append(sol.solver_time)
        iters.append(sol.iterations)
        statuses[sol.status] = statuses.get(sol.status, 0) + 1
        ref = reference.solve(**kwargs)
        if sol.ok and ref.ok:
            force_err.append(float(np.abs(sol.u[0, :3] - ref.u[0, :3]).max()))
            data = reference.qp_data()
            obj_ref = data.objective(ref.info["w"])
            obj_err.append(abs(data.objective(sol.info["w"]) - obj_ref) / max(abs(obj_ref), 1e-9))
    ms = np.array(times) * 1e3
    return {
        "modes": modes, "knots": knots, "solver": solver, "cone": cone, "rebuild": rebuild,
        "residual_structure": residual_structure, "repeats": repeats, "skip": skip,
        "osqp_warm_start": bool(osqp_warm_start),
        "median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)),
        "p99_ms": float(np.percentile(ms, 99)), "mean_ms": float(ms.mean()), "times_ms": ms.tolist(),
        "median_cpu_ms": float(np.median(cpu) * 1e3), "p90_cpu_ms": float(np.percentile(cpu, 90) * 1e3),
        "p99_cpu_ms": float(np.percentile(cpu, 99) * 1e3), "cpu_ms": (np.array(cpu) * 1e3).tolist(),
        "refresh_ms": float(np.median(refresh) * 1e3), "solver_ms": float(np.median(solver_times) * 1e3),
        "iterations": float(np.median(iters)), "max_iterations": int(np.max(iters)), "statuses": statuses,
        "force_err_N": float(np.median(force_err)) if force_err else float("nan"),
        "force_err_max_N": float(np.max(force_err)) if force_err else float("nan"),
        "objective_rel_err": float(np.median(obj_err)) if obj_err else float("nan"),
        "n": mpc.qp.n, "m": mpc.qp.m, "nnz_A": mpc.qp.nnz_A, "build_s": build_s,
        "config": {k: v for k, v in config.to_dict().items()},
    }


def main() -> None:  # pragma: no cover - a convenience table
    rows = []
    for modes, knots in ((2, 5), (2, 10)):
        for kwargs in (
            dict(solver="clarabel", cone="soc"),
            dict(solver="clarabel", cone="soc", residual_structure="sparse"),
            dict(solver="clarabel", cone="pyramid"),
            dict(solver="osqp", cone="pyramid"),
            dict(solver="osqp", cone="pyramid", osqp_warm_start=False),
            dict(solver="osqp", cone="pyramid", rebuild="solver"),
            dict(solver="osqp", cone="pyramid", osqp_eps=1e-3, osqp_polishing=False),
            dict(solver="clarabel", cone="soc", rebuild="solver"),
            dict(solver="clarabel", cone="soc", rebuild="all"),
        ):
            r = mpc_latency(modes, knots, repeats=10 if kwargs.get("rebuild") == "all" else 100, **kwargs)
            rows.append(r)
            print(f"{modes}x{knots} {kwargs}: median {r['median_ms']:.2f} ms, p90 {r['p90_ms']:.2f} ms, "
                  f"p99 {r['p99_ms']:.2f} ms, "
                  f"cpu median {r['median_cpu_ms']:.2f} ms p99 {r['p99_cpu_ms']:.2f} ms, "
                  f"refresh {r['refresh_ms']:.3f} ms, iters {r['iterations']:.0f}, "
                  f"|du0| {r['force_err_N']:.2e} N (max {r['force_err_max_N']:.2e}), {r['statuses']}",
                  flush=True)
        here = [r for r in rows if (r["modes"], r["knots"]) == (modes, knots)]
        base = next(r for r in here if r["solver"] == "clarabel" and r["cone"] == "pyramid"
                    and r["rebuild"] == "none")
        for r in here:
            if r["solver"] == "osqp":
                kind = ("fresh setup" if r["rebuild"] == "solver"
                        else "warm" if r["osqp_warm_start"] else "cold")
                eps = r["config"]["osqp_eps"]
                print(f"{modes}x{knots} speed-up of Clarabel (pyramid, same QP) vs OSQP eps {eps:g} {kind}: "
                      f"{r['median_ms'] / base['median_ms']:.2f}x (medians, not interleaved)", flush=True)


if __name__ == "__main__":  # pragma: no cover
    main()
