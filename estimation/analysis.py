"""Smoothness of residual estimates over time (report §3 Assumption 2, Figures 4 and 7). Pure numpy.

Given the estimates ``A_hat_t`` (T x 12 x 15), ``B_hat_t`` (T x 12 x 5), ``b_hat_t`` (T x 12) and the samples
``x_t`` (T x 12), ``r_t`` (T x 3) at which they were used, Assumption 2 asks for bounds::

    ||B_hat_{t+1} - B_hat_t|| < delta_B,
    ||A_hat_{t+1} [x; r]_{t+1} - A_hat_t [x; r]_t + b_hat_{t+1} - b_hat_t|| < delta_A.

:func:`smoothness_jumps` gives the one-tick series, :func:`impact_mask` marks the ticks near an impact, and
:func:`residual_smoothness` reports the smallest delta_A, delta_B that hold near impacts and mid-stride.
Matrix norms are Frobenius by default (``matrix_ord``), vector norms Euclidean.
"""

from __future__ import annotations

import numpy as np


def _stack(name: str, value, tail: tuple[int, ...], T: int | None = None) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 1 + len(tail) or arr.shape[1:] != tail or (T is not None and arr.shape[0] != T):
        want = ("T" if T is None else str(T),) + tuple(map(str, tail))
        raise ValueError(f"{name} must have shape ({', '.join(want)}), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains non-finite values")
    return arr


def _estimates(A_hats, B_hats, b_hats):
    A = _stack("A_hats", A_hats, (12, 15))
    T = A.shape[0]
    return A, _stack("B_hats", B_hats, (12, 5), T), _stack("b_hats", b_hats, (12,), T)


def coefficient_norms(A_hats, B_hats, b_hats, matrix_ord="fro") -> dict[str, np.ndarray]:
    """Per-tick ``||A_hat_t||``, ``||B_hat_t||`` (matrix norm ``matrix_ord``) and ``||b_hat_t||`` (T,)."""
    A, B, b = _estimates(A_hats, B_hats, b_hats)
    return {
        "A": np.linalg.norm(A, ord=matrix_ord, axis=(1, 2)),
        "B": np.linalg.norm(B, ord=matrix_ord, axis=(1, 2)),
        "b": np.linalg.norm(b, axis=1),
    }


def smoothness_jumps(A_hats, B_hats, b_hats, x, r, matrix_ord="fro") -> dict[str, np.ndarray]:
    """One-tick jumps (T-1,): ``delta_A[t] = ||A_{t+1} xr_{t+1} - A_t xr_t + b_{t+1} - b_t||`` and
    ``delta_B[t] = ||B_{t+1} - B_t||``, with ``xr_t = [x_t; r_t]``."""
    A, B, b = _estimates(A_hats, B_hats, b_hats)
    T = A.shape[0]
    if T < 2:
        raise ValueError(f"need at least 2 estimates for jumps, got {T}")
    xr = np.hstack([_stack("x", x, (12,), T), _stack("r", r, (3,), T)])
    affine = np.einsum("tij,tj->ti", A, xr) + b  # A_t xr_t + b_t
    return {
        "A": np.linalg.norm(np.diff(affine, axis=0), axis=1),
        "B": np.linalg.norm(np.diff(B, axis=0), ord=matrix_ord, axis=(1, 2)),
    }


def impact_mask(times, impact_times, window: float) -> np.ndarray:
    """Boolean (T-1,): the jump from ``times[t]`` to ``times[t+1]`` overlaps ``[t_i - window, t_i + window]``
    of some impact time ``t_i`` (seconds). ``times`` must be increasing; ``window >= 0``."""
    t = np.asarray(times, dtype=float)
    if t.ndim != 1 or t.size < 2 or not np.isfinite(t).all() or np.any(np.diff(t) <= 0):
        raise ValueError("times must be a finite, strictly increasing 1-D array of length >= 2")
    if not (np.isfinite(window) and window >= 0):
        raise ValueError(f"window must be a finite number >= 0, got {window!r}")
    imp = np.asarray(impact_times, dtype=float).reshape(-1)
    if not np.isfinite(imp).all():
        raise ValueError("impact_times must be finite")
    lo, hi = t[:-1], t[1:]
    if imp.size == 0:
        return np.zeros(t.size - 1, dtype=bool)
    return np.any((lo[:, None] <= imp[None, :] + window) & (hi[:, None] >= imp[None, :] - window), axis=1)


def _stats(values: np.ndarray) -> dict:
    if values.size == 0:
        return {"count": 0, "max": None, "median": None, "p95": None}
    return {"count": int(values.size), "max": float(values.max()), "median": float(np.median(values)),
            "p95": float(np.percentile(values, 95))}


