"""Operational space (whole-body inverse-dynamics) control: the low-level tracking controller (report §2.5).

One QP per tick over ``z = [v̇ (nv), λ_c (3 per active contact point), λ_loop (3 per loop), τ (na)]``:

* hard equalities: the full dynamics ``M v̇ + h = S τ + J_cᵀ λ_c + J_loopᵀ λ_loop``, the loop-closure
  acceleration ``J_loop v̇ + J̇_loop v = -Kp e - Kd J_loop v`` and stance no-slip ``J_c v̇ + J̇_c v = -Kd J_c v``.
  The constraint rows are stacked and reduced to independent combinations spanning their row space, so the
  redundant rows of a line contact (rank 5 of 6) or a four-bar loop (rank 2 of 3) never make the KKT system
  singular: analytically for one- and two-point feet with full-rank loops (``constraint_basis="analytic"``,
  the default), else by an SVD with rank revealed (``"svd"``);
* inequalities: friction cone on every active contact point (inscribed linear pyramid ``|f_x|, |f_y| <=
  μ/√2 f_z``, or the exact second-order cone ``cone="soc"`` in the Clarabel path), a minimum normal force,
  torque limits;
* cost: a weighted sum of task-space PD objectives ``w‖J_t v̇ + J̇_t v - a_t*‖²``: pelvis orientation; CoM
  height (or pelvis height); CoM xy in double support, the CoM along the pelvis heading in single stance
  (the foot's pitch moment makes it controllable); the swing foot's centre along a swing trajectory from
  lift-off to the foothold, plus its toe-heel vector kept level and aligned with the heading; a weak posture
  term on the actuated joints only (never on the achilles rods' spin DoF); optional tracking of the planned
  stance wrench; small regularization of every variable.

Solver, exact at every tick: (1) the equality-constrained QP by one dense KKT solve (the fast path); (2) if
its contact forces leave the pyramid or its torques leave the limits, the inequality QP by the dual active-set
method of Goldfarb & Idnani, started from (1) (exact; a few KKT-sized solves) — with ``warm_start`` (default)
first one KKT solve with the previous tick's active set as equalities, kept when it satisfies the optimality
conditions (primal feasible, multipliers >= 0: the unique optimum; consecutive ticks mostly share the active
set); (3) Clarabel if (2) does not finish in ``active_set_iterations`` or ``cone="soc"``. The path taken is
counted in :class:`OscStats`.

Stance force (``OscConfig.stance_force``):

* ``"jacobian"`` (the report): the planned stance wrench is mapped to the stance leg's actuated joints by the
  static contact-Jacobian map ``S τ + J_cᵀ f + J_loopᵀ λ_loop = 0`` on the leg's joints (``τ = -Jᵀf`` with the
  loop respected, least squares); those torques are fixed in the QP (hard rows) and the QP chooses the rest.
* ``"track"`` (default): the planned wrench is a weighted objective (``w_force``) on the contact forces.
* ``"none"``: the wrench plan is ignored; the QP distributes contact forces (whole-body control).

Interface used by the closed loop (``LowLevelController.update(t, q, v, plan) -> tau``) — ``plan`` is a
:class:`LowLevelPlan`:

* ``stance``: ``"double"``, or the name of the stance foot (``"left"``/``"right"``);
* ``force`` (3,) world-frame ground reaction force on the stance foot in N, ``moment`` (3,) about the
  stance-foot centre in N·m (``moment_axes`` picks the rows tracked; default world y, z as the SRBD input);
* ``swing_target`` (3,) world foothold of the swing foot, ``touchdown_time`` (s, absolute) and
  ``liftoff_time`` (s) of the swing; ``swing_height`` apex clearance (m) (default from the config);
* ``pelvis_rpy`` (3,) desired pelvis roll-pitch-yaw (ZYX convention, rad) or ``pelvis_rotation`` (3, 3);
* ``com_height`` (m, world z of the CoM) or ``base_height`` (pelvis z), ``com_xy`` (2,) used in double
  support, ``com_velocity`` (3,) desired CoM velocity (m/s);
* ``impact_foot``: the foot whose impact the impact-invariant projection considers around ``touchdown_time``
  (default: the swing foot; set it to the foot that just landed in the double support after a touchdown).

The controller takes a :class:`RobotSpec` (pinocchio free-flyer model, contact points per foot, point-to-point
loops, actuated joints and limits), so it is not Cassie-specific; :func:`RobotSpec.from_cassie` builds it from
``srbd.cassie``. Closed loop with an MPC (sketch; ``ocp.osc_stance`` has the FSM and the simple planners)::

    ctrl = LowLevelController.from_cassie(sim.cassie, OscConfig())
    fsm = StanceFSM(StepSchedule(...))
    while ...:
        q, v = sim.state()
        stance = fsm.update(sim.time, {f: c.force[2] for f, c in sim.contact_forces().items()})
        plan = LowLevelPlan(stance=stance, force=f_mpc, moment=tau_mpc, swing_target=foothold,
                            liftoff_time=fsm.swing_start, touchdown_time=fsm.planned_touchdown,
                            pelvis_rpy=[0, 0, yaw_ref], com_height=z_ref, com_velocity=v_ref)
        sim.step(ctrl.update(sim.time, q, v, plan))
"""

from __future__ import annotations

import collections
import dataclasses
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
import scipy.linalg
import scipy.sparse as sp
from scipy.linalg.lapack import dgesv as _dgesv

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


# ----------------------------------------------------------------------------------------------------------
# Robot description
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PointLoop:
    """A point-to-point loop closure: ``point_a`` on ``link_a`` coincides with ``point_b`` on ``link_b``.

    Points are in the links' (pinocchio body frame) coordinates, m.
    """

    name: str
    link_a: str
    point_a: tuple[float, float, float]
    link_b: str
    point_b: tuple[float, float, float]


@dataclass(frozen=True)
class RobotSpec:
    """What the controller needs to know about a floating-base robot.

    ``feet`` maps a foot name to the names of its contact points; ``contact_points`` maps a point name to
    ``(link name, local point (3,))``; ``actuated_joints`` names 1-DoF joints, ``torque_limits`` (na,) N·m;
    ``base_link`` is the floating body (pelvis). ``posture_joints`` are the joints the posture term may use
    (default: the actuated ones; never a spherical rod's spin DoF).
    """

    model: pin.Model
    contact_points: Mapping[str, tuple[str, tuple[float, float, float]]]
    feet: Mapping[str, tuple[str, ...]]
    loops: tuple[PointLoop, ...]
    actuated_joints: tuple[str, ...]
    torque_limits: tuple[float, ...]
    base_link: str
    posture_joints: tuple[str, ...] | None = None

    def __post_init__(self):
        model = self.model
        if model.joints[1].shortname() != "JointModelFreeFlyer":
            raise ValueError("RobotSpec needs a free-flyer model (joint 1 must be JointModelFreeFlyer)")
        if len(self.torque_limits) != len(self.actuated_joints):
            raise ValueError(f"{len(self.torque_limits)} torque limits for "
                             f"{len(self.actuated_joints)} actuated joints")
        if any(not (lim > 0) for lim in self.torque_limits):
            raise ValueError("torque limits must be positive")
        for name in self.actuated_joints + tuple(self.posture_joints or ()):
            if not model.existJointName(name):
                raise ValueError(f"unknown joint {name!r}")
            if model.joints[model.getJointId(name)].nv != 1:
                raise ValueError(f"joint {name!r} is not a 1-DoF joint")
        links = [link for link, _ in self.contact_points.values()] + [self.base_link]
        links += [lp.link_a for lp in self.loops] + [lp.link_b for lp in self.loops]
        for link in links:
            if not model.existBodyName(link):
                raise ValueError(f"unknown link {link!r}")
        for foot, points in self.feet.items():
            for p in points:
                if p not in self.contact_points:
                    raise ValueError(f"foot {foot!r}: unknown contact point {p!r}")

    @classmethod
    def from_cassie(cls, cassie) -> RobotSpec:
        """Build the spec from ``srbd.cassie.load_cassie(...)``'s description object."""
        cps = {name: (str(link), tuple(float(x) for x in pt))
               for name, (link, pt) in cassie.contact_points.items()}
        feet: dict[str, tuple[str, ...]] = {}
        for side in ("left", "right"):
            feet[side] = tuple(n for n in cps if n.startswith(side))
        loops = tuple(
            PointLoop(str(lp.name), str(lp.link_a), tuple(float(x) for x in lp.point_a), str(lp.link_b),
                      tuple(float(x) for x in lp.point_b))
            for lp in cassie.loops
        )
        model = cassie.model
        base = getattr(cassie, "base_link", None)
        if base is None:
            base = _root_body_name(model)
        return cls(model=model, contact_points=cps, feet=feet, loops=loops,
                   actuated_joints=tuple(str(j) for j in cassie.actuated_joints),
                   torque_limits=tuple(float(x) for x in np.asarray(cassie.torque_limits)), base_link=base)


