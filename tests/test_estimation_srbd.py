"""The estimator with the real SRBD model (srbd, issue 3): pattern agreement and local residual learning."""

import numpy as np
import pytest

from estimation import SPARSE_PATTERN, ResidualEstimator

srbd = pytest.importorskip("srbd")


@pytest.fixture(scope="module")
def model():
    params = srbd.SrbdParams(
        mass=32.94,
        inertia=[[1.10, 0.01, 0.05], [0.01, 0.95, -0.02], [0.05, -0.02, 0.36]],
        com=[0.02, 0.0, 0.83],
        feet=[[0.0, 0.135, 0.0], [0.01, -0.135, 0.0]],
    )
    return srbd.SrbdModel(params)


def test_sparse_pattern_is_the_models_structural_pattern(model):
    np.testing.assert_array_equal(SPARSE_PATTERN, model.feature_mask)
    for stance in ("left", "right"):
        A, B, b = model.linearize(stance)
        W = np.hstack([A, B, b[:, None]])
        assert not np.any(W[~SPARSE_PATTERN]), stance  # numeric non-zeros lie inside the structural pattern


@pytest.mark.parametrize("structure", ["dense", "sparse"])
def test_learns_local_residual_of_nonlinear_srbd(model, structure):
    """Away from the linearization point (CoM 8 cm off, foot moved, force 30 % off nominal) the nominal affine
    model is wrong; the sliding estimate, used one step ahead, predicts the nonlinear xdot far better."""
    rng = np.random.default_rng(0)
    A, B, b = model.linearize("left")
    x0, r0, u0 = model.nominal("left")
    x_op, r_op, u_op = x0.copy(), r0 + np.array([0.05, -0.03, 0.0]), u0 * 1.3
    x_op[0:3] += [0.08, -0.05, -0.04]
    est = ResidualEstimator(structure, window=140, ridge=1e-6)
    err_nom, err_res = [], []
    for k in range(400):
        drift = k / 400.0  # slowly moving operating point, small excitation around it
        x = x_op + drift * np.r_[0.02 * np.ones(3), np.zeros(9)] + 1e-3 * rng.standard_normal(12)
        r = r_op + 1e-3 * rng.standard_normal(3)
        u = u_op + np.r_[3.0 * rng.standard_normal(3), 0.5 * rng.standard_normal(2)]
        xdot = model(x, r, u)
        if k >= 200:
            nominal = A @ np.concatenate([x, r]) + B @ u + b
            err_nom.append(np.linalg.norm(xdot - nominal))
            err_res.append(np.linalg.norm(xdot - est.predict(x, r, u, A, B, b)))
        est.add(x, r, u, xdot, A, B, b)
    assert np.median(err_res) < 0.02 * np.median(err_nom)
