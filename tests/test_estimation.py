"""Tests of estimation.ResidualEstimator against independent oracles (numpy batch ridge / lstsq)."""

import subprocess
import sys

import numpy as np
import pytest

from estimation import (
    SPARSE_PATTERN,
    ResidualEstimator,
    ResidualEstimatorConfig,
    residual_label,
    sparsity_pattern,
)

NX, NR, NU, NZ = 12, 3, 5, 21


# ---------------------------------------------------------------- synthetic data and oracles
def nominal_model(rng):
    return rng.standard_normal((12, 15)), rng.standard_normal((12, 5)), rng.standard_normal(12)


def true_residual(rng, pattern=None, scale=0.5):
    W = scale * rng.standard_normal((12, NZ))
    if pattern is not None:
        W = np.where(pattern, W, 0.0)
    return W


def samples(rng, n, A, B, b, W_true, noise=0.0, scale=(1.0, 1.0, 1.0)):
    """n samples (x, r, u, xdot) of xdot = (A + A_hat)[x; r] + (B + B_hat) u + b + b_hat (+ noise)."""
    out = []
    for _ in range(n):
        x = scale[0] * rng.standard_normal(NX)
        r = scale[1] * rng.standard_normal(NR)
        u = scale[2] * rng.standard_normal(NU)
        z = np.concatenate([x, r, u, [1.0]])
        xdot = np.hstack([A, B, b[:, None]]) @ z + W_true @ z + noise * rng.standard_normal(NX)
        out.append((x, r, u, xdot))
    return out


def features_labels(data, A, B, b):
    """Z (n x 21), Y (n x 12) computed directly from the raw samples (independent of the estimator)."""
    Z = np.array([np.concatenate([x, r, u, [1.0]]) for x, r, u, _ in data])
    Y = np.array([xdot - A @ np.concatenate([x, r]) - B @ u - b for x, r, u, xdot in data])
    return Z, Y


def batch_ridge(Z, Y, ridge, weights=None, pattern=None):
    """W (12 x 21) minimising sum w ||y - W z||^2 + ridge ||W||^2 by lstsq on the stacked system
    [sqrt(w) Z; sqrt(ridge) I] (a QR/SVD route, not the normal equations), row by row on the pattern."""
    w = np.ones(len(Z)) if weights is None else np.asarray(weights)
    pattern = np.ones((12, NZ), bool) if pattern is None else pattern
    W = np.zeros((12, NZ))
    sw = np.sqrt(w)[:, None]
    for i in range(12):
        cols = np.flatnonzero(pattern[i])
        Zs = np.vstack([sw * Z[:, cols], np.sqrt(ridge) * np.eye(len(cols))])
        ys = np.concatenate([sw[:, 0] * Y[:, i], np.zeros(len(cols))])
        W[i, cols] = np.linalg.lstsq(Zs, ys, rcond=None)[0]
    return W


def coeffs(est):
    A_hat, B_hat, b_hat = est.estimate()
    return np.hstack([A_hat, B_hat, b_hat[:, None]])


def rel_err(W, W_ref):
    return np.linalg.norm(W - W_ref) / max(np.linalg.norm(W_ref), 1e-300)


# ---------------------------------------------------------------- configuration
@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"structure": "diagonal"}, ["'dense'", "'sparse'"]),
        ({"impact_handling": "ignore"}, ["'none'", "'downweight'", "'skip'"]),
        ({"window": 0}, ["window"]),
        ({"window": 2.5}, ["window"]),
        ({"ridge": -0.1}, ["ridge"]),
        ({"ridge": float("nan")}, ["ridge"]),
        ({"refactor_every": 0}, ["refactor_every"]),
        ({"impact_window": (1,)}, ["impact_window"]),
        ({"impact_window": (-1, 3)}, ["impact_window"]),
        ({"impact_weight": 1.5}, ["impact_weight"]),
    ],
)
def test_config_rejects_bad_values(kwargs, words):
    with pytest.raises(ValueError) as info:
        ResidualEstimator(**kwargs)
    for word in words:
        assert word in str(info.value)


