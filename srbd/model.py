"""Single rigid body dynamics (report eqs 2-4) in CasADi and its affine linearization per stance (eq 5).

State ``x = [p, θ, ṗ, ω]`` (12): CoM position (m, world), Euler angles ``θ = (roll φ, pitch ϑ, yaw ψ)`` with
``R = Rz(ψ) Ry(ϑ) Rx(φ)`` (ZYX, pinocchio's rpy convention), CoM velocity (m/s), angular velocity (rad/s,
world). Stance foot ``r`` (3, m, world). Input ``u = [f, τ_y, τ_z]`` (5): contact force (N, world) and the
moment about the world y and z axes (N m), entering through ``ê = [[0,1,0],[0,0,1]]ᵀ``.

Variants:

* ``"report"`` (default, eqs 2-4): ``p̈ = f/m − g``, ``θ̇ = ω``, ``ω̇ = I⁻¹((r − p) × f + ê τ)`` with the
  constant world inertia of the nominal pose (small roll/pitch, low angular velocity).
* ``"full"``: the exact Euler-rate map ``θ̇ = E(θ)⁻¹ ω`` and the rotated inertia
  ``I(θ) = R I₀ Rᵀ`` with the gyroscopic term: ``ω̇ = I(θ)⁻¹((r − p) × f + ê τ − ω × I(θ) ω)``
  (``I₀`` = ``params.inertia`` at θ = 0). Its linearization at the nominal point (θ = 0, ω = 0) equals the
  report's, so it only matters as a simulation/prediction model.

Collocation: the transcription (``ocp``) uses trapezoidal collocation, ``x₊ − x = h/2 (ẋ + ẋ₊)``, with the
input held over each interval (the first interval's force is what the low level applies). With affine
dynamics it is one linear equality per interval touching only its two knots and one input (sparse rows, no
midpoint variables, one friction cone per interval), and it is second order in h. Hermite–Simpson would also
be linear but needs midpoint inputs (more cones) or products ``A·A`` that make every row dense in the
residual parameters.
"""

from __future__ import annotations

from functools import cached_property
from types import MappingProxyType

import casadi as ca
import numpy as np

from srbd.params import STANCES, SrbdParams, stance_index

STATE_LABELS: tuple[str, ...] = (
    "px", "py", "pz", "roll", "pitch", "yaw", "vx", "vy", "vz", "wx", "wy", "wz",
)
FOOT_LABELS: tuple[str, ...] = ("rx", "ry", "rz")
INPUT_LABELS: tuple[str, ...] = ("fx", "fy", "fz", "tau_y", "tau_z")
STATE_UNITS: tuple[str, ...] = ("m",) * 3 + ("rad",) * 3 + ("m/s",) * 3 + ("rad/s",) * 3
INPUT_UNITS: tuple[str, ...] = ("N",) * 3 + ("N m",) * 2

SLICE_P = slice(0, 3)
SLICE_THETA = slice(3, 6)
SLICE_PDOT = slice(6, 9)
SLICE_OMEGA = slice(9, 12)
SLICE_R = slice(12, 15)  # in the augmented state z = [x; r] (columns of A)
SLICE_F = slice(0, 3)
SLICE_TAU = slice(3, 5)

X_SLICES = MappingProxyType({"p": SLICE_P, "theta": SLICE_THETA, "pdot": SLICE_PDOT, "omega": SLICE_OMEGA})
Z_SLICES = MappingProxyType({**X_SLICES, "r": SLICE_R})
U_SLICES = MappingProxyType({"f": SLICE_F, "tau": SLICE_TAU})

E_HAT = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])  # ê: τ_yz -> world moment (3×2)
VARIANTS: tuple[str, ...] = ("report", "full")


def _skew(v):
    return ca.vertcat(
        ca.horzcat(0, -v[2], v[1]),
        ca.horzcat(v[2], 0, -v[0]),
        ca.horzcat(-v[1], v[0], 0),
    )


def _rot_zyx(theta):
    """R = Rz(yaw) Ry(pitch) Rx(roll) for theta = (roll, pitch, yaw) (CasADi)."""
    cr, sr = ca.cos(theta[0]), ca.sin(theta[0])
    cp, sp = ca.cos(theta[1]), ca.sin(theta[1])
    cy, sy = ca.cos(theta[2]), ca.sin(theta[2])
    rx = ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, cr, -sr), ca.horzcat(0, sr, cr))
    ry = ca.vertcat(ca.horzcat(cp, 0, sp), ca.horzcat(0, 1, 0), ca.horzcat(-sp, 0, cp))
    rz = ca.vertcat(ca.horzcat(cy, -sy, 0), ca.horzcat(sy, cy, 0), ca.horzcat(0, 0, 1))
    return rz @ ry @ rx


