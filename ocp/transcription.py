"""Trapezoidal-collocation transcription of the SRBD MPC (report eq 6) into solver-neutral conic QP data.

Built once with CasADi: the decision vector ``w``, the parameters (everything that changes from one MPC
step to the next) and the linear constraints/quadratic cost are symbolic; ``casadi.jacobian``/``hessian``
give ``P, q, A, b`` whose sparsity is structural, so it never changes with the parameter values (a residual
entry that happens to be 0 stays a non-zero). Each MPC step fills the parameter arrays in place and
evaluates one CasADi Function through its zero-copy buffer into preallocated ``A.data``, ``b``, ``q``.

QP (Clarabel's form): ``min ½ wᵀPw + qᵀw  s.t.  A w + s = b,  s ∈ K``, K = zero cone (dynamics, foothold
heights), non-negative cone (force/moment bounds, centre of pressure if chosen, reach box, foothold region,
pyramid if chosen), then one 3-D second-order cone ``(μ f_z, f_x, f_y)`` per interval (exact friction cone).

Decision vector (in this order): for each interval t = 1..T the scaled input ``u_t / S`` (5) and the knot
state ``x_t`` (12), then one foothold ``r_i`` (3) for each planned mode i = 1..M−1 (then, with a soft reach
box, one slack (3, m) per reach-box knot, ≥ 0, L1-penalized). ``S = (m g, m g, m g,
m g l, m g l)`` makes the forces O(1). Interval t (mode i(t)) obeys

    x_t − x_{t−1} = h_t/2 · (Ā_t ([x_{t−1}; r_i] + [x_t; r_i]) + 2 B̄_t S u_t + 2 b̄_t),

``Ā_t = A_s + Â_t``, ``B̄_t = B_s + B̂_t``, ``b̄_t = b_s + b̂_t`` (s = stance of mode i), ``x_0`` and ``r_0``
(the current stance foot) parameters.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ocp.config import MpcConfig
from srbd.model import SLICE_P, SrbdModel

NX, NU, NR = 12, 5, 3


@dataclass(frozen=True)
class QpData:
    """One conic QP: ``min ½ wᵀPw + qᵀw`` s.t. ``A w + s = b``, ``s ∈ K``.

    ``P`` upper-triangular CSC (n×n), ``A`` CSC (m×n); ``cones`` = ((kind, dim), ...) in row order, kind in
    "zero", "nonneg", "soc". Plain scipy/numpy, so any solver can be checked against it.
    """

    P: sp.csc_matrix
    q: np.ndarray
    A: sp.csc_matrix
    b: np.ndarray
    cones: tuple[tuple[str, int], ...]

    @property
    def n(self) -> int:
        return self.A.shape[1]

    @property
    def m(self) -> int:
        return self.A.shape[0]

    def objective(self, w: np.ndarray) -> float:
        """½ wᵀPw + qᵀw with the full symmetric P."""
        pw = self.P @ w + self.P.T @ w - self.P.diagonal() * w
        return float(0.5 * w @ pw + self.q @ w)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(l, u)`` of the equivalent ``l ≤ A w ≤ u`` form (OSQP); ValueError if a second-order cone is
        present."""
        lower, upper = np.empty(self.m), np.empty(self.m)
        row = 0
        for kind, dim in self.cones:
            sl = slice(row, row + dim)
            if kind == "zero":
                lower[sl], upper[sl] = self.b[sl], self.b[sl]
            elif kind == "nonneg":
                lower[sl], upper[sl] = -np.inf, self.b[sl]
            else:
                raise ValueError("the QP has second-order cones; use the pyramid cone for l <= Aw <= u")
            row += dim
        return lower, upper

    def cone_violation(self, w: np.ndarray) -> float:
        """Largest violation of ``b − A w ∈ K`` (absolute, in the QP's scaled units)."""
        s = self.b - self.A @ w
        worst, row = 0.0, 0
        for kind, dim in self.cones:
            seg = s[row : row + dim]
            if kind == "zero":
                worst = max(worst, float(np.abs(seg).max(initial=0.0)))
            elif kind == "nonneg":
                worst = max(worst, float(np.maximum(-seg, 0.0).max(initial=0.0)))
            else:
                worst = max(worst, float(np.linalg.norm(seg[1:]) - seg[0]))
            row += dim
        return worst