def test_from_config_and_defaults():
    cfg = ResidualEstimatorConfig(structure="sparse", window=7)
    est = ResidualEstimator.from_config(cfg)
    assert est.config is cfg and est.window == 7 and len(est) == 0 and est.count == 0
    default = ResidualEstimator()
    assert (default.config.structure, default.config.window, default.config.ridge) == ("dense", 140, 0.2)


def test_sparse_pattern_is_design_section_3():
    """p rows on pdot; theta rows on omega; pdot rows on f and 1; omega rows on p, r, f, tau and 1."""
    expected = np.zeros((12, 21), bool)
    expected[0:3, 6:9] = True  # p <- pdot
    expected[3:6, 9:12] = True  # theta <- omega
    expected[6:9, 15:18] = expected[6:9, 20] = True  # pdot <- f, 1
    expected[9:12, 0:3] = expected[9:12, 12:15] = True  # omega <- p, r
    expected[9:12, 15:20] = expected[9:12, 20] = True  # omega <- f, tau, 1
    np.testing.assert_array_equal(SPARSE_PATTERN, expected)
    np.testing.assert_array_equal(sparsity_pattern("sparse"), expected)
    assert sparsity_pattern("dense").all()
    assert int(expected.sum()) == 9 + 9 + 12 + 3 * 12


# ---------------------------------------------------------------- accuracy
@pytest.mark.parametrize("structure", ["dense", "sparse"])
def test_recovers_known_residual_noise_free(structure):
    rng = np.random.default_rng(1)
    A, B, b = nominal_model(rng)
    pattern = sparsity_pattern(structure)
    W_true = true_residual(rng, pattern)
    est = ResidualEstimator(structure, window=200, ridge=1e-12)
    for s in samples(rng, 333, A, B, b, W_true):
        est.add(*s, A, B, b)
    np.testing.assert_allclose(coeffs(est), W_true, rtol=0, atol=1e-8)
    # predict() with the recovered residual reproduces the true dynamics
    x, r, u, xdot = samples(rng, 1, A, B, b, W_true)[0]
    np.testing.assert_allclose(est.predict(x, r, u, A, B, b), xdot, rtol=0, atol=1e-8)


@pytest.mark.parametrize("structure", ["dense", "sparse"])
@pytest.mark.parametrize("refactor_every", [None, 7])
@pytest.mark.parametrize("weighted", [False, True])
def test_ridge_equals_closed_form_on_window(structure, refactor_every, weighted):
    rng = np.random.default_rng(2)
    A, B, b = nominal_model(rng)
    W_true = true_residual(rng)
    window, ridge = 50, 0.2
    est = ResidualEstimator(structure, window=window, ridge=ridge, refactor_every=refactor_every)
    data = samples(rng, 173, A, B, b, W_true, noise=0.3)
    weights = rng.uniform(0.0, 2.0, len(data)) if weighted else np.ones(len(data))
    for s, w in zip(data, weights):
        est.add(*s, A, B, b, weight=float(w))
    assert est.count == len(est) == window and est.n_added == 173 and est.is_full
    Z, Y = features_labels(data[-window:], A, B, b)
    W_ref = batch_ridge(Z, Y, ridge, weights[-window:], sparsity_pattern(structure))
    assert rel_err(coeffs(est), W_ref) < 1e-10
    # and with the normal equations solved by numpy (a second, different oracle for the dense case)
    if structure == "dense":
        w = weights[-window:, None]
        theta = np.linalg.solve(Z.T @ (w * Z) + ridge * np.eye(NZ), Z.T @ (w * Y))
        assert rel_err(coeffs(est), theta.T) < 1e-10


def test_answers_before_window_is_full():
    rng = np.random.default_rng(3)
    A, B, b = nominal_model(rng)
    W_true = true_residual(rng)
    est = ResidualEstimator("dense", window=30, ridge=0.2)
    np.testing.assert_array_equal(coeffs(est), 0.0)  # no data: ridge gives the zero residual
    data = samples(rng, 10, A, B, b, W_true, noise=0.1)
    for k, s in enumerate(data, 1):
        est.add(*s, A, B, b)
        assert est.count == len(est) == k and not est.is_full
        Z, Y = features_labels(data[:k], A, B, b)
        assert rel_err(coeffs(est), batch_ridge(Z, Y, 0.2)) < 1e-10  # underdetermined: ridge keeps it posed