def euler_rate_map(theta):
    """E(θ) (3×3) with ω_world = E(θ) θ̇ for ZYX angles θ = (roll, pitch, yaw) (CasADi expression)."""
    cp, sp = ca.cos(theta[1]), ca.sin(theta[1])
    cy, sy = ca.cos(theta[2]), ca.sin(theta[2])
    return ca.vertcat(
        ca.horzcat(cy * cp, -sy, 0),
        ca.horzcat(sy * cp, cy, 0),
        ca.horzcat(-sp, 0, 1),
    )


def srbd_rhs(x, r, u, mass, inertia, gravity, variant: str = "report"):
    """ẋ of the SRBD (CasADi); ``mass``, ``inertia`` (3×3) and ``gravity`` (3) may be symbolic."""
    p, theta, pdot, omega = x[SLICE_P], x[SLICE_THETA], x[SLICE_PDOT], x[SLICE_OMEGA]
    f, tau = u[SLICE_F], u[SLICE_TAU]
    moment = ca.cross(r - p, f) + ca.DM(E_HAT) @ tau
    if variant == "report":
        theta_dot = omega
        omega_dot = ca.solve(inertia, moment)
    elif variant == "full":
        rot = _rot_zyx(theta)
        inertia_w = rot @ inertia @ rot.T
        theta_dot = ca.solve(euler_rate_map(theta), omega)
        omega_dot = ca.solve(inertia_w, moment - ca.cross(omega, inertia_w @ omega))
    else:
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
    return ca.vertcat(pdot, theta_dot, f / mass - gravity, omega_dot)


