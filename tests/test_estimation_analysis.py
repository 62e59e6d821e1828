"""Tests of estimation.analysis (Assumption 2 smoothness statistics) on synthetic estimate sequences."""

import json

import numpy as np
import pytest

from estimation import ResidualEstimator
from estimation.analysis import coefficient_norms, impact_mask, residual_smoothness, smoothness_jumps
from estimation.benchmark import estimator_benchmark


def _sequence(rng, T):
    return (rng.standard_normal((T, 12, 15)), rng.standard_normal((T, 12, 5)), rng.standard_normal((T, 12)),
            rng.standard_normal((T, 12)), rng.standard_normal((T, 3)))


def test_norms_match_loop():
    rng = np.random.default_rng(0)
    A, B, b, _, _ = _sequence(rng, 7)
    norms = coefficient_norms(A, B, b)
    for t in range(7):
        assert norms["A"][t] == pytest.approx(np.sqrt((A[t] ** 2).sum()), rel=1e-14)
        assert norms["B"][t] == pytest.approx(np.linalg.norm(B[t], "fro"), rel=1e-14)
        assert norms["b"][t] == pytest.approx(np.linalg.norm(b[t]), rel=1e-14)
    spectral = coefficient_norms(A, B, b, matrix_ord=2)
    assert spectral["B"][3] == pytest.approx(np.linalg.svd(B[3], compute_uv=False)[0], rel=1e-12)


def test_jumps_match_definition():
    rng = np.random.default_rng(1)
    A, B, b, x, r = _sequence(rng, 6)
    jumps = smoothness_jumps(A, B, b, x, r)
    for t in range(5):
        xr0, xr1 = np.concatenate([x[t], r[t]]), np.concatenate([x[t + 1], r[t + 1]])
        dA = np.linalg.norm(A[t + 1] @ xr1 - A[t] @ xr0 + b[t + 1] - b[t])
        dB = np.linalg.norm(B[t + 1] - B[t])
        assert jumps["A"][t] == pytest.approx(dA, rel=1e-12)
        assert jumps["B"][t] == pytest.approx(dB, rel=1e-12)


def test_constant_estimates():
    """Constant residual: delta_B = 0 and delta_A = ||A (xr_{t+1} - xr_t)|| exactly."""
    rng = np.random.default_rng(2)
    T = 5
    A0, B0, b0 = rng.standard_normal((12, 15)), rng.standard_normal((12, 5)), rng.standard_normal(12)
    x, r = rng.standard_normal((T, 12)), rng.standard_normal((T, 3))
    jumps = smoothness_jumps(np.repeat(A0[None], T, 0), np.repeat(B0[None], T, 0), np.repeat(b0[None], T, 0),
                             x, r)
    np.testing.assert_array_equal(jumps["B"], 0.0)
    xr = np.hstack([x, r])
    np.testing.assert_allclose(jumps["A"], np.linalg.norm(np.diff(xr, axis=0) @ A0.T, axis=1), rtol=1e-12)


def test_impact_mask_intervals():
    times = np.arange(10) / 10  # jumps [0, .1], [.1, .2], ..., [.8, .9]
    np.testing.assert_array_equal(np.flatnonzero(impact_mask(times, [0.35], 0.0)), [3])
    np.testing.assert_array_equal(np.flatnonzero(impact_mask(times, [0.3], 0.0)), [2, 3])
    np.testing.assert_array_equal(np.flatnonzero(impact_mask(times, [0.35, 0.82], 0.1)), [2, 3, 4, 7, 8])
    assert not impact_mask(times, [], 0.1).any()
    with pytest.raises(ValueError):
        impact_mask(times[::-1], [0.3], 0.0)
    with pytest.raises(ValueError):
        impact_mask(times, [0.3], -1.0)


