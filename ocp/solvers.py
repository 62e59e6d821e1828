"""Solver adapters over ``QpData``: Clarabel (main, exact second-order cones) and OSQP (reference, linear
cones only). Each is set up once on a QP and then only gets new numbers (same sparsity pattern).

Both return a ``SolverResult`` with a normalized ``status``: "solved", "solved_inaccurate", "infeasible",
"unbounded", "max_iterations", "max_time", "failed".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ocp.transcription import QpData

SOLVERS = ("clarabel", "osqp")


@dataclass(frozen=True)
class SolverResult:
    """Primal ``w`` (n), dual ``y`` (m; sign conventions of the solver), status, iterations, objective
    (½wᵀPw + qᵀw), solver-reported time (s)."""

    w: np.ndarray
    y: np.ndarray
    status: str
    iterations: int
    objective: float
    solver_time: float
    raw_status: str

    @property
    def ok(self) -> bool:
        return self.status in ("solved", "solved_inaccurate")


_CLARABEL_STATUS = {
    "Solved": "solved",
    "AlmostSolved": "solved_inaccurate",
    "PrimalInfeasible": "infeasible",
    "AlmostPrimalInfeasible": "infeasible",
    "DualInfeasible": "unbounded",
    "AlmostDualInfeasible": "unbounded",
    "MaxIterations": "max_iterations",
    "MaxTime": "max_time",
}


class ClarabelAdapter:
    """Clarabel interior point on ``data``; ``update(q, A_data, b)`` then ``solve()``.

    Presolve and zero-dropping are off so that data updates keep the pattern (DESIGN §7); ``tol`` sets the
    gap and feasibility tolerances; ``refinement`` toggles iterative refinement of the KKT solves.
    """

    name = "clarabel"

    def __init__(self, data: QpData, tol: float = 1e-7, max_iter: int = 50, time_limit: float = np.inf,
                 refinement: bool = True):
        import clarabel

        self._clarabel = clarabel
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.presolve_enable = False
        settings.input_sparse_dropzeros = False
        settings.chordal_decomposition_enable = False
        settings.tol_gap_abs = tol
        settings.tol_gap_rel = tol
        settings.tol_feas = tol
        settings.max_iter = int(max_iter)
        settings.iterative_refinement_enable = bool(refinement)
        if np.isfinite(time_limit):
            settings.time_limit = float(time_limit)
        cones = []
        for kind, dim in data.cones:
            if kind == "zero":
                cones.append(clarabel.ZeroConeT(dim))
            elif kind == "nonneg":
                cones.append(clarabel.NonnegativeConeT(dim))
            elif kind == "soc":
                cones.append(clarabel.SecondOrderConeT(dim))
            else:
                raise ValueError(f"unknown cone kind {kind!r}")
        self.nnz_A = data.A.nnz
        self.n, self.m = data.n, data.m
        self.solver = clarabel.DefaultSolver(data.P, data.q, data.A, data.b, cones, settings)
        if not self.solver.is_data_update_allowed():
            raise RuntimeError("Clarabel refuses data updates (presolve or zero-dropping active)")

    def update(self, q: np.ndarray | None = None, A_data: np.ndarray | None = None,
               b: np.ndarray | None = None) -> None:
        if A_data is not None and len(A_data) != self.nnz_A:
            raise ValueError(f"A_data has {len(A_data)} entries, the pattern has {self.nnz_A}")
        kwargs = {k: v for k, v in (("q", q), ("A", A_data), ("b", b)) if v is not None}
        self.solver.update(**kwargs)

    def solve(self) -> SolverResult:
        sol = self.solver.solve()
        raw = str(sol.status)
        status = _CLARABEL_STATUS.get(raw, "failed")
        return SolverResult(
            w=np.asarray(sol.x, dtype=float),
            y=np.asarray(sol.z, dtype=float),
            status=status,
            iterations=int(sol.iterations),
            objective=float(sol.obj_val),
            solver_time=float(sol.solve_time),
            raw_status=raw,
        )


def _osqp_status(raw: str) -> str:
    raw = raw.lower()
    if raw == "solved":
        return "solved"
    if raw.startswith("solved inaccurate"):
        return "solved_inaccurate"
    if "primal infeasible" in raw:
        return "infeasible"
    if "dual infeasible" in raw:
        return "unbounded"
    if "maximum iterations" in raw:
        return "max_iterations"
    if "time limit" in raw:
        return "max_time"
    return "failed"


class OsqpAdapter:
    """OSQP (ADMM) on ``data`` in its ``l ≤ A w ≤ u`` form (no second-order cones: use the pyramid).

    osqp 1.x settings: ``eps_abs = eps_rel = eps``, ``polishing``, ``max_iter``, ``warm_starting`` (default
    on: each solve starts from the previous solution; off: OSQP's ``osqp_solve`` cold-starts x, z, y at zero
    on every solve, as a freshly set-up solver does, while keeping the factorization and the last adapted
    rho).
    ``update`` checks the lengths itself, since OSQP only prints an error on a wrong length and keeps the old
    data.
    """

    name = "osqp"

    def __init__(self, data: QpData, eps: float = 1e-7, polishing: bool = True, max_iter: int = 20000,
                 time_limit: float = 0.0, warm_starting: bool = True):
        import osqp

        self._osqp = osqp
        lower, upper = data.bounds()
        self._cones = data.cones
        self.nnz_A = data.A.nnz
        self.n, self.m = data.n, data.m
        self.warm_starting = bool(warm_starting)
        settings = dict(eps_abs=eps, eps_rel=eps, polishing=polishing, max_iter=int(max_iter), verbose=False,
                        warm_starting=bool(warm_starting))
        if time_limit > 0:
            settings["time_limit"] = float(time_limit)
        self.solver = osqp.OSQP()
        self.solver.setup(data.P, data.q, data.A, lower, upper, **settings)
        self._lower, self._upper = lower.copy(), upper.copy()

    def update(self, q: np.ndarray | None = None, A_data: np.ndarray | None = None,
               b: np.ndarray | None = None) -> None:
        kwargs = {}
        if q is not None:
            if len(q) != self.n:
                raise ValueError(f"q has {len(q)} entries, expected {self.n}")
            kwargs["q"] = np.array(q, dtype=float)
        if A_data is not None:
            if len(A_data) != self.nnz_A:
                raise ValueError(f"A_data has {len(A_data)} entries, the pattern has {self.nnz_A}")
            kwargs["Ax"] = np.array(A_data, dtype=float)
        if b is not None:
            if len(b) != self.m:
                raise ValueError(f"b has {len(b)} entries, expected {self.m}")
            row = 0
            for kind, dim in self._cones:
                sl = slice(row, row + dim)
                self._upper[sl] = b[sl]
                if kind == "zero":
                    self._lower[sl] = b[sl]
                row += dim
            kwargs["l"], kwargs["u"] = self._lower, self._upper
        self.solver.update(**kwargs)

    def solve(self) -> SolverResult:
        res = self.solver.solve(raise_error=False)
        raw = str(res.info.status)
        w = np.asarray(res.x, dtype=float)
        return SolverResult(
            w=w.copy(),
            y=np.asarray(res.y, dtype=float).copy(),
            status=_osqp_status(raw),
            iterations=int(res.info.iter),
            objective=float(res.info.obj_val),
            solver_time=float(res.info.run_time),
            raw_status=raw,
        )


def make_adapter(data: QpData, solver: str, config) -> ClarabelAdapter | OsqpAdapter:
    """Adapter named ``solver`` ("clarabel"/"osqp") with the tolerances of an ``MpcConfig``."""
    if solver == "clarabel":
        return ClarabelAdapter(data, tol=config.clarabel_tol, max_iter=config.max_iter,
                               refinement=config.clarabel_refinement)
    if solver == "osqp":
        return OsqpAdapter(data, eps=config.osqp_eps, polishing=config.osqp_polishing,
                           max_iter=config.osqp_max_iter)
    raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