class SrbdModel:
    """SRBD dynamics and per-stance affine linearization for one ``SrbdParams`` (immutable).

    ``dynamics``: casadi.Function ``srbd(x[12], r[3], u[5]) -> xdot[12]``. ``linearize(stance)`` ->
    ``(A 12×15, B 12×5, b 12)`` with ``ẋ ≈ A [x; r] + B u + b`` about
    ``(p*, θ=0, ṗ=0, ω=0, r*_s, f*_s, τ=0)``, from ``casadi.jacobian``;
    results are cached and returned read-only.
    """

    nx = 12
    nr = 3
    nu = 5
    nz = 15
    state_labels = STATE_LABELS
    foot_labels = FOOT_LABELS
    input_labels = INPUT_LABELS
    x_slices = X_SLICES
    z_slices = Z_SLICES
    u_slices = U_SLICES
    stances = STANCES

    def __init__(self, params: SrbdParams, variant: str = "report"):
        if not isinstance(params, SrbdParams):
            raise ValueError(f"params must be an SrbdParams, got {type(params).__name__}")
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
        self._params = params
        self._variant = variant
        x, r, u = ca.SX.sym("x", 12), ca.SX.sym("r", 3), ca.SX.sym("u", 5)
        xdot = srbd_rhs(x, r, u, params.mass, ca.DM(params.inertia), ca.DM(params.gravity), variant)
        self._dynamics = ca.Function("srbd", [x, r, u], [xdot], ["x", "r", "u"], ["xdot"])
        z = ca.vertcat(x, r)
        self._jacobian = ca.Function(
            "srbd_jac", [x, r, u], [ca.jacobian(xdot, z), ca.jacobian(xdot, u)], ["x", "r", "u"], ["A", "B"]
        )
        self._cache: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    @property
    def params(self) -> SrbdParams:
        return self._params

    @property
    def variant(self) -> str:
        return self._variant

    @property
    def dynamics(self) -> ca.Function:
        """casadi.Function ``srbd``: inputs ``x`` (12), ``r`` (3), ``u`` (5); output ``xdot`` (12)."""
        return self._dynamics

    def __call__(self, x, r, u) -> np.ndarray:
        """Numeric ẋ (12,) of the nonlinear model."""
        return np.asarray(self._dynamics(x, r, u), dtype=float).reshape(12)

    def nominal(self, stance: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Linearization point ``(x*, r*_s, u*_s)``: standing at p* with zero velocity, f*_s, τ = 0."""
        s = stance_index(stance)
        x = np.zeros(12)
        x[SLICE_P] = self._params.com
        u = np.zeros(5)
        u[SLICE_F] = self._params.force[s]
        return x, self._params.feet[s].copy(), u

    def linearize(self, stance: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A, B, b)``: 12×15, 12×5, 12 (read-only arrays) of eq 5 for ``stance`` ("left"/"right")."""
        stance_index(stance)
        if stance not in self._cache:
            a, b_mat, b = self.linearize_at(*self.nominal(stance))
            for arr in (a, b_mat, b):
                arr.setflags(write=False)
            self._cache[stance] = (a, b_mat, b)
        return self._cache[stance]

    def linearize_at(self, x, r, u) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A, B, b)`` of the first-order expansion about any point ``(x, r, u)`` (e.g. a reference gait,
        the report's suggested extension): ``ẋ ≈ A [x; r] + B u + b``, exact at that point. Not cached."""
        x0, r0, u0 = (np.asarray(v, dtype=float).reshape(n) for v, n in ((x, 12), (r, 3), (u, 5)))
        jac_a, jac_b = self._jacobian(x0, r0, u0)
        a = np.array(jac_a, dtype=float)
        b_mat = np.array(jac_b, dtype=float)
        b = self(x0, r0, u0) - a @ np.concatenate([x0, r0]) - b_mat @ u0
        return a, b_mat, b

    def affine(self, stance: str, x, r, u) -> np.ndarray:
        """ẋ (12,) of the affine model of ``stance``."""
        a, b_mat, b = self.linearize(stance)
        z = np.concatenate([np.asarray(x, float), np.asarray(r, float)])
        return a @ z + b_mat @ np.asarray(u, float) + b

    @cached_property
    def feature_mask(self) -> np.ndarray:
        """Structural pattern (12×21, bool) of ``[A | B | b]`` over the features ``[x, r, u, 1]``, by block.

        Block row ``j`` of x regresses on feature block ``k`` iff some entry of the CasADi jacobian block is
        structurally non-zero with the model parameters (m, I, g) and the linearization point symbolic; the
        constant column is non-zero where ẋ depends on g or is nonlinear. For the report variant: p rows on
        ṗ; θ rows on ω; ṗ rows on f and 1; ω rows on p, r, f, τ and 1 (DESIGN §3 "sparse").
        """
        x, r, u = ca.SX.sym("x", 12), ca.SX.sym("r", 3), ca.SX.sym("u", 5)
        m, g, inertia = ca.SX.sym("m"), ca.SX.sym("g", 3), ca.SX.sym("I", 3, 3)
        xdot = srbd_rhs(x, r, u, m, inertia, g, self._variant)
        w = ca.vertcat(x, r, u)
        jac = ca.jacobian(xdot, w)
        elem = np.array(ca.DM(jac.sparsity(), 1).full(), dtype=bool)
        nonlinear = np.array(ca.DM(ca.jacobian(ca.vec(jac), w).sparsity(), 1).full(), dtype=bool)
        nonlinear = nonlinear.reshape(12, 20, 20, order="F").any(axis=(1, 2))
        const = np.array(ca.DM(ca.jacobian(xdot, g).sparsity(), 1).full(), dtype=bool).any(axis=1) | nonlinear
        blocks_row = [SLICE_P, SLICE_THETA, SLICE_PDOT, SLICE_OMEGA]
        blocks_col = [SLICE_P, SLICE_THETA, SLICE_PDOT, SLICE_OMEGA, SLICE_R, slice(15, 18), slice(18, 20)]
        mask = np.zeros((12, 21), dtype=bool)
        for rows in blocks_row:
            for cols in blocks_col:
                if elem[rows, cols].any():
                    mask[rows, cols] = True
            mask[rows, 20] = const[rows].any()
        mask.setflags(write=False)
        return mask

    @cached_property
    def trapezoidal(self) -> ca.Function:
        """Trapezoidal collocation defect ``x1 − x0 − h/2 (xdot0 + xdot1)`` (12) as a casadi.Function with
        inputs ``x0, x1, xdot0, xdot1`` (12 each), ``h`` (s); output ``defect``."""
        x0, x1, d0, d1 = (ca.SX.sym(n, 12) for n in ("x0", "x1", "xdot0", "xdot1"))
        h = ca.SX.sym("h")
        return ca.Function(
            "trapezoidal", [x0, x1, d0, d1, h], [x1 - x0 - 0.5 * h * (d0 + d1)],
            ["x0", "x1", "xdot0", "xdot1", "h"], ["defect"],
        )

    def __repr__(self) -> str:
        return f"SrbdModel(mass={self._params.mass:.3f}, variant={self._variant!r})"