def residual_smoothness(A_hats, B_hats, b_hats, x, r, times, impact_times, window: float = 0.01,
                        matrix_ord="fro") -> dict:
    """Assumption 2 near impacts vs mid-stride.

    Returns ``{"norms": {...} (T,), "jumps": {...} (T-1,), "near_impact": mask (T-1,), "summary": {...}}``;
    ``summary`` is JSON-able: for delta_A and delta_B, statistics (count, max, median, p95) of the jumps
    within ``window`` seconds of an impact and of the others (mid-stride), the overall bound (max), and
    ``max_ratio_near_over_mid`` (None when undefined). The smallest delta that satisfies Assumption 2 over a
    region is that region's max.
    """
    norms = coefficient_norms(A_hats, B_hats, b_hats, matrix_ord)
    jumps = smoothness_jumps(A_hats, B_hats, b_hats, x, r, matrix_ord)
    near = impact_mask(times, impact_times, window)
    if near.size != jumps["A"].size:
        raise ValueError(f"times has {near.size + 1} entries, estimates {jumps['A'].size + 1}")
    summary = {"window_s": float(window), "impacts": int(np.asarray(impact_times).size)}
    for key, name in (("A", "delta_A"), ("B", "delta_B")):
        near_s, mid_s = _stats(jumps[key][near]), _stats(jumps[key][~near])
        ratio = None
        if near_s["max"] is not None and mid_s["max"] is not None and mid_s["max"] > 0:
            ratio = near_s["max"] / mid_s["max"]
        summary[name] = {"near_impact": near_s, "mid_stride": mid_s, "bound": float(jumps[key].max()),
                         "max_ratio_near_over_mid": ratio}
    for key in ("A", "B", "b"):
        summary[f"norm_{key}"] = _stats(norms[key])
    return {"norms": norms, "jumps": jumps, "near_impact": near, "summary": summary}


def _per_tick(name: str, value, tail: tuple[int, ...], T: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape == tail:
        return np.broadcast_to(arr, (T,) + tail)
    return _stack(name, arr, tail, T)


def replay(x, r, u, xdot, A, B, b, impacts=(), every: int = 1, **estimator_kwargs) -> dict:
    """Run a :class:`~estimation.ResidualEstimator` over a log and record what a controller would see.

    x (T x 12), r (T x 3), u (T x 5), xdot (T x 12); A, B, b per tick (T x 12 x 15, ...) or one model for all
    ticks. ``impacts``: sample indices before whose ``add`` ``mark_impact()`` is called (touchdown detected).
    ``estimator_kwargs`` go to ``ResidualEstimator`` (structure, window, ridge, impact_handling, ...).

    Returns arrays over ticks: ``A_hat`` (T x 12 x 15), ``B_hat``, ``b_hat`` (estimate after sample t),
    ``error_nominal`` = ||xdot - (A[x;r] + Bu + b)||, ``error_prior`` (the residual model estimated from the
    samples before t, i.e. a genuine prediction; NaN at t = 0) and ``error_posterior`` (including sample t).
    Estimates are refreshed every ``every`` ticks (as an MPC running slower than the log would); in between
    the last one is held.
    """
    from estimation.residual import ResidualEstimator

    X = _stack("x", x, (12,))
    T = X.shape[0]
    R, U, Xd = _stack("r", r, (3,), T), _stack("u", u, (5,), T), _stack("xdot", xdot, (12,), T)
    As, Bs, bs = (_per_tick("A", A, (12, 15), T), _per_tick("B", B, (12, 5), T), _per_tick("b", b, (12,), T))
    if not (isinstance(every, int) and every >= 1):
        raise ValueError(f"every must be a positive integer, got {every!r}")
    impact_set = {int(i) for i in np.asarray(impacts, dtype=int).reshape(-1)}
    est = ResidualEstimator(**estimator_kwargs)
    A_hat, B_hat, b_hat = np.zeros((T, 12, 15)), np.zeros((T, 12, 5)), np.zeros((T, 12))
    err_nom, err_prior, err_post = np.empty(T), np.full(T, np.nan), np.empty(T)
    W = np.zeros((12, 21))
    for t in range(T):
        z = np.concatenate([X[t], R[t], U[t], [1.0]])
        label = Xd[t] - (As[t] @ z[:15] + Bs[t] @ z[15:20] + bs[t])
        err_nom[t] = np.linalg.norm(label)
        if t > 0:
            err_prior[t] = np.linalg.norm(label - W @ z)
        est.add(X[t], R[t], U[t], Xd[t], As[t], Bs[t], bs[t], impact=t in impact_set)
        if t % every == 0:
            W = est.coefficients()
        A_hat[t], B_hat[t], b_hat[t] = W[:, :15], W[:, 15:20], W[:, 20]
        err_post[t] = np.linalg.norm(label - W @ z)
    return {"A_hat": A_hat, "B_hat": B_hat, "b_hat": b_hat, "error_nominal": err_nom,
            "error_prior": err_prior, "error_posterior": err_post, "config": est.config}


def prediction_error_summary(errors: dict, times, impact_times, window: float = 0.01) -> dict:
    """Figure 3 / 6 numbers: for each named error series (T,) (e.g. ``{"nominal": ..., "dense": ...,
    "sparse": ...}`` from :func:`replay`), statistics (count, max, median, p95) near impacts (samples within
    ``window`` s of one) and mid-stride; NaNs (e.g. the first prior error) are left out. JSON-able."""
    t = np.asarray(times, dtype=float)
    if t.ndim != 1 or t.size < 1 or not np.isfinite(t).all():
        raise ValueError("times must be a finite 1-D array")
    imp = np.asarray(impact_times, dtype=float).reshape(-1)
    if not (np.isfinite(window) and window >= 0):
        raise ValueError(f"window must be a finite number >= 0, got {window!r}")
    near = (np.abs(t[:, None] - imp[None, :]) <= window).any(axis=1) if imp.size else np.zeros(t.size, bool)
    out = {"window_s": float(window), "impacts": int(imp.size)}
    for name, series in errors.items():
        e = np.asarray(series, dtype=float)
        if e.shape != t.shape:
            raise ValueError(f"errors[{name!r}] must have shape {t.shape}, got {e.shape}")
        ok = ~np.isnan(e)
        out[name] = {"near_impact": _stats(e[ok & near]), "mid_stride": _stats(e[ok & ~near]),
                     "all": _stats(e[ok])}
    return out