def _root_body_name(model: pin.Model) -> str:
    for frame in model.frames:
        if frame.parentJoint == 1 and frame.type == pin.FrameType.BODY:
            return frame.name
    raise ValueError("no body frame attached to the free flyer")


# ----------------------------------------------------------------------------------------------------------
# Configuration and plan
# ----------------------------------------------------------------------------------------------------------

_FORCE_MODES = ("jacobian", "track", "none")
_CONES = ("pyramid", "soc")


@dataclass(frozen=True)
class OscConfig:
    """Gains (1/s², 1/s), weights (dimensionless, relative) and limits of the OSC QP."""

    # pelvis orientation
    kp_orientation: float = 400.0
    kd_orientation: float = 40.0
    w_orientation: float = 10.0
    # CoM / base position (xy used in double support, z always)
    kp_com: float = 400.0
    kd_com: float = 40.0
    w_com: float = 10.0
    kp_com_xy: float = 100.0
    kd_com_xy: float = 20.0
    w_com_sagittal: float = 1.0
    # swing foot points
    kp_swing: float = 900.0
    kd_swing: float = 60.0
    w_swing: float = 10.0
    swing_height: float = 0.10
    swing_down_speed: float = 0.3
    swing_step_profile: bool = False
    # posture of the actuated joints
    kp_posture: float = 100.0
    kd_posture: float = 20.0
    w_posture: float = 0.005
    # constraint stabilization (Baumgarte): contact velocity damping, loop position/velocity gains
    kd_contact: float = 0.0
    kp_loop: float = 100.0
    kd_loop: float = 20.0
    # stance force handling
    stance_force: str = "track"
    w_force: float = 1e-3
    # regularization (per unit of variable squared)
    reg_vdot: float = 1e-5
    reg_force: float = 1e-7
    reg_loop: float = 1e-9
    reg_torque: float = 1e-5
    # inequalities
    friction: float = 0.6
    min_normal_force: float = 1.0
    cone: str = "pyramid"
    rank_tol: float = 1e-6
    constraint_basis: str = "analytic"
    fallback: bool = True
    active_set_iterations: int = 40
    warm_start: bool = True
    # impact-invariant projection (Yang & Posa 2021)
    impact_invariant: bool = False
    impact_window: float = 0.05

    def __post_init__(self):
        if self.stance_force not in _FORCE_MODES:
            raise ValueError(f"stance_force must be one of {_FORCE_MODES}, got {self.stance_force!r}")
        if self.constraint_basis not in ("analytic", "svd"):
            raise ValueError(f"constraint_basis must be 'analytic' or 'svd', got {self.constraint_basis!r}")
        if self.cone not in _CONES:
            raise ValueError(f"cone must be one of {_CONES}, got {self.cone!r}")
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and (not np.isfinite(value) or value < 0):
                raise ValueError(f"{f.name} must be finite and non-negative, got {value}")
        if not self.friction > 0:
            raise ValueError("friction must be positive")


@dataclass
class LowLevelPlan:
    """What the planner (MPC or a simple rule) asks of the low-level controller per tick (module doc)."""

    stance: str = "double"
    force: np.ndarray | None = None
    moment: np.ndarray | None = None
    moment_axes: tuple[int, ...] = (1, 2)
    swing_target: np.ndarray | None = None
    liftoff_time: float | None = None
    touchdown_time: float | None = None
    swing_height: float | None = None
    pelvis_rpy: np.ndarray | None = None
    pelvis_rotation: np.ndarray | None = None
    com_height: float | None = None
    base_height: float | None = None
    com_xy: np.ndarray | None = None
    com_velocity: np.ndarray | None = None
    impact_foot: str | None = None


@dataclass
class OscStats:
    """Per-run counters: ticks, QP path counts (KKT fast path, active set — of which ``active_set_warm``
    settled by the previous tick's active set —, Clarabel, failed), torque clips; per-tick wall time (s) of
    the last ``max_times`` ticks (a bounded buffer, so long runs do not grow)."""

    ticks: int = 0
    fast: int = 0
    active_set: int = 0
    active_set_warm: int = 0
    fallback: int = 0
    failed: int = 0
    clipped: int = 0
    max_times: int = 400_000
    times: collections.deque = field(default_factory=collections.deque)

    def __post_init__(self):
        self.times = collections.deque(self.times, maxlen=self.max_times)

    def summary(self) -> dict:
        t = np.asarray(self.times) if self.times else np.zeros(1)
        return {
            "ticks": self.ticks, "fast_path": self.fast, "active_set": self.active_set,
            "active_set_warm": self.active_set_warm, "clarabel_fallback": self.fallback,
            "infeasible": self.failed, "torque_clipped": self.clipped, "feasible_all": self.failed == 0,
            "tick_time_median_ms": float(np.median(t) * 1e3),
            "tick_time_p99_ms": float(np.percentile(t, 99) * 1e3),
            "tick_time_max_ms": float(np.max(t) * 1e3),
        }


# ----------------------------------------------------------------------------------------------------------
# The QP
# ----------------------------------------------------------------------------------------------------------


def _lu_solve(K, rhs):
    """``K⁻¹ rhs`` by LAPACK ``gesv`` (partial-pivoting LU, what ``numpy.linalg.solve`` calls, without its
    wrapper overhead); raises ``numpy.linalg.LinAlgError`` when ``K`` is exactly singular."""
    _, _, x, info = _dgesv(K, rhs)
    if info > 0:
        raise np.linalg.LinAlgError("Singular matrix")
    if info < 0:
        raise ValueError(f"gesv: illegal argument {-info}")
    return x


@dataclass
class QpSolution:
    """Solution of one OSC QP: accelerations, contact point forces (k, 3), loop forces, torques, path used."""

    vdot: np.ndarray
    contact_forces: np.ndarray
    loop_forces: np.ndarray
    tau: np.ndarray
    path: str
    ok: bool