def test_piecewise_constant_residual_jumps_only_at_impacts():
    """B_hat and b_hat switch at two impacts, A_hat = 0: the near-impact max equals the known switch size,
    mid-stride jumps are zero, so the ratio is undefined (None) and the bound is the switch size."""
    T, dt = 200, 0.0005
    times = np.arange(T) * dt
    impacts = [60 * dt, 150 * dt]
    rng = np.random.default_rng(3)
    B_levels = rng.standard_normal((3, 12, 5))
    b_levels = rng.standard_normal((3, 12))
    level = np.searchsorted(np.array([60, 150]), np.arange(T), side="right")
    A = np.zeros((T, 12, 15))
    out = residual_smoothness(A, B_levels[level], b_levels[level], rng.standard_normal((T, 12)),
                              rng.standard_normal((T, 3)), times, impacts, window=2.5 * dt)
    s = out["summary"]
    expected_B = max(np.linalg.norm(B_levels[1] - B_levels[0]), np.linalg.norm(B_levels[2] - B_levels[1]))
    expected_A = max(np.linalg.norm(b_levels[1] - b_levels[0]), np.linalg.norm(b_levels[2] - b_levels[1]))
    assert s["delta_B"]["near_impact"]["max"] == pytest.approx(expected_B, rel=1e-12)
    assert s["delta_A"]["near_impact"]["max"] == pytest.approx(expected_A, rel=1e-12)
    assert s["delta_B"]["mid_stride"]["max"] == 0.0 and s["delta_B"]["max_ratio_near_over_mid"] is None
    assert s["delta_B"]["bound"] == pytest.approx(expected_B, rel=1e-12)
    assert s["delta_B"]["near_impact"]["count"] == 2 * 6  # jumps overlapping +-2.5 dt of each impact
    assert s["impacts"] == 2
    json.dumps(s)  # JSON-able


def test_estimator_output_feeds_analysis():
    """Estimates from a ResidualEstimator on data whose true residual switches at an 'impact': the jump near
    the switch dominates the mid-stride jumps."""
    rng = np.random.default_rng(4)
    A, B, b = rng.standard_normal((12, 15)), rng.standard_normal((12, 5)), rng.standard_normal(12)
    W = [0.2 * rng.standard_normal((12, 21)), 0.2 * rng.standard_normal((12, 21))]
    est = ResidualEstimator("dense", window=30, ridge=0.2)
    T, switch = 160, 80
    hist = {k: [] for k in ("A", "B", "b", "x", "r")}
    for t in range(T):
        x, r, u = rng.standard_normal(12), rng.standard_normal(3), rng.standard_normal(5)
        z = np.concatenate([x, r, u, [1.0]])
        xdot = np.hstack([A, B, b[:, None]]) @ z + W[t >= switch] @ z + 0.01 * rng.standard_normal(12)
        est.add(x, r, u, xdot, A, B, b)
        Ah, Bh, bh = est.estimate()
        for k, v in zip(hist, (Ah, Bh, bh, x, r)):
            hist[k].append(v)
    start = 2 * est.window  # leave out the transient while the window fills
    times = np.arange(start, T) * 0.0005
    out = residual_smoothness(*(np.array(hist[k][start:]) for k in hist), times, [switch * 0.0005],
                              window=0.02)
    s = out["summary"]
    assert s["delta_B"]["near_impact"]["max"] > 3 * s["delta_B"]["mid_stride"]["max"]
    assert out["jumps"]["B"].shape == (T - start - 1,) and out["norms"]["B"].shape == (T - start,)


def test_analysis_rejects_bad_shapes():
    rng = np.random.default_rng(5)
    A, B, b, x, r = _sequence(rng, 4)
    with pytest.raises(ValueError):
        smoothness_jumps(A, B[:3], b, x, r)
    with pytest.raises(ValueError):
        smoothness_jumps(A[:, :, :12], B, b, x, r)
    with pytest.raises(ValueError):
        residual_smoothness(A, B, b, x, r, np.arange(5.0), [1.0])
    bad = b.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError):
        coefficient_norms(A, B, bad)


def test_benchmark_function_runs_and_estimates_agree():
    """Not a timing test: the benchmark's four methods return the same estimate and a well-formed dict."""
    result = estimator_benchmark(windows=(25,), structures=("dense", "sparse"), samples=20, rounds=2,
                                 baseline_samples=5)
    assert len(result["rows"]) == 2 * 4
    for s in result["summary"].values():
        assert s["max_rel_diff"] < 1e-9
    json.dumps(result)


