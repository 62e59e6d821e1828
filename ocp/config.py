"""``MpcConfig``: every setting of the collocation MPC, validated (frozen dataclass, saved with results)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from ocp.gait import GaitSchedule

CONES = ("soc", "pyramid")
RESIDUAL_STRUCTURES = ("dense", "sparse")
RESIDUAL_BLOCKS = ("p", "theta", "pdot", "omega")


def _tuple(value: Any, n: int, name: str, positive: bool = False, nonneg: bool = False) -> tuple[float, ...]:
    arr = np.array(value, dtype=float).ravel()
    if arr.shape != (n,):
        raise ValueError(f"{name} must have {n} entries, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    if positive and np.any(arr <= 0):
        raise ValueError(f"{name} must be positive, got {arr.tolist()}")
    if nonneg and np.any(arr < 0):
        raise ValueError(f"{name} must be non-negative, got {arr.tolist()}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class MpcConfig:
    """Settings of ``SrbdMpc`` (SI units). The defaults are the working Cassie configuration.

    Gait: ``mode_duration`` (s), ``knots_per_mode`` intervals per stance mode, ``n_modes`` modes in the
    horizon (current one included).
    Cost (eq 6a) ``Σ x̃ᵀQx̃ + ũᵀRũ + x̃_TᵀQ_f x̃_T``: ``q_diag``/``qf_diag`` over ``x`` (12, SI units);
    ``r_diag`` over the *scaled* input ``ũ / (m g, m g, m g, m g l, m g l)`` with ``l = moment_scale`` (m),
    so the weights are dimensionless; ``foothold_weight`` (1/m²) pulls each planned foothold towards its
    nominal offset from the desired CoM at touchdown (0 = eq 6a exactly).
    Reference: CoM height ``height`` (m) above the current stance foot (``None`` = nominal p*_z − r*_z),
    θ = 0, the commanded planar velocity; ``height_ramp`` (s): the reference height moves from the previous
    mode's ground to the mode's own over the first ``height_ramp`` s of each mode (smoothstep; 0 = a step at
    the mode boundary, the report's reference; > 0 keeps a terrain step from kicking the CoM).
    Constraints: friction ``mu``; ``cone`` "soc" (exact ‖f_xy‖ ≤ μ f_z) or "pyramid" (inscribed,
    |f_x|, |f_y| ≤ μ/√2 f_z); ``fz_min``/``fz_max`` (N); ``tau_max`` (|τ_y|, |τ_z| bounds, N m);
    ``cop_limit`` (m, > 0 adds ``|τ_y| ≤ cop_limit · f_z``: the centre of pressure of the line foot within
    ± ``cop_limit`` of the foot point along x, a ZMP constraint; 0 = off, the report, where the pitch torque
    is bounded by ``tau_max`` alone, even at a touchdown with little normal force); foothold
    reach box ``reach_lower``/``reach_upper`` (m) about the nominal left-foot offset r*_left − p* (mirrored
    in y for the right foot), enforced at the touchdown and lift-off knots of every planned mode (hard, or
    with ``reach_slack`` > 0 soft: an L1 penalty of ``reach_slack`` per metre of violation, exact, so a plan
    that meets the box is unchanged, while a foothold pinned out of reach gives the least-violating plan
    instead of an infeasible QP); a foothold
    given to ``solve(footholds=...)`` (e.g. moved by perception) is pinned to ± ``foothold_tolerance`` (m) in
    x and y, the others may lie anywhere within ± ``free_region`` (m) of their nominal position.
    Residuals: ``residual_structure`` "dense" (every entry of Â, B̂, b̂ a parameter) or "sparse" (only the
    structural pattern of the nominal model, ``SrbdModel.feature_mask``; fewer non-zeros, entries outside it
    are dropped and reported); ``residual_rows``: the state block rows ("p", "theta", "pdot", "omega") whose
    residual enters the dynamics (default all, the report; the others are zeroed before they reach the QP —
    e.g. ``("p", "pdot")`` keeps the translational correction and drops the angular one, which in closed loop
    mostly measures the OSC's internal torque on the pelvis).
    Solvers: Clarabel tolerance ``clarabel_tol`` (gap and feasibility) and ``clarabel_refinement``
    (iterative refinement of the KKT solves: off by default, it costs ~1/3 of the solve time here and the
    termination criteria still hold the tolerance), OSQP ``osqp_eps`` (abs and rel) with
    ``osqp_polishing``; ``max_iter`` for both (OSQP: ``osqp_max_iter``).
    """

    mode_duration: float = 0.35
    knots_per_mode: int = 5
    n_modes: int = 2
    min_remaining: float = 0.01
    q_diag: tuple[float, ...] = (0.0, 0.0, 200.0, 200.0, 200.0, 100.0, 20.0, 20.0, 10.0, 10.0, 10.0, 10.0)
    qf_diag: tuple[float, ...] = (0.0, 0.0, 1e3, 1e3, 1e3, 500.0, 100.0, 100.0, 50.0, 50.0, 50.0, 50.0)
    r_diag: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0)
    foothold_weight: float = 10.0
    height: float | None = None
    height_ramp: float = 0.0
    mu: float = 0.7
    cone: str = "soc"
    fz_min: float = 0.0
    fz_max: float = 1000.0
    tau_max: tuple[float, float] = (20.0, 10.0)
    cop_limit: float = 0.0
    reach_lower: tuple[float, float, float] = (-0.4, -0.05, -0.15)
    reach_upper: tuple[float, float, float] = (0.4, 0.15, 0.1)
    reach_slack: float = 0.0
    moment_scale: float = 0.1
    foothold_tolerance: float = 0.005
    free_region: float = 5.0
    residual_structure: str = "dense"
    residual_rows: tuple[str, ...] = RESIDUAL_BLOCKS
    clarabel_tol: float = 1e-7
    clarabel_refinement: bool = False
    max_iter: int = 50
    osqp_eps: float = 1e-7
    osqp_polishing: bool = True
    osqp_max_iter: int = 20000

    def __post_init__(self) -> None:
        _ = self.gait  # validates the gait fields
        for name, n in (("q_diag", 12), ("qf_diag", 12), ("r_diag", 5)):
            object.__setattr__(self, name, _tuple(getattr(self, name), n, name, nonneg=True))
        if np.any(np.array(self.r_diag) <= 0):
            raise ValueError(f"r_diag must be positive (strictly convex input cost), got {self.r_diag}")
        object.__setattr__(self, "tau_max", _tuple(self.tau_max, 2, "tau_max", nonneg=True))
        object.__setattr__(self, "reach_lower", _tuple(self.reach_lower, 3, "reach_lower"))
        object.__setattr__(self, "reach_upper", _tuple(self.reach_upper, 3, "reach_upper"))
        if np.any(np.array(self.reach_lower) > np.array(self.reach_upper)):
            raise ValueError(f"reach_lower {self.reach_lower} must be <= reach_upper {self.reach_upper}")
        for name in ("foothold_weight", "reach_slack", "cop_limit"):
            value = float(getattr(self, name))
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if self.height is not None and not (np.isfinite(self.height) and self.height > 0):
            raise ValueError(f"height must be positive (m) or None, got {self.height}")
        if not (np.isfinite(self.height_ramp) and self.height_ramp >= 0):
            raise ValueError(f"height_ramp must be >= 0 s, got {self.height_ramp}")
        if not (np.isfinite(self.mu) and self.mu > 0):
            raise ValueError(f"mu must be positive, got {self.mu}")
        if self.cone not in CONES:
            raise ValueError(f"cone must be one of {CONES}, got {self.cone!r}")
        if not (0 <= self.fz_min < self.fz_max and np.isfinite(self.fz_max)):
            raise ValueError(f"need 0 <= fz_min < fz_max < inf (N), got {self.fz_min}, {self.fz_max}")
        for name in ("foothold_tolerance", "free_region"):
            value = float(getattr(self, name))
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive (m), got {value}")
        if not (np.isfinite(self.moment_scale) and self.moment_scale > 0):
            raise ValueError(f"moment_scale must be positive (m), got {self.moment_scale}")
        if self.residual_structure not in RESIDUAL_STRUCTURES:
            raise ValueError(
                f"residual_structure must be one of {RESIDUAL_STRUCTURES}, got {self.residual_structure!r}"
            )
        rows = (self.residual_rows,) if isinstance(self.residual_rows, str) else tuple(self.residual_rows)
        bad = [r for r in rows if r not in RESIDUAL_BLOCKS]
        if bad or len(set(rows)) != len(rows):
            raise ValueError(f"residual_rows must be distinct names from {RESIDUAL_BLOCKS}, got {rows!r}")
        object.__setattr__(self, "residual_rows", tuple(r for r in RESIDUAL_BLOCKS if r in rows))
        for name in ("clarabel_tol", "osqp_eps"):
            value = getattr(self, name)
            if not (np.isfinite(value) and 0 < value < 1):
                raise ValueError(f"{name} must be in (0, 1), got {value}")
        for name in ("max_iter", "osqp_max_iter"):
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value}")

    @property
    def gait(self) -> GaitSchedule:
        return GaitSchedule(self.mode_duration, self.knots_per_mode, self.n_modes, self.min_remaining)

    @property
    def n_intervals(self) -> int:
        return self.gait.n_intervals

    def replace(self, **changes: Any) -> MpcConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> MpcConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ValueError(f"unknown MpcConfig fields {sorted(unknown)}; allowed {sorted(names)}")
        return cls(**data)