class WholeBodyQp:
    """Assemble and solve the OSC QP for given kinematic/dynamic terms (no robot knowledge here).

    ``solve`` takes the mass matrix ``M`` (nv, nv, symmetric), bias ``h`` (nv), selection ``S`` (nv, na),
    contact Jacobian ``Jc`` (3k, nv) with drift ``dc`` (3k: desired ``J_c v̇``), loop Jacobian ``Jl`` (3l, nv)
    with drift ``dl``, cost rows ``tasks`` as ``(J (m, nv), a (m), w)`` meaning ``w‖J v̇ - a‖²``, optional
    force rows ``(G (m, 3k), b (m), w)``, optional fixed torques ``(idx, values)``, torque limits (na),
    optional ``basis`` (r, 3k + 3l): independent combinations of the rows of ``[Jc; Jl]`` spanning its row
    space (skips the per-tick SVD).
    """

    def __init__(self, config: OscConfig):
        self.config = config
        self._ineq_cache: dict = {}
        self._warm: tuple | None = None  # (structure key, active rows of G) of the last active-set solve
        self.warm_hits = 0  # active-set solves settled by the previous tick's active set

    def solve(self, M, h, S, Jc, dc, Jl, dl, tasks, tau_limit, force_rows=(), fixed_tau=None,
              force_scale=100.0, basis=None) -> QpSolution:
        cfg = self.config
        nv, na = S.shape
        nc, nl = Jc.shape[0], Jl.shape[0]
        n = nv + nc + nl + na
        iv, ic = slice(0, nv), slice(nv, nv + nc)
        il, it = slice(nv + nc, nv + nc + nl), slice(nv + nc + nl, n)
        has_fixed = fixed_tau is not None and len(fixed_tau[0])

        # --- equality rows: dynamics + rank-reduced constraint rows + fixed torques (m rows) ---
        nrow = Jc.shape[0] + Jl.shape[0]
        if nrow:
            Jall = np.concatenate([Jc, Jl]) if nc and nl else (Jc if nc else Jl)
            dall = np.concatenate([dc, dl]) if nc and nl else (dc if nc else dl)
            if basis is None:  # orthonormal basis of the row space, rank from the singular values
                U, s, _ = np.linalg.svd(Jall, full_matrices=False)
                r = int(np.sum(s > cfg.rank_tol * max(s[0], 1.0)))
                Ut = U[:, :r].T
            else:  # caller-supplied independent combinations of the rows (r, rows)
                Ut = basis
                r = Ut.shape[0]
        else:
            r = 0
        nfix = len(fixed_tau[0]) if has_fixed else 0
        m = nv + r + nfix

        # --- KKT matrix [[H, Aᵀ], [A, 0]] assembled in place ---
        K = np.zeros((n + m, n + m))
        rhs = np.zeros(n + m)
        H = K[:n, :n]
        if tasks:  # one product for all task rows: Σ w JᵀJ = Jᵀ diag(w) J
            Jt = np.concatenate([J for J, _, _ in tasks])
            at = np.concatenate([a for _, a, _ in tasks])
            wt = np.concatenate([np.full(len(a), w) for _, a, w in tasks])
            WJ = Jt * wt[:, None]
            H[iv, iv] = Jt.T @ WJ
            rhs[iv] = WJ.T @ at
        for G, b, w in force_rows:
            H[ic, ic] += w * (G.T @ G)
            rhs[ic] += w * (G.T @ b)
        d = np.empty(n)
        d[iv], d[ic], d[il], d[it] = cfg.reg_vdot, cfg.reg_force, cfg.reg_loop, cfg.reg_torque
        diag = np.arange(n)
        H[diag, diag] += d
        A = K[n:, :n]
        A[:nv, iv] = M
        A[:nv, ic] = -Jc.T
        A[:nv, il] = -Jl.T
        A[:nv, it] = -S
        rhs[n:n + nv] = -h
        if r:
            A[nv:nv + r, iv] = Ut @ Jall
            rhs[n + nv:n + nv + r] = Ut @ dall
        if nfix:
            idx, val = fixed_tau
            A[nv + r + np.arange(nfix), nv + nc + nl + np.asarray(idx)] = 1.0
            rhs[n + nv + r:] = np.asarray(val, dtype=float)
        K[:n, n:] = A.T
        g = -rhs[:n]
        b = rhs[n:]

        # --- fast path: one KKT solve ---
        sol = _lu_solve(K, rhs)
        z = sol[:n]
        if self._feasible(z[ic], z[it], tau_limit, fixed_tau):
            self._warm = None
            return self._unpack(z, iv, ic, il, it, "kkt", True)
        if not cfg.fallback:
            return self._unpack(z, iv, ic, il, it, "kkt-infeasible", False)
        if cfg.cone == "pyramid" and cfg.active_set_iterations > 0:
            G, hg, norms, key = self._inequalities(n, nv, nc, nl, na, tau_limit, fixed_tau)
            H, A = K[:n, :n], K[n:, :n]
            if cfg.warm_start and self._warm is not None and self._warm[0] == key:
                z_w = self._verify_active(K, rhs, G, hg, norms, self._warm[1])
                if z_w is not None:
                    self.warm_hits += 1
                    return self._unpack(z_w, iv, ic, il, it, "active-set", True)
            try:
                res = self._active_set(H, g, A, b, G, hg, z)
            except np.linalg.LinAlgError:  # numerically dependent active rows: let Clarabel decide
                res = None
            if res is not None:
                z_as, active = res
                self._warm = (key, np.array(sorted(active), dtype=int))
                return self._unpack(z_as, iv, ic, il, it, "active-set", True)
        self._warm = None
        return self._clarabel(np.array(K[:n, :n]), g, np.array(K[n:, :n]), b, n, nv, nc, nl, na, tau_limit,
                              fixed_tau, force_scale, z, (iv, ic, il, it))

    def _verify_active(self, K, rhs, G, hg, norms, active, tol=1e-9):
        """The optimum if the inequality rows ``active`` (indices into ``G``) are exactly the active set:
        solve the KKT system with them as equalities and check the optimality conditions (every inequality
        satisfied, every active multiplier >= 0; sufficient for the strictly convex QP, whose optimum is
        unique). Returns None when they fail (the cold active-set solve then decides)."""
        nk = K.shape[0]
        n = G.shape[1]
        k = len(active)
        Kw = np.zeros((nk + k, nk + k))
        Kw[:nk, :nk] = K
        Ga = G[active]
        Kw[nk:, :n] = Ga
        Kw[:n, nk:] = Ga.T
        try:
            sol = _lu_solve(Kw, np.concatenate([rhs, hg[active]]))
        except np.linalg.LinAlgError:
            return None
        z, mult = sol[:n], sol[nk:]
        if not np.all(np.isfinite(sol)):
            return None
        if np.any(mult < -tol) or np.any((G @ z - hg) > tol * norms):
            return None
        return z

    def _inequalities(self, n, nv, nc, nl, na, tau_limit, fixed_tau):
        """Rows ``G z <= h``: friction pyramid (4 per point), minimum normal force, free torque limits; their
        row norms and the structure key they were built for (cached per key: they depend only on the problem
        structure)."""
        cfg = self.config
        free = np.ones(na, bool)
        if fixed_tau is not None and len(fixed_tau[0]):
            free[np.asarray(fixed_tau[0])] = False
        fi = np.flatnonzero(free)
        lim = np.asarray(tau_limit, float)[fi]
        key = (n, nv, nc, nl, na, tuple(fi), tuple(lim), cfg.friction, cfg.min_normal_force)
        cached = self._ineq_cache.get(key)
        if cached is not None:
            return (*cached, key)
        mu = cfg.friction / np.sqrt(2.0)
        k = nc // 3
        G = np.zeros((5 * k + 2 * len(fi), n))
        h = np.zeros(G.shape[0])
        r = 0
        for j in range(k):
            cx, cy, cz = nv + 3 * j, nv + 3 * j + 1, nv + 3 * j + 2
            for c, sgn in ((cx, 1.0), (cx, -1.0), (cy, 1.0), (cy, -1.0)):
                G[r, c] = sgn
                G[r, cz] = -mu
                r += 1
            G[r, cz] = -1.0
            h[r] = -cfg.min_normal_force
            r += 1
        cols = nv + nc + nl + fi
        G[r + np.arange(len(fi)), cols] = 1.0
        h[r:r + len(fi)] = lim
        r += len(fi)
        G[r + np.arange(len(fi)), cols] = -1.0
        h[r:r + len(fi)] = lim
        norms = np.linalg.norm(G, axis=1)
        for a in (G, h, norms):
            a.flags.writeable = False
        if len(self._ineq_cache) > 64:
            self._ineq_cache.clear()
        self._ineq_cache[key] = (G, h, norms)
        return G, h, norms, key

    def _active_set(self, H, g, A, b, G, h, z, tol=1e-9):
        """Exact solve of ``min ½zᵀHz + gᵀz, A z = b, G z <= h`` by the dual active-set method of Goldfarb
        and Idnani (1983), started from the equality-constrained optimum ``z`` (the KKT solution).

        The equalities are eliminated with a null-space basis (QR of ``Aᵀ``); each iteration adds the most
        violated inequality, taking partial steps that drop constraints whose multiplier would turn
        negative. Returns the optimum and its active set (row indices of ``G``), or None (infeasible, or more
        than ``active_set_iterations`` additions; Clarabel then solves the QP).
        """
        m = A.shape[0]
        Q, R = np.linalg.qr(A.T, mode="complete")
        Y, N = Q[:, :m], Q[:, m:]
        z0 = Y @ scipy.linalg.solve_triangular(R[:m], b, trans="T")
        Hr = N.T @ H @ N
        gr = N.T @ (H @ z0 + g)
        # constraints c_iᵀ y >= d_i  <=>  G z <= h
        C = -(G @ N)
        d = -(h - G @ z0)
        scale = np.maximum(np.linalg.norm(C, axis=1), 1e-12)
        C = C / scale[:, None]
        d = d / scale
        L = np.linalg.cholesky(Hr)
        Hinv = scipy.linalg.cho_solve((L, True), np.eye(len(gr)))
        y = -Hinv @ gr
        active: list[int] = []
        u = np.zeros(0)
        for _ in range(self.config.active_set_iterations):
            slack = C @ y - d
            p = int(np.argmin(slack))
            if slack[p] >= -tol:
                return z0 + N @ y, active
            up = 0.0
            for _inner in range(len(d) + 1):
                cp = C[p]
                if active:
                    NA = C[active].T
                    M = NA.T @ Hinv @ NA
                    Nstar = np.linalg.solve(M, NA.T @ Hinv)
                    step = Hinv @ cp - Hinv @ NA @ (Nstar @ cp)
                    r = Nstar @ cp
                else:
                    step = Hinv @ cp
                    r = np.zeros(0)
                pos = r > 1e-12
                t1 = np.inf
                k_drop = -1
                if np.any(pos):
                    ratios = np.where(pos, u / np.where(pos, r, 1.0), np.inf)
                    k_drop = int(np.argmin(ratios))
                    t1 = ratios[k_drop]
                zc = step @ cp
                t2 = np.inf if zc <= 1e-14 else -(cp @ y - d[p]) / zc
                if not np.isfinite(t1) and not np.isfinite(t2):
                    return None  # infeasible
                t = min(t1, t2)
                if np.isfinite(t2):
                    y = y + t * step
                u = u - t * r
                up += t
                if t2 <= t1:
                    active.append(p)
                    u = np.append(u, up)
                    break
                del active[k_drop]
                u = np.delete(u, k_drop)
            else:
                return None
        return None

    def _feasible(self, lam, tau, tau_limit, fixed_tau, tol=1e-9) -> bool:
        cfg = self.config
        if len(lam):
            f = lam.reshape(-1, 3)
            fz = f[:, 2]
            if fz.min() < cfg.min_normal_force - tol:
                return False
            if cfg.cone == "pyramid":
                if (np.abs(f[:, :2]) - (cfg.friction / np.sqrt(2.0)) * f[:, 2:3]).max() > tol:
                    return False
            elif (np.sqrt(f[:, 0] ** 2 + f[:, 1] ** 2) - cfg.friction * fz).max() > tol:
                return False
        over = np.abs(tau) - tau_limit
        if fixed_tau is not None and len(fixed_tau[0]):
            over[np.asarray(fixed_tau[0])] = -np.inf
        return bool(over.max() <= tol) if len(over) else True

    def _unpack(self, z, iv, ic, il, it, path, ok) -> QpSolution:
        return QpSolution(z[iv].copy(), z[ic].reshape(-1, 3).copy(), z[il].copy(), z[it].copy(), path, ok)

    def _clarabel(self, H, g, A, b, n, nv, nc, nl, na, tau_limit, fixed_tau, force_scale, z0, slices):
        import clarabel

        cfg = self.config
        iv, ic, il, it = slices
        # variable scaling z = D z' (forces and torques of order 1)
        D = np.ones(n)
        D[ic] = force_scale
        D[il] = force_scale
        D[it] = max(float(np.max(tau_limit)), 1.0)
        Hs = H * D[:, None] * D[None, :]
        gs = g * D
        As = A * D[None, :]
        k = nc // 3
        blocks_A = [As]
        blocks_b = [b]
        cones = [clarabel.ZeroConeT(A.shape[0])]
        # torque limits (free torques only)
        free = np.ones(na, bool)
        if fixed_tau is not None and len(fixed_tau[0]):
            free[np.asarray(fixed_tau[0])] = False
        fi = np.flatnonzero(free)
        lim = np.asarray(tau_limit, float)[fi]
        G_t = np.zeros((2 * len(fi), n))
        G_t[np.arange(len(fi)), nv + nc + nl + fi] = D[nv + nc + nl + fi]
        G_t[len(fi) + np.arange(len(fi)), nv + nc + nl + fi] = -D[nv + nc + nl + fi]
        lin_G = [G_t]
        lin_h = [np.concatenate([lim, lim])]
        socs = []
        for j in range(k):
            cx, cy, cz = nv + 3 * j, nv + 3 * j + 1, nv + 3 * j + 2
            Gf = np.zeros((5 if cfg.cone == "pyramid" else 1, n))
            if cfg.cone == "pyramid":
                mu = cfg.friction / np.sqrt(2.0)
                for r, (c, sgn) in enumerate([(cx, 1), (cx, -1), (cy, 1), (cy, -1)]):
                    Gf[r, c] = sgn * D[c]
                    Gf[r, cz] = -mu * D[cz]
                Gf[4, cz] = -D[cz]
                lin_G.append(Gf)
                lin_h.append(np.array([0, 0, 0, 0, -cfg.min_normal_force]))
            else:
                Gf[0, cz] = -D[cz]
                lin_G.append(Gf)
                lin_h.append(np.array([-cfg.min_normal_force]))
                S = np.zeros((3, n))
                S[0, cz] = -cfg.friction * D[cz]
                S[1, cx] = -D[cx]
                S[2, cy] = -D[cy]
                socs.append(S)
        Glin = np.vstack(lin_G)
        blocks_A.append(Glin)
        blocks_b.append(np.concatenate(lin_h))
        cones.append(clarabel.NonnegativeConeT(Glin.shape[0]))
        for S in socs:
            blocks_A.append(S)
            blocks_b.append(np.zeros(3))
            cones.append(clarabel.SecondOrderConeT(3))
        P = sp.csc_matrix(np.triu(Hs))
        Aall = sp.csc_matrix(np.vstack(blocks_A))
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.presolve_enable = False
        solver = clarabel.DefaultSolver(P, gs, Aall, np.concatenate(blocks_b), cones, settings)
        res = solver.solve()
        status = str(res.status)
        ok = status in ("Solved", "AlmostSolved", "SolverStatus.Solved", "SolverStatus.AlmostSolved")
        if not ok:
            return self._unpack(z0, iv, ic, il, it, f"clarabel-{status}", False)
        z = np.asarray(res.x) * D
        return self._unpack(z, iv, ic, il, it, "clarabel", True)


