"""Receding-horizon SRBD MPC (report eq 6): gait schedule + collocation QP + solver adapter.

``SrbdMpc(model, config, solver)`` builds the QP once; each ``solve(x0, ...)`` fills the parameters (initial
state, stance foot, per-interval dynamics with residuals, knot durations from the phase, reference, ground
heights, reach box), refreshes ``q, A, b`` in place, updates the solver and solves. It never raises on a
bad numerical situation: an infeasible/failed solve or non-finite input returns the previous plan shifted
in time (``shifted=True``) with the solver's status.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from ocp.config import MpcConfig
from ocp.gait import GaitPlan
from ocp.solvers import SOLVERS, SolverResult, make_adapter
from ocp.transcription import NR, NU, NX, CollocationQp, QpData
from srbd.model import SLICE_F, SLICE_P, SLICE_PDOT, X_SLICES, SrbdModel
from srbd.params import STANCES, stance_index

OK_STATUSES = ("solved", "solved_inaccurate")


@dataclass(frozen=True, eq=False)
class MpcSolution:
    """One MPC plan. Times are seconds from the solve.

    ``x`` (T×12): states at the knots ``x_1..x_T`` (times ``knot_times``); ``x0`` (12) the initial state;
    ``u`` (T×5, N and N m): input held over interval t, i.e. on ``(knot_times[t−1], knot_times[t]]``
    (``u[0]`` applies now); ``footholds`` (n_modes×3): stance foot of each mode (row 0 the current one,
    given); ``stances``: its foot per mode; ``interval_mode`` (T): mode of each interval;
    ``swing_target`` (3) = ``footholds[1]``, where the swing foot lands at ``touchdown_time`` (s).
    ``status``: normalized solver status (or "invalid_input"); ``shifted``: this is the previous plan
    shifted in time because this solve failed; ``solve_time``: wall time of the whole step (parameters,
    refresh, solve, unpacking), with ``refresh_time`` and ``solver_time`` (solver-reported) in it.
    ``objective``: the QP's ½wᵀPw + qᵀw; ``cost``: the full transcribed cost (objective + the constant the
    QP drops), comparable between solves with different references, grounds or foothold boxes (with a soft
    reach box it includes the violation penalty). ``info`` of a fresh plan: ``raw_status``,
    ``dropped_residual``, ``reach_violation`` (m, the largest, 0 with the hard box), ``reach_margin``
    ((n_modes−1)×2×3, m: per planned foothold, at its touchdown and lift-off knots, per axis, the distance of
    ``r_i − p`` to the nearer face of the reach box; ~0 where a bound is active, < 0 violated), the primal
    ``w`` and the dual ``y``.
    """

    x: np.ndarray
    u: np.ndarray
    footholds: np.ndarray
    x0: np.ndarray
    knot_times: np.ndarray
    stances: tuple[str, ...]
    interval_mode: np.ndarray
    status: str
    solve_time: float
    swing_target: np.ndarray
    touchdown_time: float
    shifted: bool = False
    iterations: int = 0
    objective: float = float("nan")
    cost: float = float("nan")
    refresh_time: float = 0.0
    solver_time: float = 0.0
    info: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))

    def __post_init__(self) -> None:
        for name in ("x", "u", "footholds", "x0", "knot_times", "interval_mode", "swing_target"):
            getattr(self, name).setflags(write=False)

    @property
    def ok(self) -> bool:
        """This solve produced a fresh plan (status solved or solved_inaccurate)."""
        return self.status in OK_STATUSES and not self.shifted

    def input_at(self, t: float) -> np.ndarray:
        """Planned input (5,) at time ``t`` (s from the solve; held beyond the horizon)."""
        k = int(np.searchsorted(self.knot_times, t, side="left"))
        return self.u[min(max(k, 0), len(self.u) - 1)].copy()

    def state_at(self, t: float) -> np.ndarray:
        """Planned state (12,) at ``t``: linear between knots, x0 at 0, held beyond the horizon."""
        times = np.concatenate([[0.0], self.knot_times])
        xs = np.vstack([self.x0, self.x])
        return np.array([np.interp(t, times, xs[:, j]) for j in range(xs.shape[1])])


def _residual_stack(residuals: Any, plan: GaitPlan, T: int, M: int,
                    rows: tuple[str, ...] = tuple(X_SLICES)) -> np.ndarray:
    """(T, 12, 21) stack of ``[Â | B̂ | b̂]`` from None, one triple, per-interval or per-mode triples; only the
    state block ``rows`` are kept (the others zero)."""
    out = np.zeros((T, NX, NX + NR + NU + 1))
    if residuals is None:
        return out
    try:
        a_hat, b_hat, c_hat = (np.asarray(v, dtype=float) for v in residuals)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"residuals must be None or a triple (A_hat, B_hat, b_hat): {exc}") from None
    lead = a_hat.shape[:-2]
    if a_hat.shape[-2:] != (NX, NX + NR) or b_hat.shape != lead + (NX, NU) or c_hat.shape != lead + (NX,):
        raise ValueError(
            f"residual shapes must be (12, 15), (12, 5), (12,) with an optional leading T={T} (per interval) "
            f"or n_modes={M} (per mode) axis; got {a_hat.shape}, {b_hat.shape}, {c_hat.shape}"
        )
    stack = np.concatenate([a_hat, b_hat, c_hat[..., None]], axis=-1)
    if lead == ():
        out[:] = stack
    elif lead == (T,):
        out[:] = stack
    elif lead == (M,):
        out[:] = stack[plan.interval_mode]
    else:
        raise ValueError(f"residual leading axis must be {T} (intervals) or {M} (modes), got {lead}")
    for name, sl in X_SLICES.items():
        if name not in rows:
            out[:, sl] = 0.0
    return out


class SrbdMpc:
    """Collocation MPC for the SRBD (see the module docstring); ``solver`` "clarabel" or "osqp" (OSQP needs
    ``config.cone == "pyramid"``). ``rebuild_solver=True`` sets a new solver up on every step instead of
    updating the numbers (only to benchmark the difference)."""

    def __init__(self, model: SrbdModel, config: MpcConfig | None = None, solver: str = "clarabel",
                 rebuild_solver: bool = False):
        if not isinstance(model, SrbdModel):
            raise ValueError(f"model must be an srbd.SrbdModel, got {type(model).__name__}")
        config = MpcConfig() if config is None else config
        if not isinstance(config, MpcConfig):
            raise ValueError(f"config must be an ocp.MpcConfig, got {type(config).__name__}")
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        if solver == "osqp" and config.cone != "pyramid":
            raise ValueError("OSQP has no second-order cone: use MpcConfig(cone='pyramid') for solver='osqp'")
        self.model = model
        self.config = config
        self.solver_name = solver
        self.rebuild_solver = bool(rebuild_solver)
        self.gait = config.gait
        self.qp = CollocationQp(model, config)
        self.T, self.K, self.M = self.qp.T, self.qp.K, self.qp.M
        params = model.params
        self._nominal = {}
        for s in STANCES:
            a, b_mat, b = model.linearize(s)
            self._nominal[s] = np.hstack([a, b_mat, b[:, None]])
        self._offset = {s: params.feet[stance_index(s)] - params.com for s in STANCES}
        self._uref = {}
        for s in STANCES:
            u = np.zeros(NU)
            u[SLICE_F] = params.force[stance_index(s)]
            self._uref[s] = u / self.qp.input_scale
        nominal_height = float(params.com[2] - params.feet[:, 2].mean())
        self._height = float(config.height) if config.height is not None else nominal_height
        self._last: MpcSolution | None = None
        self._last_plan: GaitPlan | None = None
        x0, _, _ = model.nominal("left")
        self._fill(x0, self.gait.plan(0.0, "left"), None, (0.0, 0.0), None, None)
        self.qp.refresh()
        self.adapter = make_adapter(self.qp.qp_data(), solver, config)

    # ------------------------------------------------------------------------------------------------
    @property
    def last_solution(self) -> MpcSolution | None:
        return self._last

    def qp_data(self) -> QpData:
        """The QP of the most recent ``solve`` (copy, scipy sparse)."""
        return self.qp.qp_data()

    def reset(self) -> None:
        """Forget the previous plan (used as the fallback)."""
        self._last = None
        self._last_plan = None

    def _ground(self, ground_height: Any, xy: np.ndarray, default: float) -> float:
        if ground_height is None:
            return default
        if callable(ground_height):
            try:  # a failing terrain query must not take the controller down: NaN -> "invalid_input"
                return float(ground_height(float(xy[0]), float(xy[1])))
            except Exception:
                return float("nan")
        return float(ground_height)

    def _fill(self, x0: np.ndarray, plan: GaitPlan, stance_foot: Any, velocity: Any, residuals: Any,
              ground_height: float | Callable | None, reference_xy: Any = None,
              footholds: Any = None, previous_ground: float | None = None,
              foothold_regions: Any = None, foothold_y_bounds: Any = None) -> dict[str, Any]:
        prm = self.qp.params
        T, K, M = self.T, self.K, self.M
        s0 = plan.stances[0]
        p0 = x0[SLICE_P]
        if stance_foot is None:
            r0 = p0 + self._offset[s0]
            r0[2] = self._ground(ground_height, r0, float(self.model.params.feet[stance_index(s0), 2]))
        else:
            r0 = np.asarray(stance_foot, dtype=float).reshape(NR)
        v = np.zeros(2)
        v[:] = np.asarray(velocity, dtype=float).reshape(2)
        ref_xy = p0[:2] if reference_xy is None else np.asarray(reference_xy, dtype=float).reshape(2)
        prm["x0"][:] = x0
        prm["r0"][:] = r0
        stack = _residual_stack(residuals, plan, T, M, self.config.residual_rows)
        for i, s in enumerate(plan.stances):
            stack[i * K : (i + 1) * K] += self._nominal[s]
        dropped = self.qp.set_dynamics(stack)
        prm["h"][:] = plan.h
        # ground per mode, nominal footholds (CoM reference at touchdown + nominal offset + v·D/2)
        grounds = np.empty(M)
        grounds[0] = r0[2]
        rnom = np.empty((M - 1, NR))
        pinned = np.full((M - 1, 3), np.nan)
        if footholds is not None:
            given = np.asarray(footholds, dtype=float)
            if given.ndim == 1:
                given = given[None, :]
            if given.ndim != 2 or given.shape[1] not in (2, 3) or not 1 <= given.shape[0] <= M - 1:
                raise ValueError(f"footholds must have shape (n, 2) or (n, 3) with 1 <= n <= {M - 1}, "
                                 f"got {given.shape}")
            pinned[: given.shape[0], : given.shape[1]] = given
        regions = np.full((M - 1, 2, 2), np.nan)
        if foothold_regions is not None:
            given = np.asarray(foothold_regions, dtype=float)
            if given.ndim == 2:
                given = given[None]
            if given.ndim != 3 or given.shape[1:] != (2, 2) or not 1 <= given.shape[0] <= M - 1:
                raise ValueError(f"foothold_regions must have shape (n, 2, 2) with 1 <= n <= {M - 1}, "
                                 f"got {given.shape}")
            ok = np.all(np.isfinite(given), axis=(1, 2))
            if np.any(given[ok, 0] > given[ok, 1]):
                raise ValueError(f"foothold_regions need lo <= hi, got {given.tolist()}")
            regions[: given.shape[0]] = given
        y_bounds = None
        if foothold_y_bounds is not None:
            y_bounds = np.asarray(foothold_y_bounds, dtype=float).reshape(-1)
            if y_bounds.shape != (2,) or not np.all(np.isfinite(y_bounds)) or y_bounds[0] > y_bounds[1]:
                raise ValueError(f"foothold_y_bounds must be finite (lo, hi) with lo <= hi, "
                                 f"got {np.asarray(foothold_y_bounds).tolist()}")
        for i in range(1, M):
            s = plan.stances[i]
            t_td = float(plan.mode_start[i])
            xy = ref_xy + v * t_td + self._offset[s][:2] + v * (0.5 * self.config.mode_duration)
            target = pinned[i - 1]
            region = regions[i - 1]
            if np.all(np.isfinite(region)):
                prm["fbox_lo"][i - 1] = region[0]
                prm["fbox_hi"][i - 1] = region[1]
                if not np.isfinite(target[2]):
                    target = np.array([*(0.5 * (region[0] + region[1])), np.nan])
                    grounds[i] = self._ground(ground_height, target[:2], float(r0[2]))
                    target[2] = grounds[i]
            elif np.all(np.isfinite(target[:2])):
                xy = target[:2].copy()
                prm["fbox_lo"][i - 1] = xy - self.config.foothold_tolerance
                prm["fbox_hi"][i - 1] = xy + self.config.foothold_tolerance
            else:
                prm["fbox_lo"][i - 1] = xy - self.config.free_region
                prm["fbox_hi"][i - 1] = xy + self.config.free_region
                if y_bounds is not None:  # a box beyond the bounds shrinks to their nearer edge
                    prm["fbox_lo"][i - 1, 1] = np.clip(prm["fbox_lo"][i - 1, 1], *y_bounds)
                    prm["fbox_hi"][i - 1, 1] = np.clip(prm["fbox_hi"][i - 1, 1], *y_bounds)
            if np.isfinite(target[2]):
                grounds[i] = target[2]
            else:
                grounds[i] = self._ground(ground_height, xy, float(r0[2]))
            rnom[i - 1, :2] = xy
            rnom[i - 1, 2] = grounds[i]
            lo = self._offset[s] + np.array(self.config.reach_lower)
            hi = self._offset[s] + np.array(self.config.reach_upper)
            if s == "right":  # mirror the lateral box
                lo[1] = self._offset[s][1] - self.config.reach_upper[1]
                hi[1] = self._offset[s][1] - self.config.reach_lower[1]
            prm["reach_lo"][i - 1] = lo
            prm["reach_hi"][i - 1] = hi
        prm["ground"][:] = grounds[1:]
        prm["rnom"][:] = rnom
        xdes = prm["xdes"]
        xdes[:] = 0.0
        xdes[:, 0:2] = ref_xy + np.outer(plan.knot_times, v)
        m = plan.interval_mode
        if self.config.height_ramp > 0:
            prev = np.empty(M)
            prev[0] = r0[2] if previous_ground is None else float(previous_ground)
            prev[1:] = grounds[:-1]
            s_ramp = np.clip((plan.knot_times - plan.mode_start[m]) / self.config.height_ramp, 0.0, 1.0)
            w = s_ramp * s_ramp * (3.0 - 2.0 * s_ramp)
            xdes[:, 2] = prev[m] + (grounds[m] - prev[m]) * w + self._height
        else:
            xdes[:, 2] = grounds[m] + self._height
        xdes[:, SLICE_PDOT.start : SLICE_PDOT.start + 2] = v
        uref = prm["uref"]
        for i, s in enumerate(plan.stances):
            uref[i * K : (i + 1) * K] = self._uref[s]
        return {"r0": r0, "dropped_residual": float(dropped.max(initial=0.0))}

    # ------------------------------------------------------------------------------------------------
    def solve(
        self,
        x0: Any,
        phase: float = 0.0,
        stance: str = "left",
        stance_foot: Any = None,
        velocity: Any = (0.0, 0.0),
        residuals: Any = None,
        ground_height: float | Callable[[float, float], float] | None = None,
        reference_xy: Any = None,
        footholds: Any = None,
        previous_ground: float | None = None,
        foothold_regions: Any = None,
        foothold_y_bounds: Any = None,
    ) -> MpcSolution:
        """Plan from ``x0`` (12) at ``phase`` (s since the ``stance`` foot touched down).

        ``stance_foot`` (3): where the current stance foot is (default: nominal offset from the CoM);
        ``velocity`` (vx, vy) m/s commanded (world, yaw held at 0); ``residuals``: ``(Â, B̂, b̂)`` added to the
        nominal dynamics, shapes (12,15), (12,5), (12,) for every interval, or with a leading axis T (per
        interval) or n_modes (per mode); ``ground_height``: None (flat at the stance foot's height), a
        height (m) or ``f(x, y) -> z`` queried at each planned foothold's nominal position;
        ``reference_xy``: desired CoM (x, y) now, moving with ``velocity`` (default: x0's; give a path's
        point to correct drift, with ``q_diag`` weights on p_x, p_y); ``footholds``: (n, 2) or (n, 3)
        targets for the next n planned footholds (e.g. perception's; NaN rows free) pinned to
        ± ``config.foothold_tolerance`` in x, y; their z (if given) is the ground there, else
        ``ground_height`` at the target; ``previous_ground`` (m): the ground the current mode's reference
        height ramps from (the swing foot's lift-off height; default the stance foot's: no ramp in mode 0),
        used when ``config.height_ramp > 0``; ``foothold_regions``: (n, 2, 2) xy boxes ``[lo, hi]`` (m) for
        the next n footholds (NaN rows free; e.g. a convex piece of perception's safe terrain): instead of
        being pinned, such a foothold is free inside its box (pulled towards its nominal position by
        ``foothold_weight``), on the ground ``footholds[i, 2]`` if given, else ``ground_height`` at the
        box's centre; a row given in both takes the box; ``foothold_y_bounds``: (lo, hi) world y (m)
        for the free footholds (neither pinned nor boxed; e.g. a walkway's corridor): their box's y range
        is cut to it.
        Shape errors raise ValueError; numerical trouble never raises (see ``MpcSolution.status``).
        """
        start = time.perf_counter()
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (NX,):
            raise ValueError(f"x0 must have shape (12,), got {x0.shape}")
        stance_index(stance)
        plan = self.gait.plan(max(float(phase), 0.0) if np.isfinite(phase) else 0.0, stance)
        finite = np.all(np.isfinite(x0)) and np.isfinite(phase)
        if stance_foot is not None:
            finite = finite and np.all(np.isfinite(np.asarray(stance_foot, dtype=float)))
        finite = finite and np.all(np.isfinite(np.asarray(velocity, dtype=float)))
        if reference_xy is not None:
            finite = finite and np.all(np.isfinite(np.asarray(reference_xy, dtype=float)))
        if residuals is not None:
            finite = finite and all(np.all(np.isfinite(np.asarray(v, dtype=float))) for v in residuals)
        if not finite:
            return self._fallback(plan, x0, "invalid_input", start, stance_foot=stance_foot)
        if previous_ground is not None and not np.isfinite(previous_ground):
            return self._fallback(plan, x0, "invalid_input", start, stance_foot=stance_foot)
        info = self._fill(x0, plan, stance_foot, velocity, residuals, ground_height, reference_xy, footholds,
                          previous_ground, foothold_regions, foothold_y_bounds)
        if not (np.all(np.isfinite(self.qp.params["ground"])) and np.all(np.isfinite(self.qp.params["r0"]))):
            return self._fallback(plan, x0, "invalid_input", start, stance_foot=stance_foot)
        self.qp.refresh()
        refreshed = time.perf_counter()
        if self.rebuild_solver:
            self.adapter = make_adapter(self.qp.qp_data(), self.solver_name, self.config)
        else:
            self.adapter.update(q=self.qp.q, A_data=self.qp.A_data, b=self.qp.b)
        try:
            result = self.adapter.solve()
        except Exception as exc:  # solver panics are reported, not raised
            return self._fallback(plan, x0, "failed", start, {"error": repr(exc)}, stance_foot=info["r0"])
        if not result.ok or not np.all(np.isfinite(result.w)):
            return self._fallback(plan, x0, result.status if not result.ok else "failed", start,
                                  {"raw_status": result.raw_status}, result, stance_foot=info["r0"])
        x, u, r = self.qp.unpack(result.w)
        footholds = np.vstack([info["r0"], r])
        sol = MpcSolution(
            x=x, u=u, footholds=footholds, x0=x0.copy(), knot_times=plan.knot_times.copy(),
            stances=plan.stances, interval_mode=plan.interval_mode.copy(), status=result.status,
            solve_time=time.perf_counter() - start, swing_target=footholds[1].copy(),
            touchdown_time=plan.touchdown_time, shifted=False, iterations=result.iterations,
            objective=result.objective, cost=result.objective + self.qp.cost_constant(),
            refresh_time=refreshed - start, solver_time=result.solver_time,
            info=MappingProxyType({
                "raw_status": result.raw_status, "dropped_residual": info["dropped_residual"],
                "reach_violation": self.qp.reach_violation(result.w),
                "reach_margin": self._reach_margin(x, r), "w": result.w, "y": result.y,
            }),
        )
        self._last, self._last_plan = sol, plan
        return sol

    def _reach_margin(self, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        """(M−1, 2, 3) distance (m) of ``r_i − p(knot)`` to the nearer face of mode i's reach box, at its
        touchdown and lift-off knots (``x`` holds knots 1..T)."""
        lo, hi = self.qp.params["reach_lo"], self.qp.params["reach_hi"]
        margin = np.empty((len(r), 2, NR))
        for i, knots in enumerate(self.qp.reach_knots):
            for j, k in enumerate(knots):
                offset = r[i] - x[k - 1, SLICE_P]
                margin[i, j] = np.minimum(hi[i] - offset, offset - lo[i])
        return margin

    # ------------------------------------------------------------------------------------------------
    def _fallback(self, plan: GaitPlan, x0: np.ndarray, status: str, start: float,
                  extra: dict | None = None, result: SolverResult | None = None,
                  stance_foot: Any = None) -> MpcSolution:
        """The previous plan shifted to the new knot grid (or a hold-still plan if there is none)."""
        info = dict(extra or {})
        last, last_plan = self._last, self._last_plan
        times = plan.knot_times
        if last is not None and last_plan is not None:
            if plan.stances[0] == last.stances[0]:
                elapsed = max(plan.phase - last_plan.phase, 0.0)
                footholds = last.footholds.copy()
            else:  # the stance switched since the last plan: the next foothold is now the stance foot
                elapsed = last.touchdown_time + plan.phase
                footholds = np.vstack([last.footholds[1:], last.footholds[-1:]])
            x = np.array([last.state_at(elapsed + t) for t in times])
            u = np.array([last.input_at(elapsed + t - 1e-12) for t in times])
            info["elapsed"] = elapsed
        else:
            x0_safe = np.where(np.isfinite(x0), x0, 0.0)
            x = np.tile(x0_safe, (self.T, 1))
            u = np.array([self._uref[plan.stances[i]] * self.qp.input_scale for i in plan.interval_mode])
            footholds = np.array([x0_safe[SLICE_P] + self._offset[s] for s in plan.stances])
            footholds[:, 2] = self.model.params.feet[:, 2].mean()
            given = None if stance_foot is None else np.asarray(stance_foot, dtype=float).reshape(NR)
            if given is not None and np.all(np.isfinite(given)):
                footholds[0] = given
        return MpcSolution(
            x=x, u=u, footholds=footholds, x0=np.array(x0, dtype=float), knot_times=times.copy(),
            stances=plan.stances, interval_mode=plan.interval_mode.copy(), status=status,
            solve_time=time.perf_counter() - start, swing_target=footholds[1].copy(),
            touchdown_time=plan.touchdown_time, shifted=True,
            iterations=0 if result is None else result.iterations,
            solver_time=0.0 if result is None else result.solver_time, info=MappingProxyType(info),
        )