class CollocationQp:
    """The transcription of one (model, config): symbolic build, parameter workspace and refresh.

    ``params`` maps each parameter name to its (writable) numpy array; set them, call ``refresh()``, read
    ``A_data``/``b``/``q`` (updated in place) or ``qp_data()``. Layout: ``u_index[t]``, ``x_index[t]``,
    ``r_index[i-1]`` are the slices of the decision vector.
    """

    def __init__(self, model: SrbdModel, config: MpcConfig):
        self.model = model
        self.config = config
        gait = config.gait
        self.T = T = gait.n_intervals
        self.K = K = int(config.knots_per_mode)
        self.M = M = int(config.n_modes)
        params = model.params
        weight = params.weight
        self.input_scale = np.array([weight] * 3 + [weight * config.moment_scale] * 2)

        # --- layout ---------------------------------------------------------------------------------
        self.u_index = tuple(slice(t * (NU + NX), t * (NU + NX) + NU) for t in range(T))
        self.x_index = tuple(slice(t * (NU + NX) + NU, (t + 1) * (NU + NX)) for t in range(T))
        base = T * (NU + NX)
        self.r_index = tuple(slice(base + i * NR, base + (i + 1) * NR) for i in range(M - 1))
        n_slack = 2 * (M - 1) * NR if config.reach_slack > 0 else 0  # touchdown and lift-off knot per mode
        self.slack_index = slice(base + (M - 1) * NR, base + (M - 1) * NR + n_slack)
        self.n = base + (M - 1) * NR + n_slack

        # --- residual structure: which entries of [Ā | B̄ | b̄] (12×21) are parameters -----------------
        if config.residual_structure == "dense":
            mask = np.ones((NX, NX + NR + NU + 1), dtype=bool)
        else:
            mask = np.array(model.feature_mask)
        self.dyn_mask = mask
        self.dyn_rows, self.dyn_cols = np.nonzero(mask)
        n_dyn = len(self.dyn_rows)

        # --- symbols --------------------------------------------------------------------------------
        w = ca.SX.sym("w", self.n)
        # numpy shapes of the parameters (row-major); the CasADi symbol is the transpose (column-major)
        shapes = {
            "x0": (NX,), "r0": (NR,), "dyn": (T, n_dyn), "h": (T,), "xdes": (T, NX), "uref": (T, NU),
            "ground": (M - 1,), "reach_lo": (M - 1, NR), "reach_hi": (M - 1, NR), "rnom": (M - 1, NR),
            "fbox_lo": (M - 1, 2), "fbox_hi": (M - 1, 2),
        }
        sym = {k: ca.SX.sym(k, *(shape[::-1] if len(shape) == 2 else shape)) for k, shape in shapes.items()}
        names = tuple(sym)

        def u_of(t):
            return w[self.u_index[t]]

        def x_of(t):  # knot t = 0..T (0 is the parameter x0)
            return sym["x0"] if t == 0 else w[self.x_index[t - 1]]

        def r_of(i):
            return sym["r0"] if i == 0 else w[self.r_index[i - 1]]

        scale = ca.DM(self.input_scale)
        zero_rows, nonneg_rows, soc_rows = [], [], []  # expressions e(w) that must lie in the cone
        for t in range(T):
            i = t // K
            full = ca.SX.zeros(NX, NX + NR + NU + 1)
            for k, (row, col) in enumerate(zip(self.dyn_rows, self.dyn_cols)):
                full[int(row), int(col)] = sym["dyn"][k, t]
            a_bar, b_bar, c_bar = full[:, : NX + NR], full[:, NX + NR : NX + NR + NU], full[:, -1]
            z0 = ca.vertcat(x_of(t), r_of(i))
            z1 = ca.vertcat(x_of(t + 1), r_of(i))
            u_phys = scale * u_of(t)
            rhs = a_bar @ (z0 + z1) + 2 * (b_bar @ u_phys) + 2 * c_bar
            zero_rows.append(x_of(t + 1) - x_of(t) - 0.5 * sym["h"][t] * rhs)
        for i in range(1, M):
            zero_rows.append(r_of(i)[2] - sym["ground"][i - 1])

        mu = float(config.mu)
        fz_lo, fz_hi = config.fz_min / weight, config.fz_max / weight
        tau_hi = np.array(config.tau_max) / (weight * config.moment_scale)
        cop_ratio = config.cop_limit / config.moment_scale
        for t in range(T):
            u = u_of(t)
            nonneg_rows += [u[2] - fz_lo, fz_hi - u[2]]
            nonneg_rows += [tau_hi[0] - u[3], tau_hi[0] + u[3], tau_hi[1] - u[4], tau_hi[1] + u[4]]
            if config.cop_limit > 0:  # |τ_y| ≤ c f_z, in scaled units (c / l) u_fz ∓ u_τy ≥ 0
                nonneg_rows += [cop_ratio * u[2] - u[3], cop_ratio * u[2] + u[3]]
            if config.cone == "pyramid":
                mp = mu / np.sqrt(2.0)
                nonneg_rows += [mp * u[2] - u[0], mp * u[2] + u[0], mp * u[2] - u[1], mp * u[2] + u[1]]
            else:
                soc_rows.append(ca.vertcat(mu * u[2], u[0], u[1]))
        self.reach_knots = []
        slack = w[self.slack_index]
        n_reach = 0
        for i in range(1, M):
            knots = (i * K, min((i + 1) * K, T))  # touchdown and lift-off knots of mode i
            self.reach_knots.append(knots)
            for k in knots:
                offset = r_of(i) - x_of(k)[SLICE_P]
                s_k = slack[n_reach * NR : (n_reach + 1) * NR] if n_slack else 0
                nonneg_rows.append(sym["reach_hi"][:, i - 1] - offset + s_k)
                nonneg_rows.append(offset - sym["reach_lo"][:, i - 1] + s_k)
                n_reach += 1
            # absolute foothold region (xy): pins a foothold chosen by perception; wide open by default
            nonneg_rows.append(sym["fbox_hi"][:, i - 1] - r_of(i)[:2])
            nonneg_rows.append(r_of(i)[:2] - sym["fbox_lo"][:, i - 1])
        if n_slack:
            nonneg_rows.append(slack)

        expr_zero = ca.vertcat(*zero_rows)
        expr_nonneg = ca.vertcat(*nonneg_rows)
        expr_soc = ca.vertcat(*soc_rows) if soc_rows else ca.SX(0, 1)
        cones = [("zero", expr_zero.numel()), ("nonneg", expr_nonneg.numel())]
        cones += [("soc", 3)] * len(soc_rows)
        self.cones = tuple(cones)
        self.n_dynamics_rows = NX * T
        expr = ca.vertcat(expr_zero, expr_nonneg, expr_soc)
        self.m = expr.numel()

        # --- cost (eq 6a, plus the optional foothold regularization) -------------------------------
        q_w = ca.DM(np.array(config.q_diag))
        qf_w = ca.DM(np.array(config.qf_diag))
        r_w = ca.DM(np.array(config.r_diag))
        cost = 0
        for t in range(T):
            dx = x_of(t + 1) - sym["xdes"][:, t]
            du = u_of(t) - sym["uref"][:, t]
            cost += ca.dot(dx, q_w * dx) + ca.dot(du, r_w * du)
        dx = x_of(T) - sym["xdes"][:, T - 1]
        cost += ca.dot(dx, qf_w * dx)
        if config.foothold_weight > 0:
            for i in range(1, M):
                dr = r_of(i)[:2] - sym["rnom"][:2, i - 1]
                cost += config.foothold_weight * ca.dot(dr, dr)
        if n_slack:
            cost += float(config.reach_slack) * ca.sum1(slack)

        # --- QP data: A = −∂e/∂w, b = e(0); P = ∇²J (constant), q = ∇J(0) ----------------------------
        jac = ca.sparsify(-ca.jacobian(expr, w))
        b_expr = ca.substitute(expr, w, ca.SX.zeros(self.n))
        hess, grad = ca.hessian(cost, w)
        q_expr = ca.substitute(grad, w, ca.SX.zeros(self.n))
        inputs = [sym[k] for k in names]
        self.refresh_function = ca.Function(
            "mpc_qp", inputs, [jac, b_expr, q_expr], list(names), ["A", "b", "q"]
        )
        # the cost at w = 0 (the constant the QP drops): objective + constant is the full cost, comparable
        # between problems with different references or foothold boxes
        cost0 = ca.substitute(cost, w, ca.SX.zeros(self.n))
        cost_inputs = [k for k in names if ca.depends_on(cost0, sym[k])]
        self.constant_function = ca.Function("mpc_J0", [sym[k] for k in cost_inputs], [cost0], cost_inputs,
                                             ["J0"])
        self._cost_inputs = tuple(cost_inputs)
        if ca.depends_on(hess, ca.vertcat(*[ca.vec(v) for v in inputs])):
            raise RuntimeError("internal: the Hessian must not depend on the parameters")
        hess_fun = ca.Function("mpc_P", [], [ca.triu(ca.sparsify(hess))])
        p_dm = hess_fun()["o0"]
        colptr, rowind = p_dm.sparsity().get_ccs()
        self.P = sp.csc_matrix((np.array(p_dm.nonzeros()), rowind, colptr), shape=(self.n, self.n))
        a_sp = jac.sparsity()
        a_colptr, a_rowind = a_sp.get_ccs()
        self._a_indices = np.array(a_rowind, dtype=np.int64)
        self._a_indptr = np.array(a_colptr, dtype=np.int64)
        self.nnz_A = a_sp.nnz()

        # --- workspace: parameter arrays and outputs, bound zero-copy to the CasADi buffer -------------
        self.params = MappingProxyType({k: np.zeros(shape) for k, shape in shapes.items()})
        self.A_data = np.zeros(self.nnz_A)
        self.b = np.zeros(self.m)
        self.q = np.zeros(self.n)
        self._buffer, self._eval = self.refresh_function.buffer()
        for k_idx, k in enumerate(names):
            arr = self.params[k]
            assert arr.flags.c_contiguous and arr.size == sym[k].numel()
            self._buffer.set_arg(k_idx, memoryview(arr))
        for k_idx, arr in enumerate((self.A_data, self.b, self.q)):
            self._buffer.set_res(k_idx, memoryview(arr))
        self.row_nnz_dynamics = np.diff(
            sp.csr_matrix(self._matrix(np.ones(self.nnz_A)))[: self.n_dynamics_rows].indptr
        )

    # ------------------------------------------------------------------------------------------------
    def _matrix(self, data: np.ndarray) -> sp.csc_matrix:
        return sp.csc_matrix((data, self._a_indices, self._a_indptr), shape=(self.m, self.n))

    @property
    def A_pattern(self) -> tuple[np.ndarray, np.ndarray]:
        """(indices, indptr) of A's fixed CSC pattern."""
        return self._a_indices, self._a_indptr

    def set_dynamics(self, stack: np.ndarray) -> np.ndarray:
        """Fill the ``dyn`` parameter from a (T, 12, 21) stack of ``[Ā | B̄ | b̄]``; returns the (T,) norm
        of the entries outside the structure (dropped; all 0 for "dense")."""
        self.params["dyn"][:] = stack[:, self.dyn_rows, self.dyn_cols]
        if self.dyn_mask.all():
            return np.zeros(len(stack))
        return np.linalg.norm(np.where(self.dyn_mask, 0.0, stack).reshape(len(stack), -1), axis=1)

    def refresh(self) -> None:
        """Evaluate ``A_data``, ``b``, ``q`` from the current parameter arrays (in place, no allocation)."""
        self._eval()

    def cost_constant(self) -> float:
        """The cost at w = 0 for the current parameters (½wᵀPw + qᵀw + this = the transcribed cost)."""
        # a (rows, cols) parameter array is the column-major (cols, rows) symbol's buffer: pass its transpose
        return float(self.constant_function(*[self.params[k].T for k in self._cost_inputs]))

    def qp_data(self) -> QpData:
        """Copy of the current QP."""
        a = self._matrix(self.A_data.copy())
        return QpData(self.P.copy(), self.q.copy(), a, self.b.copy(), self.cones)

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x T×12, u T×5 in N and N m, footholds (M−1)×3)`` from a QP solution ``w``."""
        body = w[: self.T * (NU + NX)].reshape(self.T, NU + NX)
        u = body[:, :NU] * self.input_scale
        x = body[:, NU:].copy()
        base = self.T * (NU + NX)
        r = w[base : base + (self.M - 1) * NR].reshape(self.M - 1, NR).copy()
        return x, u, r

    def reach_violation(self, w: np.ndarray) -> float:
        """Largest reach-box violation (m) of a solution ``w`` (0 with the hard box)."""
        return float(w[self.slack_index].max(initial=0.0))

    def pack(self, x: np.ndarray, u: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Inverse of ``unpack`` (for warm starts and checks)."""
        body = np.hstack([np.asarray(u) / self.input_scale, np.asarray(x)])
        slack = np.zeros(self.slack_index.stop - self.slack_index.start)
        return np.concatenate([body.ravel(), np.asarray(r).ravel(), slack])
