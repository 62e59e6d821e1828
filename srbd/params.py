"""Single-rigid-body parameters: mass, centroidal inertia and the nominal (linearization) pose.

Conventions (report eqs 2-5):

* world frame z up; ``gravity`` is the vector ``g`` of eq 2, ``p̈ = f/m − g``, so standing on Earth
  ``gravity = [0, 0, 9.81]`` (it points *up*: it is the acceleration the ground must supply);
* ``inertia`` is the centroidal rotational inertia (kg m², about the CoM) in the world frame at the
  nominal pose;
* ``feet`` row 0 is the left stance foot ``r*_left``, row 1 the right ``r*_right`` (m, world);
* ``force`` row ``s`` is the nominal contact force ``f*_s`` (N) of stance ``s``: it lies along
  ``p* − r*_s`` (passes through the CoM, so it makes no moment) and its vertical component carries the
  weight, ``f*_s · ĝ = m |g|``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

STANCES: tuple[str, str] = ("left", "right")


def stance_index(stance: str) -> int:
    """Row of ``feet``/``force`` for ``stance`` ("left" -> 0, "right" -> 1); ValueError otherwise."""
    try:
        return STANCES.index(stance)
    except ValueError:
        raise ValueError(f"stance must be one of {STANCES}, got {stance!r}") from None


def _frozen_array(value: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array of shape {shape}: {exc}") from None
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


def weight_supporting_force(mass: float, com: Any, foot: Any, gravity: Any) -> np.ndarray:
    """Force (N, 3) along ``com − foot`` whose component along ``gravity`` equals ``mass·|gravity|``."""
    direction = np.asarray(com, dtype=float) - np.asarray(foot, dtype=float)
    g = np.asarray(gravity, dtype=float)
    along = float(direction @ g)
    if along <= 1e-9 * max(np.linalg.norm(direction) * np.linalg.norm(g), 1e-300):
        raise ValueError(
            f"the CoM {np.asarray(com).tolist()} must be above the foot {np.asarray(foot).tolist()} "
            f"(along gravity {g.tolist()}) for a weight-supporting force through the CoM"
        )
    return mass * float(g @ g) / along * direction


@dataclass(frozen=True, eq=False)
class SrbdParams:
    """Parameters of the single rigid body model (SI units, world frame; see the module docstring).

    ``force`` may be left ``None``: it is then the weight-supporting force through the CoM for each stance.
    Arrays are stored as read-only float copies.
    """

    mass: float
    inertia: np.ndarray  # (3, 3) kg m², world frame, about the CoM
    com: np.ndarray  # (3,) p*, m
    feet: np.ndarray  # (2, 3) r*_left, r*_right, m
    force: np.ndarray | None = None  # (2, 3) f*_left, f*_right, N
    gravity: np.ndarray = dataclasses.field(default_factory=lambda: np.array([0.0, 0.0, 9.81]))  # (3,) m/s²

    def __post_init__(self) -> None:
        try:
            mass = float(self.mass)
        except (TypeError, ValueError):
            raise ValueError(f"mass must be a positive number, got {self.mass!r}") from None
        if not np.isfinite(mass) or mass <= 0.0:
            raise ValueError(f"mass must be positive and finite, got {mass}")
        object.__setattr__(self, "mass", mass)
        inertia = _frozen_array(self.inertia, (3, 3), "inertia")
        if not np.allclose(inertia, inertia.T, rtol=1e-9, atol=1e-12 * max(np.abs(inertia).max(), 1.0)):
            raise ValueError(f"inertia must be symmetric, got {inertia.tolist()}")
        eig = np.linalg.eigvalsh(inertia)
        if eig[0] <= 0.0:
            raise ValueError(f"inertia must be positive definite, eigenvalues {eig.tolist()}")
        object.__setattr__(self, "inertia", inertia)
        object.__setattr__(self, "com", _frozen_array(self.com, (3,), "com"))
        object.__setattr__(self, "feet", _frozen_array(self.feet, (2, 3), "feet"))
        gravity = _frozen_array(self.gravity, (3,), "gravity")
        if np.linalg.norm(gravity) <= 0.0:
            raise ValueError("gravity must be non-zero (use [0, 0, 9.81]: eq 2 reads p̈ = f/m − g)")
        object.__setattr__(self, "gravity", gravity)
        if self.force is None:
            force = np.array([weight_supporting_force(mass, self.com, foot, gravity) for foot in self.feet])
        else:
            force = self.force
        object.__setattr__(self, "force", _frozen_array(force, (2, 3), "force"))

    # --- access ---------------------------------------------------------------------------------------
    def foot(self, stance: str) -> np.ndarray:
        """Nominal stance foot r*_s (3,)."""
        return self.feet[stance_index(stance)]

    def nominal_force(self, stance: str) -> np.ndarray:
        """Nominal contact force f*_s (3,)."""
        return self.force[stance_index(stance)]

    @property
    def weight(self) -> float:
        """m |g| (N)."""
        return self.mass * float(np.linalg.norm(self.gravity))

    # --- comparison and serialization -----------------------------------------------------------------
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SrbdParams):
            return NotImplemented
        names = ("inertia", "com", "feet", "force", "gravity")
        same = (np.array_equal(getattr(self, n), getattr(other, n)) for n in names)
        return self.mass == other.mass and all(same)

    __hash__ = None  # type: ignore[assignment]

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (lists of floats); ``from_dict`` inverts it exactly."""
        return {
            "mass": self.mass,
            "inertia": self.inertia.tolist(),
            "com": self.com.tolist(),
            "feet": self.feet.tolist(),
            "force": self.force.tolist(),
            "gravity": self.gravity.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SrbdParams:
        """Inverse of ``to_dict``; unknown keys raise ValueError."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ValueError(f"unknown SrbdParams fields {sorted(unknown)}; allowed {sorted(names)}")
        return cls(**data)

    def replace(self, **changes: Any) -> SrbdParams:
        """Copy with fields changed (``force`` recomputed unless given when mass/com/feet/gravity change)."""
        if "force" not in changes and set(changes) & {"mass", "com", "feet", "gravity"}:
            changes["force"] = None
        return dataclasses.replace(self, **changes)

    # --- Cassie ---------------------------------------------------------------------------------------
    @classmethod
    def from_cassie(
        cls,
        cassie: Any = None,
        height: float | None = None,
        foot_spread: float | None = None,
        gravity: Any = (0.0, 0.0, 9.81),
    ) -> SrbdParams:
        """Parameters of Cassie standing at ``height`` with ``foot_spread`` (both as
        ``cassie.standing_configuration`` defines them; ``None`` = that function's defaults).

        ``cassie`` is a ``srbd.cassie.load_cassie()`` description (loaded if ``None``): mass, CoM and
        world-frame centroidal inertia come from ``cassie.centroidal(q)``; each foot r* is the midpoint of its
        toe and heel contact points; f* is the weight-supporting force through the CoM.
        """
        import pinocchio as pin

        if cassie is None:
            from srbd.cassie import load_cassie

            cassie = load_cassie()
        kwargs = {}
        if height is not None:
            kwargs["height"] = float(height)
        if foot_spread is not None:
            kwargs["foot_spread"] = float(foot_spread)
        q = np.asarray(cassie.standing_configuration(**kwargs), dtype=float)
        mass, com, inertia = cassie.centroidal(q)
        model = cassie.model
        data = model.createData()
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)

        def point(name: str) -> np.ndarray:
            link, local = cassie.contact_points[name]
            frame = model.getFrameId(link)
            if frame >= len(model.frames):
                raise ValueError(f"contact point {name!r}: link {link!r} is not a frame of the Cassie model")
            return data.oMf[frame].act(np.asarray(local, dtype=float))

        feet = np.array([0.5 * (point(f"{side}_toe") + point(f"{side}_heel")) for side in STANCES])
        inertia = np.asarray(inertia, dtype=float)
        return cls(
            mass=float(mass),
            inertia=0.5 * (inertia + inertia.T),
            com=np.asarray(com, dtype=float),
            feet=feet,
            gravity=np.asarray(gravity, dtype=float),
        )