# ----------------------------------------------------------------------------------------------------------
# Swing trajectory
# ----------------------------------------------------------------------------------------------------------


def swing_trajectory(p0, p1, t0, t1, t, apex, down_speed=0.3, step_profile=False):
    """Swing-foot point reference at time ``t`` (s): position, velocity, acceleration (3,) each, world.

    Horizontal: minimum-jerk from ``p0`` to ``p1`` over ``[t0, t1]``. Vertical: minimum-jerk blend from
    ``p0_z`` to ``p1_z`` plus a bump ``apex·64 s³(1-s)³`` (peak ``apex`` above the blend at mid-swing, zero
    velocity and acceleration at both ends). ``step_profile``: the vertical blend runs over the first half
    of the swing when ``p1`` is higher (up before over a step) and over the second half when it is lower
    (over before down into a hole or off a step), so the foot is at the higher level when it crosses the
    edge. After ``t1`` (late touchdown) the point keeps descending at
    ``down_speed`` (m/s) below the target so the foot seeks the ground.
    """
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    T = max(t1 - t0, 1e-6)
    if t >= t1:
        dz = down_speed * (t - t1)
        return p1 - np.array([0, 0, dz]), np.array([0, 0, -down_speed]) * (t > t1), np.zeros(3)
    s = min(max((t - t0) / T, 0.0), 1.0)
    b = 10 * s**3 - 15 * s**4 + 6 * s**5
    db = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
    ddb = (60 * s - 180 * s**2 + 120 * s**3) / T**2
    bump = 64 * s**3 * (1 - s) ** 3
    dbump = 64 * (3 * s**2 * (1 - s) ** 3 - 3 * s**3 * (1 - s) ** 2) / T
    ddbump = 64 * (6 * s * (1 - s) ** 3 - 18 * s**2 * (1 - s) ** 2 + 6 * s**3 * (1 - s)) / T**2
    pos = p0 + (p1 - p0) * b
    vel = (p1 - p0) * db
    acc = (p1 - p0) * ddb
    if step_profile and p1[2] != p0[2]:
        lo = 0.0 if p1[2] > p0[2] else 0.5
        inside = lo <= s <= lo + 0.5
        sz = min(max((s - lo) / 0.5, 0.0), 1.0)
        k = 2.0 / T  # d sz / dt inside the half
        dz = p1[2] - p0[2]
        pos[2] = p0[2] + dz * (10 * sz**3 - 15 * sz**4 + 6 * sz**5)
        vel[2] = dz * (30 * sz**2 - 60 * sz**3 + 30 * sz**4) * k * inside
        acc[2] = dz * (60 * sz - 180 * sz**2 + 120 * sz**3) * k * k * inside
    pos[2] += apex * bump
    vel[2] += apex * dbump
    acc[2] += apex * ddbump
    return pos, vel, acc