def test_window_smaller_than_samples_added():
    rng = np.random.default_rng(4)
    A, B, b = nominal_model(rng)
    est = ResidualEstimator("sparse", window=30, ridge=0.05)
    data = samples(rng, 100, A, B, b, true_residual(rng), noise=0.2)
    for s in data:
        est.add(*s, A, B, b)
    assert est.count == 30 and est.n_added == 100
    Z, Y = features_labels(data[-30:], A, B, b)
    assert rel_err(coeffs(est), batch_ridge(Z, Y, 0.05, pattern=SPARSE_PATTERN)) < 1e-10
    Zw, Yw, w = est.window_samples()
    np.testing.assert_allclose(Zw, Z, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Yw, Y, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(w, 1.0)


@pytest.mark.parametrize("refactor_every", [None, 500])
def test_no_drift_after_1e5_updates(refactor_every):
    """10^5 rank-1 add/remove updates at realistic magnitudes (forces ~ m g, occasional 10x impact spikes):
    the sliding result still equals batch ridge on the window to 1e-9 relative."""
    rng = np.random.default_rng(5)
    A, B, b = nominal_model(rng)
    window, ridge, n = 140, 0.2, 100_000
    est = ResidualEstimator("dense", window=window, ridge=ridge, refactor_every=refactor_every)
    # draw everything at once (fast), labels from a drifting residual plus noise
    X = rng.standard_normal((n, NX)) * np.r_[0.1, 0.1, 1.0, 0.1, 0.1, 0.1, 0.5, 0.5, 0.5, 1, 1, 1]
    R = rng.standard_normal((n, NR)) * 0.2
    U = rng.standard_normal((n, NU)) * np.r_[30, 30, 50, 5, 5] + np.r_[0, 0, 320, 0, 0]
    spikes = rng.random(n) < 0.01
    U[spikes] *= 10.0
    Ydot = rng.standard_normal((n, NX))
    checkpoints = {20_000, 50_001, n}
    for k in range(n):
        est.add(X[k], R[k], U[k], Ydot[k], A, B, b)
        if k + 1 in checkpoints:
            data = list(zip(X[k + 1 - window:k + 1], R[k + 1 - window:k + 1], U[k + 1 - window:k + 1],
                            Ydot[k + 1 - window:k + 1]))
            Z, Y = features_labels(data, A, B, b)
            assert rel_err(coeffs(est), batch_ridge(Z, Y, ridge)) < 1e-9, k + 1


def test_drift_trigger_after_huge_sample_leaves():
    """A sample 1e6 times larger than the rest leaves the window: the cancellation of its rank-1 removal
    is caught and the normal equations recomputed. Without the trigger the same oracle sees the error."""
    rng = np.random.default_rng(6)
    A, B, b = nominal_model(rng)
    W_true = true_residual(rng)
    data = samples(rng, 120, A, B, b, W_true, noise=0.1)
    x, r, u, xdot = data[40]
    data[40] = (1e6 * x, r, 1e6 * u, 1e6 * xdot)
    Z, Y = features_labels(data[-50:], A, B, b)
    W_ref = batch_ridge(Z, Y, 0.2)
    errors = {}
    for ratio in (1e6, 1e200):
        est = ResidualEstimator("dense", window=50, ridge=0.2, refactor_every=10**9, drift_ratio=ratio)
        for s in data:
            est.add(*s, A, B, b)
        errors[ratio] = rel_err(coeffs(est), W_ref)
    assert errors[1e6] < 1e-9
    assert errors[1e200] > 1e-6  # the oracle does detect drift when there is some


# ---------------------------------------------------------------- sparse
def test_sparse_structural_zeros_exact_and_blocks_match_oracle():
    rng = np.random.default_rng(7)
    A, B, b = nominal_model(rng)
    est = ResidualEstimator("sparse", window=60, ridge=0.2)
    data = samples(rng, 90, A, B, b, true_residual(rng), noise=0.5)  # dense truth: off-pattern signal too
    for s in data:
        est.add(*s, A, B, b)
    A_hat, B_hat, b_hat = est.estimate()
    W = np.hstack([A_hat, B_hat, b_hat[:, None]])
    assert np.all(W[~SPARSE_PATTERN] == 0.0)
    assert np.all(W[SPARSE_PATTERN] != 0.0)
    Z, Y = features_labels(data[-60:], A, B, b)
    assert rel_err(W, batch_ridge(Z, Y, 0.2, pattern=SPARSE_PATTERN)) < 1e-10


def test_sparse_equals_dense_on_nominal_pattern_data():
    """True residual with the nominal pattern, noise-free, ridge -> 0: both recover the truth, so the dense
    estimate is ~0 off the pattern and equals the sparse one on it. With noise the two differ (dense fits
    the noise with its extra parameters), which shows the comparison is not vacuous."""
    rng = np.random.default_rng(8)
    A, B, b = nominal_model(rng)
    W_true = true_residual(rng, SPARSE_PATTERN)
    dense = ResidualEstimator("dense", window=150, ridge=1e-12)
    sparse = ResidualEstimator("sparse", window=150, ridge=1e-12)
    for s in samples(rng, 150, A, B, b, W_true):
        dense.add(*s, A, B, b)
        sparse.add(*s, A, B, b)
    Wd, Ws = coeffs(dense), coeffs(sparse)
    np.testing.assert_allclose(Wd[~SPARSE_PATTERN], 0.0, atol=1e-8)
    np.testing.assert_allclose(Wd[SPARSE_PATTERN], Ws[SPARSE_PATTERN], rtol=0, atol=1e-8)
    np.testing.assert_allclose(Ws, W_true, rtol=0, atol=1e-8)

    noisy_d = ResidualEstimator("dense", window=150, ridge=0.2)
    noisy_s = ResidualEstimator("sparse", window=150, ridge=0.2)
    for s in samples(rng, 150, A, B, b, W_true, noise=0.5):
        noisy_d.add(*s, A, B, b)
        noisy_s.add(*s, A, B, b)
    assert np.abs(coeffs(noisy_d)[~SPARSE_PATTERN]).max() > 1e-3
    assert np.abs(coeffs(noisy_d) - coeffs(noisy_s))[SPARSE_PATTERN].max() > 1e-3


# ---------------------------------------------------------------- bad input
def _state(est):
    return {
        "V": est._V.copy(), "w": est._w.copy(), "s": est._s.copy(), "M": est._M.copy(), "F": est._F.copy(),
        "n": est._n, "count": est._count, "scale": est._scale, "impacts": est.impacts,
        "until": est._impact_until, "W": coeffs(est).copy(),
    }


def _assert_same_state(a, b):
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], np.ndarray):
            assert np.array_equal(a[key], b[key]), key  # bitwise: exactly unchanged
        else:
            assert a[key] == b[key], key


