"""Extrinsic-calibration noise analysis (report section 4.3, Fig. 5).

For each noise variance ``s2``, draw ``samples`` i.i.d. zero-mean Gaussian perturbations with standard
deviation ``sqrt(s2)`` of either the three translation components (m) or the three roll-pitch-yaw angles
(rad) of the camera extrinsics, transform the same camera-frame points with the nominal and the perturbed
transform, and record ``|z_perturbed - z_nominal|`` of every point in the world frame given by
``body_pose`` (identity = the body frame, the report's setting).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from perception.transforms import EULER_SEQ, Extrinsics, as_transform

KINDS = ("translation", "rotation")


def calibration_noise_errors(points_cam: np.ndarray, extrinsics: Extrinsics, body_pose=None,
                             variances: Sequence[float] = (1e-4, 4e-4, 1e-3), kind: str = "translation",
                             samples: int = 200, rng: np.random.Generator | None = None) -> list[np.ndarray]:
    """Per variance, a (samples * N,) array of |z error| (m) of (N, 3) camera-frame points.

    ``kind`` is ``"translation"`` (variance in m^2) or ``"rotation"`` (variance in rad^2).
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    pts = np.asarray(points_cam, dtype=float).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0:
        raise ValueError("no finite camera-frame points")
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    variances = np.asarray(variances, dtype=float)
    if np.any(~np.isfinite(variances)) or np.any(variances < 0):
        raise ValueError(f"variances must be finite and >= 0, got {variances}")
    rng = rng if rng is not None else np.random.default_rng(0)
    T_wb = np.eye(4) if body_pose is None else as_transform(body_pose)
    a = T_wb[2, :3]  # world z row of the body rotation: z_world = a . p_body + const
    R0 = extrinsics.rotation.as_matrix()
    out = []
    for var in variances:
        noise = rng.normal(0.0, np.sqrt(var), size=(samples, 3))
        if kind == "translation":
            dz = np.broadcast_to((noise @ a)[:, None], (samples, len(pts)))
        else:
            R = Rotation.from_euler(EULER_SEQ, np.asarray(extrinsics.rpy) + noise).as_matrix()  # (S, 3, 3)
            dz = (a @ (R - R0)) @ pts.T  # (S, N)
        out.append(np.abs(dz).reshape(-1))
    return out


def summarize(errors: Sequence[np.ndarray]) -> dict[str, np.ndarray]:
    """Median, quartiles and mean (m) of each variance's error array."""
    q = np.array([np.percentile(e, [25, 50, 75]) for e in errors])
    return {"q25": q[:, 0], "median": q[:, 1], "q75": q[:, 2], "mean": np.array([e.mean() for e in errors])}