# ----------------------------------------------------------------------------------------------------------
# The controller
# ----------------------------------------------------------------------------------------------------------


class LowLevelController:
    """OSC tracking controller for a floating-base robot described by a :class:`RobotSpec`.

    ``update(t, q, v, plan) -> tau`` (na,) in the order of ``spec.actuated_joints``. ``last`` holds the last
    :class:`QpSolution`, ``stats`` the counters and timings.
    """

    def __init__(self, spec: RobotSpec, config: OscConfig | None = None):
        self.spec = spec
        self.config = config or OscConfig()
        self.model = pin.Model(spec.model)
        model = self.model
        self.data = model.createData()
        self.qp = WholeBodyQp(self.config)
        self.stats = OscStats()
        self.last: QpSolution | None = None
        self.mass = float(sum(inertia.mass for inertia in model.inertias))
        # operational frames for contact points and loop points
        self._point_frames: dict[str, int] = {}
        for name, (link, pt) in spec.contact_points.items():
            self._point_frames[name] = self._add_point_frame("osc_cp_" + name, link, pt)
        self._loop_frames = []
        for lp in spec.loops:
            fa = self._add_point_frame(f"osc_loop_{lp.name}_a", lp.link_a, lp.point_a)
            fb = self._add_point_frame(f"osc_loop_{lp.name}_b", lp.link_b, lp.point_b)
            self._loop_frames.append((fa, fb))
        self.data = model.createData()
        self._base_frame = model.getFrameId(spec.base_link)
        # actuation selection
        self.act_v = np.array([model.joints[model.getJointId(j)].idx_v for j in spec.actuated_joints])
        self.act_q = np.array([model.joints[model.getJointId(j)].idx_q for j in spec.actuated_joints])
        self.S = np.zeros((model.nv, len(self.act_v)))
        self.S[self.act_v, np.arange(len(self.act_v))] = 1.0
        self.tau_limit = np.asarray(spec.torque_limits, float)
        posture = spec.posture_joints if spec.posture_joints is not None else spec.actuated_joints
        self.post_v = np.array([model.joints[model.getJointId(j)].idx_v for j in posture])
        self.post_q = np.array([model.joints[model.getJointId(j)].idx_q for j in posture])
        self.q_nominal: np.ndarray | None = None
        self._loops_full_rank: bool | None = None
        self._basis_layout: dict = {}
        self._wrench_layout: dict = {}
        self._kin: dict = {}
        self._kin_v = None
        self._zero_v = np.zeros(model.nv)
        self._posture_J = np.zeros((len(self.post_v), model.nv))
        self._posture_J[np.arange(len(self.post_v)), self.post_v] = 1.0
        self._posture_J.flags.writeable = False
        self._tril = np.tril_indices(model.nv, -1)
        self._impact_B: np.ndarray | None = None
        # leg structure: velocity indices of each foot's leg and the loops that close on it
        self._foot_dofs, self._foot_loops, self._foot_act = {}, {}, {}
        for foot, points in spec.feet.items():
            chain = set()
            for p in points:
                chain |= set(int(j) for j in model.supports[model.frames[self._point_frames[p]].parentJoint])
            chain -= {0, 1}
            loops = []
            for i, (fa, fb) in enumerate(self._loop_frames):
                ja = set(int(j) for j in model.supports[model.frames[fa].parentJoint]) - {0, 1}
                jb = set(int(j) for j in model.supports[model.frames[fb].parentJoint]) - {0, 1}
                if (ja | jb) & chain:
                    loops.append(i)
                    chain |= ja | jb
            dofs = sorted(v for j in chain for v in range(model.joints[j].idx_v,
                                                           model.joints[j].idx_v + model.joints[j].nv))
            self._foot_dofs[foot] = np.array(dofs)
            self._foot_loops[foot] = loops
            self._foot_act[foot] = np.array([i for i, vi in enumerate(self.act_v) if vi in set(dofs)])
        # swing bookkeeping
        self._swing_foot: str | None = None
        self._swing_start: dict[str, np.ndarray] = {}
        self._swing_t0 = 0.0

    @classmethod
    def from_cassie(cls, cassie, config: OscConfig | None = None) -> LowLevelController:
        """Controller for ``srbd.cassie.load_cassie(...)``'s description."""
        return cls(RobotSpec.from_cassie(cassie), config)

    # ------------------------------------------------------------------ helpers
    def _add_point_frame(self, name, link, point) -> int:
        model = self.model
        body = model.frames[model.getFrameId(link)]
        placement = body.placement * pin.SE3(np.eye(3), np.asarray(point, float))
        return model.addFrame(pin.Frame(name, body.parentJoint, model.getFrameId(link), placement,
                                        pin.FrameType.OP_FRAME))

    def set_nominal(self, q_nominal: np.ndarray) -> None:
        """Posture reference (nq,) for the posture term (e.g. the standing configuration)."""
        self.q_nominal = np.asarray(q_nominal, float).copy()

    def compute_terms(self, q, v):
        """Kinematics and dynamics at (q, v): fill ``self.data``; ``self.M`` is the symmetrized M."""
        model, data = self.model, self.data
        pin.computeAllTerms(model, data, q, v)
        M = np.array(data.M)  # crba fills the upper triangle only
        il = self._tril
        M[il] = M.T[il]
        self.M = M
        self.h = data.nle.copy()
        pin.centerOfMass(model, data, q, v, self._zero_v)  # also second-order kinematics with a = 0
        pin.updateFramePlacements(model, data)
        self._kin = {}  # point kinematics of this (q, v), filled on demand
        self._kin_v = v
        self.com = data.com[0].copy()
        self.vcom = data.vcom[0].copy()
        self.com_drift = data.acom[0].copy()
        self.Jcom = data.Jcom.copy()

    def point_kinematics(self, frame_id, v):
        """World position (3), Jacobian (3, nv), velocity (3) and drift J̇v (3) of an operational point.

        Cached per :meth:`compute_terms` call when ``v`` is the array passed to it (read-only arrays)."""
        cached = self._kin.get(frame_id) if v is self._kin_v else None
        if cached is not None:
            return cached
        model, data = self.model, self.data
        J = pin.getFrameJacobian(model, data, frame_id, LWA)[:3]
        a = pin.getFrameClassicalAcceleration(model, data, frame_id, LWA).linear
        out = (data.oMf[frame_id].translation.copy(), J, J @ v, np.asarray(a).copy())
        if v is self._kin_v:
            for arr in out:
                arr.flags.writeable = False
            self._kin[frame_id] = out
        return out

    def foot_points(self, foot: str):
        return [self._point_frames[p] for p in self.spec.feet[foot]]

    def foot_position(self, foot: str) -> np.ndarray:
        """Mean world position of the foot's contact points (after ``compute_terms``)."""
        pts = self.foot_points(foot)
        return sum(self.data.oMf[f].translation for f in pts) / len(pts)

    def base_pose(self):
        """World rotation (3, 3) and position (3) of the base link, after ``compute_terms``."""
        M = self.data.oMf[self._base_frame]
        return M.rotation.copy(), M.translation.copy()

    def _constraint_basis(self, stance_feet, n_loops):
        """Independent combinations of the stacked contact and loop rows without an SVD, or None.

        A two-point (line) foot gives 6 rows of rank 5: keep the first point's 3 rows and the two components
        of the point difference orthogonal to the toe-heel line (the component along it is identically the
        centripetal term of a rigid body). Loop rows are kept whole when their Jacobian has full rank (checked
        once with an SVD at the first call). Returns None (use the SVD) for any other case.
        """
        if self._loops_full_rank is None:
            if n_loops:
                Jl = np.vstack([pin.getFrameJacobian(self.model, self.data, fa, LWA)[:3]
                                - pin.getFrameJacobian(self.model, self.data, fb, LWA)[:3]
                                for fa, fb in self._loop_frames])
                sv = np.linalg.svd(Jl, compute_uv=False)
                self._loops_full_rank = bool(sv[-1] > 1e-3 * sv[0])
            else:
                self._loops_full_rank = True
        if not self._loops_full_rank:
            return None
        key = (tuple(stance_feet), n_loops)
        layout = self._basis_layout.get(key)
        if layout is None:  # the constant part (identity blocks) and where the line feet's rows go
            sizes = []
            for foot in stance_feet:
                k = len(self.foot_points(foot))
                if k > 2:
                    return None
                sizes.append(k)
            rows_in = 3 * sum(sizes) + 3 * n_loops
            rows_out = sum(3 if k == 1 else 5 for k in sizes) + 3 * n_loops
            T0 = np.zeros((rows_out, rows_in))
            lines = []
            r = c = 0
            for foot, k in zip(stance_feet, sizes):
                T0[r:r + 3, c:c + 3] = np.eye(3)
                if k == 2:
                    lines.append((r, c, *self.foot_points(foot)))
                r += 3 if k == 1 else 5
                c += 3 * k
            T0[r:, c:] = np.eye(3 * n_loops)
            layout = self._basis_layout[key] = (T0, lines)
        T0, lines = layout
        T = T0.copy()
        oMf = self.data.oMf
        for r, c, p0, p1 in lines:
            u = oMf[p0].translation - oMf[p1].translation
            u = u / np.linalg.norm(u)
            a = _EZ if abs(u[2]) < 0.9 else _EX
            b1 = _cross3(u, a)
            b1 /= np.linalg.norm(b1)
            b2 = _cross3(u, b1)  # b1, b2 orthonormal and orthogonal to u
            T[r + 3, c:c + 3], T[r + 3, c + 3:c + 6] = b1, -b1
            T[r + 4, c:c + 3], T[r + 4, c + 3:c + 6] = b2, -b2
        return T

    # ------------------------------------------------------------------ stance wrench map
    def stance_torques(self, foot: str, force, moment=None, moment_axes=(1, 2)):
        """Static map of the foot wrench to the leg's actuated torques (``τ = -Jᵀf`` with loops respected).

        The wrench (world force (3) N, moment (3) about the foot centre, rows ``moment_axes``) is distributed
        on the foot's contact points by the minimum-norm solution, then ``S τ + J_cᵀ f + J_loopᵀ λ = 0`` is
        solved on the leg's joints in least squares. Returns the actuated indices and torques (clipped).
        """
        model, data = self.model, self.data
        pts = self.foot_points(foot)
        center = self.foot_position(foot)
        G = self._wrench_map(pts, center, moment_axes)
        target = np.concatenate([np.asarray(force, float), np.zeros(len(moment_axes)) if moment is None
                                 else np.asarray(moment, float)[list(moment_axes)]])
        fpts = np.linalg.lstsq(G, target, rcond=None)[0]
        dofs = self._foot_dofs[foot]
        Jc = np.vstack([pin.getFrameJacobian(model, data, f, LWA)[:3] for f in pts])[:, dofs]
        rhs = -Jc.T @ fpts
        cols = [self.S[dofs][:, self._foot_act[foot]]]
        for i in self._foot_loops[foot]:
            fa, fb = self._loop_frames[i]
            Jl = (pin.getFrameJacobian(model, data, fa, LWA)[:3]
                  - pin.getFrameJacobian(model, data, fb, LWA)[:3])
            cols.append(Jl[:, dofs].T)
        Amat = np.hstack(cols)
        x = np.linalg.lstsq(Amat, rhs, rcond=None)[0]
        idx = self._foot_act[foot]
        tau = np.clip(x[: len(idx)], -self.tau_limit[idx], self.tau_limit[idx])
        return idx, tau

    def _wrench_map(self, pts, center, moment_axes):
        """(3 + len(moment_axes), 3k): point forces -> total force and the moment rows about ``center``."""
        k, axes = len(pts), tuple(moment_axes)
        G0 = self._wrench_layout.get((k, axes))
        if G0 is None:  # the force rows are constant
            G0 = np.zeros((3 + len(axes), 3 * k))
            for j in range(k):
                G0[:3, 3 * j:3 * j + 3] = np.eye(3)
            self._wrench_layout[(k, axes)] = G0
        G = G0.copy()
        oMf = self.data.oMf
        for j, f in enumerate(pts):
            rx, ry, rz = oMf[f].translation - center
            skew = ((0.0, -rz, ry), (rz, 0.0, -rx), (-ry, rx, 0.0))  # pin.skew(r), rows
            for i, ax in enumerate(axes):
                G[3 + i, 3 * j:3 * j + 3] = skew[ax]
        return G

    # ------------------------------------------------------------------ main update
    def update(self, t: float, q: np.ndarray, v: np.ndarray, plan: LowLevelPlan,
               terms_ready: bool = False) -> np.ndarray:
        """One controller tick: returns joint torques (na,) in ``spec.actuated_joints`` order.

        ``terms_ready=True`` skips :meth:`compute_terms` when the caller already called it at this (q, v).
        """
        t_start = time.perf_counter()
        cfg = self.config
        model = self.model
        if not terms_ready:
            self.compute_terms(q, v)
        if self.q_nominal is None:
            self.q_nominal = np.asarray(q, float).copy()

        stance_feet = list(self.spec.feet) if plan.stance == "double" else [plan.stance]
        for foot in stance_feet:
            if foot not in self.spec.feet:
                raise ValueError(f"unknown stance {plan.stance!r}; feet: {list(self.spec.feet)}")
        swing_feet = [f for f in self.spec.feet if f not in stance_feet]

        # contacts
        Jc_rows, dc_rows, cpts = [], [], []
        for foot in stance_feet:
            for f in self.foot_points(foot):
                _, J, vel, drift = self.point_kinematics(f, v)
                Jc_rows.append(J)
                dc_rows.append(-drift - cfg.kd_contact * vel)
                cpts.append(f)
        Jc = np.vstack(Jc_rows) if Jc_rows else np.zeros((0, model.nv))
        dc = np.concatenate(dc_rows) if dc_rows else np.zeros(0)
        basis = None
        if cfg.constraint_basis == "analytic":
            basis = self._constraint_basis(stance_feet, len(self._loop_frames))
        # loops
        Jl_rows, dl_rows = [], []
        for fa, fb in self._loop_frames:
            pa, Ja, va, aa = self.point_kinematics(fa, v)
            pb, Jb, vb, ab = self.point_kinematics(fb, v)
            Jl_rows.append(Ja - Jb)
            dl_rows.append(-(aa - ab) - cfg.kp_loop * (pa - pb) - cfg.kd_loop * (va - vb))
        Jl = np.vstack(Jl_rows) if Jl_rows else np.zeros((0, model.nv))
        dl = np.concatenate(dl_rows) if dl_rows else np.zeros(0)

        tasks = self._tasks(t, q, v, plan, stance_feet, swing_feet, cpts)

        force_rows, fixed = [], None
        if plan.stance != "double" and plan.force is not None:
            foot = plan.stance
            if cfg.stance_force == "track" and cfg.w_force > 0:
                G = self._wrench_map(self.foot_points(foot), self.foot_position(foot), plan.moment_axes)
                target = np.concatenate([plan.force, np.zeros(len(plan.moment_axes)) if plan.moment is None
                                         else np.asarray(plan.moment)[list(plan.moment_axes)]])
                force_rows.append((G, target, cfg.w_force))
            elif cfg.stance_force == "jacobian":
                fixed = self.stance_torques(foot, plan.force, plan.moment, plan.moment_axes)

        warm_hits = self.qp.warm_hits
        sol = self.qp.solve(self.M, self.h, self.S, Jc, dc, Jl, dl, tasks, self.tau_limit,
                            force_rows=force_rows, fixed_tau=fixed, force_scale=self.mass * 9.81 / 2,
                            basis=basis)
        st = self.stats
        st.ticks += 1
        if sol.path == "kkt":
            st.fast += 1
        elif sol.path == "active-set":
            st.active_set += 1
            st.active_set_warm += self.qp.warm_hits - warm_hits
        elif sol.ok:
            st.fallback += 1
        else:
            st.failed += 1
        tau = np.clip(sol.tau, -self.tau_limit, self.tau_limit)
        if np.any(np.abs(sol.tau) > self.tau_limit + 1e-6):
            st.clipped += 1
        self.last = sol
        st.times.append(time.perf_counter() - t_start)
        return tau

    # ------------------------------------------------------------------ tasks
    def _tasks(self, t, q, v, plan, stance_feet, swing_feet, cpts):
        cfg = self.config
        model, data = self.model, self.data
        tasks = []
        # pelvis orientation
        R, pbase = self.base_pose()
        if plan.pelvis_rotation is not None:
            Rd = np.asarray(plan.pelvis_rotation, float)
        elif plan.pelvis_rpy is not None:
            Rd = pin.rpy.rpyToMatrix(np.asarray(plan.pelvis_rpy, float))  # Rz(yaw) Ry(pitch) Rx(roll)
        else:
            Rd = np.eye(3)
        Jb = pin.getFrameJacobian(model, data, self._base_frame, LWA)
        ab = pin.getFrameClassicalAcceleration(model, data, self._base_frame, LWA)
        omega = Jb[3:] @ v
        e_rot = pin.log3(R @ Rd.T)  # world-frame rotation error
        self._impact_B = self._impact_directions(t, v, plan, swing_feet)
        self._dterms = []
        kd_o = cfg.kd_orientation
        a_rot = -cfg.kp_orientation * e_rot - kd_o * self._proj(Jb[3:], omega, kd_o, len(tasks)) - ab.angular
        tasks.append((Jb[3:], a_rot, cfg.w_orientation))
        # height (CoM or base) and CoM xy in double support
        vd = np.zeros(3) if plan.com_velocity is None else np.asarray(plan.com_velocity, float)
        if plan.base_height is not None:
            vb = Jb[2] @ v
            a_z = (-cfg.kp_com * (pbase[2] - plan.base_height)
                   - cfg.kd_com * self._proj(Jb[2:3], np.array([vb - vd[2]]), cfg.kd_com, len(tasks))[0]
                   - ab.linear[2])
            tasks.append((Jb[2:3], np.array([a_z]), cfg.w_com))
        else:
            zd = plan.com_height if plan.com_height is not None else self.com[2]
            a_z = (-cfg.kp_com * (self.com[2] - zd)
                   - cfg.kd_com * self._proj(self.Jcom[2:3], np.array([self.vcom[2] - vd[2]]), cfg.kd_com,
                                            len(tasks))[0]
                   - self.com_drift[2])
            tasks.append((self.Jcom[2:3], np.array([a_z]), cfg.w_com))
        if plan.stance == "double":
            xy = plan.com_xy
            if xy is None:
                xy = np.mean([self.data.oMf[f].translation[:2] for f in cpts], axis=0)
            a_xy = (-cfg.kp_com_xy * (self.com[:2] - xy) - self.com_drift[:2]
                    - cfg.kd_com_xy * self._proj(self.Jcom[:2], self.vcom[:2] - vd[:2], cfg.kd_com_xy,
                                                 len(tasks)))
            tasks.append((self.Jcom[:2], a_xy, cfg.w_com))
        elif cfg.w_com_sagittal > 0 and (plan.com_xy is not None or plan.com_velocity is not None):
            # single stance: the foot can push a pitch moment, so the CoM along the heading is controllable
            yaw = np.arctan2(R[1, 0], R[0, 0])
            d = np.array([np.cos(yaw), np.sin(yaw), 0.0])
            e = 0.0 if plan.com_xy is None else d[:2] @ (self.com[:2] - np.asarray(plan.com_xy, float))
            Js = (d @ self.Jcom)[None]
            a_s = (-cfg.kp_com_xy * e - cfg.kd_com_xy * self._proj(Js, np.array([d @ (self.vcom - vd)]),
                                                             cfg.kd_com_xy, len(tasks))[0]
                   - d @ self.com_drift)
            tasks.append((Js, np.array([a_s]), cfg.w_com_sagittal))
        # swing foot: centre of its contact points along the swing trajectory, plus the foot kept level and
        # aligned with the pelvis heading (rows of the toe-minus-heel vector)
        for foot in swing_feet:
            if plan.swing_target is None:
                continue
            pts = self.foot_points(foot)
            kin = [self.point_kinematics(f, v) for f in pts]
            inv = 1.0 / len(kin)
            center = sum(k[0] for k in kin) * inv
            if self._swing_foot != foot:
                self._swing_foot = foot
                self._swing_t0 = t if plan.liftoff_time is None else plan.liftoff_time
                self._swing_start = center.copy()
            t1 = plan.touchdown_time if plan.touchdown_time is not None else self._swing_t0 + 0.35
            apex = plan.swing_height if plan.swing_height is not None else cfg.swing_height
            pd, vdes, ades = swing_trajectory(self._swing_start, np.asarray(plan.swing_target, float),
                                              self._swing_t0, t1, t, apex, cfg.swing_down_speed,
                                              cfg.swing_step_profile)
            J = sum(k[1] for k in kin) * inv
            vel = sum(k[2] for k in kin) * inv
            drift = sum(k[3] for k in kin) * inv
            kd_s = cfg.kd_swing
            a = (ades - cfg.kp_swing * (center - pd) - kd_s * self._proj(J, vel - vdes, kd_s, len(tasks))
                 - drift)
            tasks.append((J, a, cfg.w_swing))
            if len(kin) >= 2:
                # toe - heel (first minus last point): zero z (level) and zero lateral (heading) component
                yaw = np.arctan2(R[1, 0], R[0, 0])
                lat = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
                rows = np.vstack([np.array([0.0, 0.0, 1.0]), lat])
                dvec = kin[0][0] - kin[-1][0]
                dJ = kin[0][1] - kin[-1][1]
                dvel = kin[0][2] - kin[-1][2]
                ddrift = kin[0][3] - kin[-1][3]
                a_l = (-cfg.kp_swing * (rows @ dvec) - rows @ ddrift
                       - kd_s * self._proj(rows @ dJ, rows @ dvel, kd_s, len(tasks)))
                tasks.append((rows @ dJ, a_l, cfg.w_swing))
        if not swing_feet or plan.swing_target is None:
            if plan.stance == "double":
                self._swing_foot = None
        # posture (actuated joints)
        if cfg.w_posture > 0 and len(self.post_v):
            dq = pin.difference(model, self.q_nominal, q)[self.post_v]
            a = -cfg.kp_posture * dq - cfg.kd_posture * v[self.post_v]
            tasks.append((self._posture_J, a, cfg.w_posture))
        return self._project(tasks)

    def _impact_directions(self, t, v, plan, swing_feet):
        """``M⁻¹ J_impᵀ`` (nv, 3k) of the impacting foot's contact points inside the impact window (``|t -
        touchdown_time| < impact_window``), else None. The impacting foot is ``plan.impact_foot`` (e.g. the
        foot that just landed, in the double support after a touchdown) or else the swing foot."""
        cfg = self.config
        feet = [plan.impact_foot] if plan.impact_foot is not None else swing_feet
        if not (cfg.impact_invariant and feet and plan.touchdown_time is not None
                and abs(t - plan.touchdown_time) < cfg.impact_window):
            return None
        Jimp = np.vstack([self.point_kinematics(f, v)[1] for foot in feet for f in self.foot_points(foot)])
        return scipy.linalg.solve(self.M, Jimp.T, assume_a="pos")

    def _proj(self, J, vel_err, kd=None, task=None):
        """Record a task's D-term (Jacobian, velocity error, gain, task index) for the impact-invariant
        projection; returns the error unchanged (the projection is applied jointly in :meth:`_project`)."""
        if self._impact_B is not None and kd is not None:
            self._dterms.append((task, J, np.atleast_1d(vel_err).astype(float), kd))
        return vel_err

    def _project(self, tasks):
        """Impact-invariant projection (Yang & Posa 2021): stack the task-velocity errors, remove the part an
        impulse at the swing foot could change (``span(J M⁻¹ J_impᵀ)`` of the stacked task Jacobian), and
        replace each task's D-term error by the projected one, so impact velocity jumps are not fought."""
        if self._impact_B is None or not self._dterms:
            return tasks
        Jst = np.vstack([d[1] for d in self._dterms])
        err = np.concatenate([d[2] for d in self._dterms])
        Bt = Jst @ self._impact_B
        proj = err - Bt @ np.linalg.lstsq(Bt, err, rcond=1e-8)[0]
        self.last_projection = (err, proj)
        out = list(tasks)
        r = 0
        for task, _J, e, kd in self._dterms:
            k = len(e)
            Jt, a, w = out[task]
            out[task] = (Jt, a + kd * (e - proj[r:r + k]), w)
            r += k
        return out


_EX = np.array([1.0, 0.0, 0.0])
_EZ = np.array([0.0, 0.0, 1.0])


def _cross3(a, b) -> np.ndarray:
    """3-vector cross product (``np.cross`` has tens of µs of overhead)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def make_plan(**kwargs) -> LowLevelPlan:
    """Convenience constructor: arrays converted to float numpy arrays."""
    for k in ("force", "moment", "swing_target", "pelvis_rpy", "com_xy", "com_velocity"):
        if kwargs.get(k) is not None:
            kwargs[k] = np.asarray(kwargs[k], float)
    return LowLevelPlan(**kwargs)


__all__ = [
    "PointLoop", "RobotSpec", "OscConfig", "LowLevelPlan", "OscStats", "QpSolution", "WholeBodyQp",
    "LowLevelController", "swing_trajectory", "make_plan",
]