@pytest.mark.parametrize("structure", ["dense", "sparse"])
def test_bad_input_rejected_and_state_exactly_unchanged(structure):
    rng = np.random.default_rng(9)
    A, B, b = nominal_model(rng)
    est = ResidualEstimator(structure, window=20, ridge=0.2, impact_handling="skip")
    data = samples(rng, 25, A, B, b, true_residual(rng), noise=0.1)
    for s in data:
        est.add(*s, A, B, b)
    good = dict(zip(["x", "r", "u", "xdot"], data[0])) | {"A": A, "B": B, "b": b}
    before = _state(est)
    bad_cases = []
    for name, value in good.items():
        for bad in (np.nan, np.inf, -np.inf):
            v = np.array(value, dtype=float)
            v.flat[v.size // 2] = bad
            bad_cases.append({name: v})
        bad_cases.append({name: np.zeros(value.size + 1)})  # wrong size
        bad_cases.append({name: np.zeros((1,) + value.shape)})  # wrong shape (would broadcast)
        bad_cases.append({name: value.astype(complex)})
    for case in bad_cases:
        args = good | case
        with pytest.raises(ValueError):
            est.add(args["x"], args["r"], args["u"], args["xdot"], args["A"], args["B"], args["b"],
                    impact=True)
        _assert_same_state(before, _state(est))
    for weight in (-1.0, np.nan, np.inf, "1"):
        with pytest.raises(ValueError):
            est.add(*data[0], A, B, b, weight=weight)
        _assert_same_state(before, _state(est))
    with pytest.raises(ValueError):
        est.predict(good["x"], good["r"], np.full(5, np.nan), A, B, b)
    with pytest.raises(ValueError):
        est.predict(good["x"], good["r"], good["u"], A[:, :12], B, b)
    # and a good sample afterwards behaves as if the bad ones never happened
    ref = ResidualEstimator(structure, window=20, ridge=0.2)
    for s in data + data[:1]:
        ref.add(*s, A, B, b)
    est.add(*data[0], A, B, b)
    np.testing.assert_array_equal(coeffs(est), coeffs(ref))


def test_lists_accepted_and_label_helper():
    rng = np.random.default_rng(10)
    A, B, b = nominal_model(rng)
    x, r, u, xdot = samples(rng, 1, A, B, b, true_residual(rng))[0]
    est = ResidualEstimator(window=5)
    est.add(list(x), list(r), list(u), list(xdot), A.tolist(), B.tolist(), list(b))
    _, Y = features_labels([(x, r, u, xdot)], A, B, b)
    np.testing.assert_allclose(residual_label(x, r, u, xdot, A, B, b), Y[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(est.window_samples()[1][0], Y[0], rtol=0, atol=1e-12)


# ---------------------------------------------------------------- outputs, reset
def test_estimate_outputs_shapes_readonly_and_predict():
    rng = np.random.default_rng(11)
    A, B, b = nominal_model(rng)
    est = ResidualEstimator("dense", window=40)
    for s in samples(rng, 40, A, B, b, true_residual(rng), noise=0.1):
        est.add(*s, A, B, b)
    A_hat, B_hat, b_hat = est.estimate()
    assert A_hat.shape == (12, 15) and B_hat.shape == (12, 5) and b_hat.shape == (12,)
    with pytest.raises(ValueError):
        A_hat[0, 0] = 1.0  # read-only: the cached estimate cannot be corrupted by a caller
    x, r, u = rng.standard_normal(12), rng.standard_normal(3), rng.standard_normal(5)
    expected = (A + A_hat) @ np.concatenate([x, r]) + (B + B_hat) @ u + b + b_hat
    np.testing.assert_allclose(est.predict(x, r, u, A, B, b), expected, rtol=1e-12, atol=1e-12)
    Ac, Bc, bc = est.corrected_model(A, B, b)
    np.testing.assert_allclose(Ac @ np.concatenate([x, r]) + Bc @ u + bc, expected, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError):
        est.corrected_model(A.T, B, b)
    # estimate is cached until new data arrives, then a fresh array
    assert est.coefficients() is est.coefficients()
    first = coeffs(est).copy()
    est.add(x, r, u, expected + 1.0, A, B, b)
    assert not np.array_equal(coeffs(est), first)
    np.testing.assert_array_equal(first, np.hstack([A_hat, B_hat, b_hat[:, None]]))


def test_reset_forgets_everything():
    rng = np.random.default_rng(12)
    A, B, b = nominal_model(rng)
    data = samples(rng, 30, A, B, b, true_residual(rng), noise=0.1)
    est = ResidualEstimator("sparse", window=20)
    for s in data:
        est.add(*s, A, B, b)
    est.reset()
    assert est.count == 0 and est.n_added == 0
    np.testing.assert_array_equal(coeffs(est), 0.0)
    fresh = ResidualEstimator("sparse", window=20)
    for s in data[:25]:
        est.add(*s, A, B, b)
        fresh.add(*s, A, B, b)
    np.testing.assert_array_equal(coeffs(est), coeffs(fresh))


# ---------------------------------------------------------------- impacts
@pytest.mark.parametrize("handling, factor", [("none", 1.0), ("downweight", 0.1), ("skip", 0.0)])
@pytest.mark.parametrize("refactor_every", [None, 9])
def test_impact_handling_equals_reweighted_batch(handling, factor, refactor_every):
    """mark_impact() after sample k reweights samples k-before+1..k and the next `after` samples; the
    result equals batch weighted ridge with exactly those weights."""
    rng = np.random.default_rng(13)
    A, B, b = nominal_model(rng)
    before, after = 3, 5
    est = ResidualEstimator("dense", window=40, ridge=0.2, refactor_every=refactor_every,
                            impact_handling=handling, impact_window=(before, after), impact_weight=0.1)
    data = samples(rng, 100, A, B, b, true_residual(rng), noise=0.3)
    weights = np.ones(len(data))
    for impact_at in (50, 75, 97):  # the last one's "after" part is still running at the end
        weights[impact_at - before:impact_at + after] = factor
    for k, s in enumerate(data):
        est.add(*s, A, B, b, impact=k in (50, 97))
        if k + 1 == 75:
            est.mark_impact()
    assert est.impacts == (50, 75, 97)
    Z, Y = features_labels(data[-40:], A, B, b)
    assert rel_err(coeffs(est), batch_ridge(Z, Y, 0.2, weights[-40:])) < 1e-10
    np.testing.assert_allclose(est.window_samples()[2], weights[-40:])


def test_skip_only_impacts_gives_zero_residual():
    rng = np.random.default_rng(14)
    A, B, b = nominal_model(rng)
    est = ResidualEstimator("sparse", window=10, impact_handling="skip", impact_window=(0, 20))
    est.mark_impact()
    for s in samples(rng, 15, A, B, b, true_residual(rng)):
        est.add(*s, A, B, b)
    np.testing.assert_array_equal(coeffs(est), 0.0)


def test_estimation_imports_no_simulator_or_robot_library():
    code = ("import sys, estimation, estimation.benchmark, estimation.analysis; "
            "bad = [m for m in ('pybullet', 'pinocchio', 'casadi', 'srbd', 'sim') if m in sys.modules]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)


class _ReferenceEstimator:
    """Plain-list reimplementation of the documented semantics (window, weights, impact reweighting)."""

    def __init__(self, window, ridge, handling, impact_window, impact_weight, pattern):
        self.window, self.ridge, self.pattern = window, ridge, pattern
        self.factor = {"none": 1.0, "downweight": impact_weight, "skip": 0.0}[handling]
        self.before, self.after = impact_window
        self.Z, self.Y, self.w = [], [], []
        self.until = -1

    def add(self, z, y, weight):
        if len(self.w) < self.until:
            weight *= self.factor
        self.Z.append(z), self.Y.append(y), self.w.append(weight)

    def mark_impact(self):
        n = len(self.w)
        held = min(n, self.window)
        for k in range(max(n - min(self.before, held), self.until), n):
            self.w[k] *= self.factor
        self.until = max(self.until, n + self.after)

    def coefficients(self):
        if not self.w:
            return np.zeros((12, NZ))
        k = self.window
        return batch_ridge(np.array(self.Z[-k:]), np.array(self.Y[-k:]), self.ridge, self.w[-k:],
                           self.pattern)


@pytest.mark.parametrize("window", [1, 5, 40])
@pytest.mark.parametrize("structure", ["dense", "sparse"])
@pytest.mark.parametrize("refactor_every", [None, 3])
@pytest.mark.parametrize("handling", ["none", "downweight", "skip"])
def test_random_operation_sequences_match_reference(window, structure, refactor_every, handling):
    """Random weights and impacts, windows from 1 up: equal to a plain-list reimplementation + batch lstsq."""
    rng = np.random.default_rng(100 + window)
    A, B, b = nominal_model(rng)
    kwargs = dict(window=window, ridge=0.3, impact_handling=handling, impact_window=(3, 4),
                  impact_weight=0.25)
    est = ResidualEstimator(structure, refactor_every=refactor_every, **kwargs)
    ref = _ReferenceEstimator(window, 0.3, handling, (3, 4), 0.25, sparsity_pattern(structure))
    data = samples(rng, 150, A, B, b, true_residual(rng), noise=0.2)
    Z, Y = features_labels(data, A, B, b)
    for k, s in enumerate(data):
        if rng.random() < 0.05:
            est.mark_impact()
            ref.mark_impact()
        weight = float(rng.choice([0.0, 0.5, 1.0, 3.0]))
        est.add(*s, A, B, b, weight=weight)
        ref.add(Z[k], Y[k], weight)
        if k % 10 == 0 or k > 140:
            W_ref = ref.coefficients()
            assert np.linalg.norm(coeffs(est) - W_ref) <= 1e-10 * max(np.linalg.norm(W_ref), 1e-3), k


def test_pickle_and_deepcopy_preserve_state_and_views():
    import copy
    import pickle

    rng = np.random.default_rng(15)
    A, B, b = nominal_model(rng)
    data = samples(rng, 60, A, B, b, true_residual(rng), noise=0.1)
    est = ResidualEstimator("sparse", window=25, impact_handling="downweight")
    for s in data[:40]:
        est.add(*s, A, B, b)
    est.mark_impact()
    clones = [pickle.loads(pickle.dumps(est)), copy.deepcopy(est)]
    for clone in clones:
        np.testing.assert_array_equal(coeffs(clone), coeffs(est))
        assert clone.impacts == est.impacts and clone.count == est.count
    for s in data[40:]:  # and they evolve identically (in-place BLAS updates still hit the live arrays)
        for e in [est, *clones]:
            e.add(*s, A, B, b)
    for clone in clones:
        np.testing.assert_array_equal(coeffs(clone), coeffs(est))
    Z, Y = features_labels(data[-25:], A, B, b)
    assert rel_err(coeffs(clones[0]), batch_ridge(Z, Y, 0.2, est.window_samples()[2], SPARSE_PATTERN)) < 1e-10


def test_per_stance_estimator_routes_samples():
    from estimation import PerStanceEstimator

    rng = np.random.default_rng(16)
    models = {s: nominal_model(rng) for s in ("left", "right")}
    truths = {s: true_residual(rng) for s in ("left", "right")}
    per = PerStanceEstimator(structure="dense", window=30, ridge=1e-10, impact_handling="downweight")
    refs = {s: ResidualEstimator("dense", window=30, ridge=1e-10, impact_handling="downweight")
            for s in ("left", "right")}
    for step in range(6):  # alternate stances, 40 samples each, touchdown at each switch
        s = ("left", "right")[step % 2]
        A, B, b = models[s]
        for k, sample in enumerate(samples(rng, 40, A, B, b, truths[s])):
            per.add(s, *sample, A, B, b, impact=k == 0 and step > 0)
            if k == 0 and step > 0:
                for ref in refs.values():
                    ref.mark_impact()
            refs[s].add(*sample, A, B, b)
    for s in ("left", "right"):
        np.testing.assert_array_equal(np.hstack([*per.estimate(s)[:2], per.estimate(s)[2][:, None]]),
                                      coeffs(refs[s]))
        np.testing.assert_allclose(coeffs(per[s]), truths[s], atol=1e-6)  # each keeps its own mode's residual
    with pytest.raises(ValueError, match="'left', 'right'"):
        per.estimate("both")
    A, B, b = models["left"]
    before = _state(per["left"]), _state(per["right"])
    with pytest.raises(ValueError):
        per.add("left", np.full(12, np.nan), np.zeros(3), np.zeros(5), np.zeros(12), A, B, b, impact=True)
    _assert_same_state(before[0], _state(per["left"]))
    _assert_same_state(before[1], _state(per["right"]))
    with pytest.raises(ValueError):
        PerStanceEstimator(stances=("left", "left"))