def test_replay_matches_manual_loop_and_recovers_truth():
    from estimation.analysis import replay

    rng = np.random.default_rng(6)
    T = 120
    A, B, b = rng.standard_normal((12, 15)), rng.standard_normal((12, 5)), rng.standard_normal(12)
    W_true = 0.3 * rng.standard_normal((12, 21))
    x, r, u = rng.standard_normal((T, 12)), rng.standard_normal((T, 3)), rng.standard_normal((T, 5))
    Z = np.hstack([x, r, u, np.ones((T, 1))])
    xdot = Z @ (np.hstack([A, B, b[:, None]]) + W_true).T
    out = replay(x, r, u, xdot, A, B, b, impacts=[50], structure="dense", window=40, ridge=1e-12,
                 impact_handling="downweight", impact_weight=0.5)
    np.testing.assert_allclose(out["error_nominal"], np.linalg.norm(Z @ W_true.T, axis=1), rtol=1e-10)
    # noise-free, constant truth: once 21+ samples are in, both prior and posterior errors vanish
    assert np.nanmax(out["error_prior"][30:]) < 1e-7 and out["error_posterior"][30:].max() < 1e-7
    assert np.isnan(out["error_prior"][0])
    np.testing.assert_allclose(out["B_hat"][-1], W_true[:, 15:20], atol=1e-8)
    # same as driving the estimator by hand
    est = ResidualEstimator("dense", window=40, ridge=1e-12, impact_handling="downweight", impact_weight=0.5)
    for t in range(T):
        est.add(x[t], r[t], u[t], xdot[t], A, B, b, impact=t == 50)
        if t == 77:
            np.testing.assert_array_equal(est.estimate()[1], out["B_hat"][t])
    held = replay(x, r, u, xdot, A, B, b, every=10, window=40)
    np.testing.assert_array_equal(held["B_hat"][11], held["B_hat"][19])
    assert not np.array_equal(held["B_hat"][19], held["B_hat"][20])
    with pytest.raises(ValueError):
        replay(x, r[:-1], u, xdot, A, B, b)


def test_prediction_error_summary_splits_near_and_mid():
    from estimation.analysis import prediction_error_summary

    times = np.arange(100) / 100
    err = np.ones(100)
    err[48:53] = 10.0  # the impact at t = 0.5 +- 0.025
    err[0] = np.nan
    out = prediction_error_summary({"nominal": err, "zero": np.zeros(100)}, times, [0.5], window=0.025)
    assert out["nominal"]["near_impact"] == {"count": 5, "max": 10.0, "median": 10.0, "p95": 10.0}
    assert out["nominal"]["mid_stride"]["max"] == 1.0 and out["nominal"]["mid_stride"]["count"] == 94
    assert out["nominal"]["all"]["count"] == 99 and out["zero"]["all"]["max"] == 0.0
    json.dumps(out)
    with pytest.raises(ValueError):
        prediction_error_summary({"bad": err[:5]}, times, [0.5])


def test_impact_handling_reduces_post_impact_error_on_spiky_data():
    """Synthetic log: constant true residual, xdot corrupted by large noise for 10 ticks after each impact.
    Skipping / down-weighting those samples keeps the residual model accurate in the ticks that follow."""
    from estimation.analysis import replay

    rng = np.random.default_rng(7)
    T, window = 900, 140
    A, B, b = rng.standard_normal((12, 15)), rng.standard_normal((12, 5)), rng.standard_normal(12)
    W_true = 0.3 * rng.standard_normal((12, 21))
    x, r, u = rng.standard_normal((T, 12)), rng.standard_normal((T, 3)), rng.standard_normal((T, 5))
    Z = np.hstack([x, r, u, np.ones((T, 1))])
    xdot = Z @ (np.hstack([A, B, b[:, None]]) + W_true).T + 0.01 * rng.standard_normal((T, 12))
    impacts = np.arange(200, T, 200)
    for i in impacts:
        xdot[i:i + 10] += 20.0 * rng.standard_normal((10, 12))
    clean = np.ones(T, bool)
    for i in impacts:
        clean[i:i + 10] = False  # judge the model on the clean ticks only
    kw = dict(structure="dense", window=window, ridge=0.2, impact_window=(0, 12))
    med = {}
    for handling in ("none", "downweight", "skip"):
        out = replay(x, r, u, xdot, A, B, b, impacts=impacts, impact_handling=handling, impact_weight=0.01,
                     **kw)
        med[handling] = np.median(out["error_prior"][window:][clean[window:]])
    assert med["skip"] < 0.2 * med["none"]
    assert med["downweight"] < 0.5 * med["none"]
