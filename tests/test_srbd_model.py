"""SRBD parameters, nonlinear dynamics and linearization (issue 3) against independent oracles."""

import json

import numpy as np
import pinocchio as pin
import pytest

from srbd import SrbdModel, SrbdParams
from srbd.model import E_HAT, SLICE_F, SLICE_OMEGA, SLICE_P, SLICE_PDOT, SLICE_R, SLICE_TAU, SLICE_THETA

G = 9.81


def cassie_like(**changes) -> SrbdParams:
    """Cassie-like numbers (m 32.94 kg, CoM 0.83 m high), with a non-diagonal inertia and off-centre feet."""
    kwargs = dict(
        mass=32.94,
        inertia=[[1.10, 0.01, 0.05], [0.01, 0.95, -0.02], [0.05, -0.02, 0.36]],
        com=[0.02, 0.0, 0.83],
        feet=[[0.0, 0.135, 0.0], [0.01, -0.135, 0.0]],
    )
    kwargs.update(changes)
    return SrbdParams(**kwargs)


@pytest.fixture(scope="module")
def params():
    return cassie_like()


@pytest.fixture(scope="module")
def model(params):
    return SrbdModel(params)


def central_differences(fun, w0, eps=1e-6):
    cols = []
    for i in range(len(w0)):
        dw = np.zeros_like(w0)
        dw[i] = eps
        cols.append((fun(w0 + dw) - fun(w0 - dw)) / (2 * eps))
    return np.array(cols).T


@pytest.mark.parametrize("variant", ["report", "full"])
@pytest.mark.parametrize("stance", ["left", "right"])
def test_linearization_matches_finite_differences(params, stance, variant):
    model = SrbdModel(params, variant=variant)
    a, b_mat, b = model.linearize(stance)
    assert a.shape == (12, 15) and b_mat.shape == (12, 5) and b.shape == (12,)
    x0, r0, u0 = model.nominal(stance)
    w0 = np.concatenate([x0, r0, u0])

    def f(w):
        return model(w[:12], w[12:15], w[15:])

    jac = central_differences(f, w0)
    np.testing.assert_allclose(a, jac[:, :15], atol=1e-5, rtol=1e-6)
    np.testing.assert_allclose(b_mat, jac[:, 15:], atol=1e-7, rtol=1e-6)
    # the affine model reproduces the nonlinear one exactly at the linearization point
    np.testing.assert_allclose(model.affine(stance, x0, r0, u0), f(w0), atol=1e-12)


@pytest.mark.parametrize("stance", ["left", "right"])
def test_blocks_match_report_closed_form(model, params, stance):
    s = 0 if stance == "left" else 1
    a, b_mat, b = model.linearize(stance)
    inv = np.linalg.inv(params.inertia)
    fstar, rstar, pstar = params.force[s], params.feet[s], params.com
    expected_a = np.zeros((12, 15))
    expected_a[SLICE_P, SLICE_PDOT] = np.eye(3)
    expected_a[SLICE_THETA, SLICE_OMEGA] = np.eye(3)
    expected_a[SLICE_OMEGA, SLICE_P] = inv @ pin.skew(fstar)
    expected_a[SLICE_OMEGA, SLICE_R] = -inv @ pin.skew(fstar)
    expected_b = np.zeros((12, 5))
    expected_b[SLICE_PDOT, SLICE_F] = np.eye(3) / params.mass
    expected_b[SLICE_OMEGA, SLICE_F] = inv @ pin.skew(rstar - pstar)
    expected_b[SLICE_OMEGA, SLICE_TAU] = inv @ E_HAT
    expected_c = np.zeros(12)
    expected_c[SLICE_PDOT] = -np.array([0.0, 0.0, G])
    expected_c[SLICE_OMEGA] = -inv @ np.cross(rstar - pstar, fstar)  # zero: f* passes through the CoM
    np.testing.assert_allclose(a, expected_a, atol=1e-10)
    np.testing.assert_allclose(b_mat, expected_b, atol=1e-12)
    np.testing.assert_allclose(b, expected_c, atol=1e-10)
    np.testing.assert_allclose(b[SLICE_OMEGA], 0.0, atol=1e-10)


def test_nominal_force_supports_weight_through_com(params):
    for s in range(2):
        f = params.force[s]
        assert f[2] == pytest.approx(params.mass * G)
        np.testing.assert_allclose(np.cross(params.com - params.feet[s], f), 0.0, atol=1e-9)


def test_explicit_off_com_force_gives_nonzero_omega_offset():
    force = [[5.0, 0.0, 32.94 * G], [0.0, 0.0, 32.94 * G]]
    params = cassie_like(force=force)
    model = SrbdModel(params)
    _, _, b = model.linearize("left")
    inv = np.linalg.inv(params.inertia)
    expected = -inv @ np.cross(params.feet[0] - params.com, np.array(force[0]))
    np.testing.assert_allclose(b[SLICE_OMEGA], expected, atol=1e-10)


@pytest.mark.parametrize("variant", ["report", "full"])
def test_at_rest_with_weight_through_com(params, variant):
    model = SrbdModel(params, variant=variant)
    x = np.zeros(12)
    x[SLICE_P] = [0.3, -0.2, 0.8]
    r = x[SLICE_P] - np.array([0.0, 0.0, 0.8])  # foot straight below the CoM
    u = np.zeros(5)
    u[SLICE_F] = params.mass * params.gravity
    np.testing.assert_allclose(model(x, r, u), 0.0, atol=1e-12)


def test_off_com_force_angular_acceleration(params, model):
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.normal(size=3), rng.normal(size=3) * 0.1, rng.normal(size=6)])
    r = rng.normal(size=3)
    u = rng.normal(size=5) * 50
    xdot = model(x, r, u)
    moment = np.cross(r - x[SLICE_P], u[SLICE_F]) + np.array([0.0, u[3], u[4]])
    np.testing.assert_allclose(params.inertia @ xdot[SLICE_OMEGA], moment, atol=1e-10)
    np.testing.assert_allclose(xdot[SLICE_PDOT], u[SLICE_F] / params.mass - params.gravity, atol=1e-12)
    np.testing.assert_allclose(xdot[SLICE_P], x[SLICE_PDOT])
    np.testing.assert_allclose(xdot[SLICE_THETA], x[SLICE_OMEGA])


def test_full_variant_euler_rates_and_inertia(params):
    """Full variant: θ̇ from pinocchio's rpy Jacobian, ω̇ from the rotated inertia with the gyroscopic term."""
    model = SrbdModel(params, variant="full")
    rng = np.random.default_rng(4)
    x = np.concatenate([[0.0, 0.0, 0.8], [0.2, -0.3, 0.7], rng.normal(size=3), rng.normal(size=3)])
    r = np.array([0.05, 0.1, 0.0])
    u = np.concatenate([[3.0, -4.0, 320.0], [1.5, -0.5]])
    xdot = model(x, r, u)
    e = pin.rpy.computeRpyJacobian(x[SLICE_THETA], pin.ReferenceFrame.WORLD)
    np.testing.assert_allclose(e @ xdot[SLICE_THETA], x[SLICE_OMEGA], atol=1e-12)
    rot = pin.rpy.rpyToMatrix(x[SLICE_THETA])
    inertia_w = rot @ params.inertia @ rot.T
    omega = x[SLICE_OMEGA]
    moment = np.cross(r - x[SLICE_P], u[SLICE_F]) + E_HAT @ u[SLICE_TAU]
    np.testing.assert_allclose(inertia_w @ xdot[SLICE_OMEGA] + np.cross(omega, inertia_w @ omega), moment,
                               atol=1e-10)


def test_dynamics_function_named_io(model):
    f = model.dynamics
    assert f.name() == "srbd"
    assert f.name_in() == ["x", "r", "u"] and f.name_out() == ["xdot"]
    assert (model.nx, model.nr, model.nu) == (12, 3, 5)
    assert len(model.state_labels) == 12 and len(model.input_labels) == 5
    assert model.x_slices["omega"] == SLICE_OMEGA and model.u_slices["tau"] == SLICE_TAU


def test_linearize_cached_readonly_and_rejects_bad_stance(model):
    a1, _, _ = model.linearize("left")
    a2, _, _ = model.linearize("left")
    assert a1 is a2
    with pytest.raises(ValueError):
        a1[0, 0] = 1.0
    with pytest.raises(ValueError, match="stance"):
        model.linearize("both")


def test_feature_mask_is_report_sparse_structure(model):
    mask = model.feature_mask
    expected = np.zeros((12, 21), dtype=bool)
    expected[0:3, 6:9] = True  # p rows on pdot
    expected[3:6, 9:12] = True  # theta rows on omega
    expected[6:9, 15:18] = True  # pdot rows on f
    expected[6:9, 20] = True  # and 1
    expected[9:12, 0:3] = True  # omega rows on p, r, f, tau, 1
    expected[9:12, 12:21] = True
    np.testing.assert_array_equal(mask, expected)
    # the numerical linearization never leaves the structural pattern
    for stance in ("left", "right"):
        a, b_mat, b = model.linearize(stance)
        full = np.hstack([a, b_mat, b[:, None]])
        assert not np.any(full[~mask])


def test_trapezoidal_defect_exact_for_linear_motion(model):
    h = 0.07
    x0 = np.arange(12.0)
    xdot = np.linspace(-1, 1, 12)
    x1 = x0 + h * xdot
    defect = np.asarray(model.trapezoidal(x0, x1, xdot, xdot, h)).ravel()
    np.testing.assert_allclose(defect, 0.0, atol=1e-14)
    assert model.trapezoidal.name_in() == ["x0", "x1", "xdot0", "xdot1", "h"]


def test_params_round_trip(params):
    data = json.loads(json.dumps(params.to_dict()))
    again = SrbdParams.from_dict(data)
    assert again == params
    assert again.weight == pytest.approx(32.94 * G)
    with pytest.raises(ValueError, match="unknown"):
        SrbdParams.from_dict({**data, "colour": 1})


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"mass": -1.0}, "mass"),
        ({"mass": 0.0}, "mass"),
        ({"mass": float("nan")}, "mass"),
        ({"inertia": [[1.0, 0.2, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}, "symmetric"),
        ({"inertia": np.diag([1.0, -0.1, 1.0])}, "positive definite"),
        ({"inertia": np.eye(2)}, "shape"),
        ({"com": [0.0, 0.83]}, "shape"),
        ({"feet": [[0.0, 0.1, 0.0]]}, "shape"),
        ({"force": np.zeros(3)}, "shape"),
        ({"gravity": [0.0, 0.0, 0.0]}, "gravity"),
        ({"com": [0.0, 0.0, -0.5]}, "above"),
        ({"com": [0.0, np.inf, 0.8]}, "finite"),
    ],
)
def test_bad_params_raise(changes, message):
    with pytest.raises(ValueError, match=message):
        cassie_like(**changes)


def test_params_arrays_are_read_only(params):
    with pytest.raises(ValueError):
        params.com[0] = 1.0
    with pytest.raises(AttributeError):
        params.mass = 1.0


def test_model_rejects_bad_arguments(params):
    with pytest.raises(ValueError, match="variant"):
        SrbdModel(params, variant="quadratic")
    with pytest.raises(ValueError, match="SrbdParams"):
        SrbdModel({"mass": 1.0})


@pytest.fixture(scope="module")
def cassie():
    from srbd.cassie import load_cassie

    return load_cassie()


def test_from_cassie(cassie):
    """Mass 32.94 kg; r* = toe/heel midpoints; inertia from pinocchio's composite rigid body algorithm."""
    params = SrbdParams.from_cassie(cassie, height=0.95, foot_spread=0.27)
    assert params.mass == pytest.approx(32.94, abs=0.01)
    q = cassie.standing_configuration(height=0.95, foot_spread=0.27)
    model, data = cassie.model, cassie.model.createData()
    pin.ccrba(model, data, q, np.zeros(model.nv))
    np.testing.assert_allclose(params.inertia, data.Ig.inertia, atol=1e-10)
    np.testing.assert_allclose(params.com, pin.centerOfMass(model, data, q), atol=1e-12)
    points = cassie.contact_positions(q)
    for s, side in enumerate(("left", "right")):
        np.testing.assert_allclose(params.feet[s], 0.5 * (points[f"{side}_toe"] + points[f"{side}_heel"]),
                                   atol=1e-12)
    # standing on flat ground z = 0 with the feet 0.27 m apart, the CoM ~0.83 m high between them
    np.testing.assert_allclose(params.feet[:, 2], 0.0, atol=1e-5)
    assert params.feet[0, 1] - params.feet[1, 1] == pytest.approx(0.27, abs=1e-5)
    assert 0.78 < params.com[2] < 0.88
    np.testing.assert_allclose(params.force[:, 2], params.mass * G)
    model_srbd = SrbdModel(params)
    x0, r0, u0 = model_srbd.nominal("right")
    np.testing.assert_allclose(model_srbd.dynamics(x0, r0, u0).full().ravel()[SLICE_OMEGA], 0.0, atol=1e-9)
    lower = SrbdParams.from_cassie(cassie, height=0.85, foot_spread=0.27)
    assert lower.com[2] < params.com[2] - 0.05


def test_linearize_at_any_point(params):
    model = SrbdModel(params, variant="full")
    rng = np.random.default_rng(8)
    x = np.concatenate([[0.1, 0.0, 0.8], rng.normal(0, 0.2, 3), rng.normal(size=6)])
    r, u = np.array([0.1, 0.12, 0.0]), np.array([10.0, -20.0, 330.0, 2.0, -1.0])
    a, b_mat, b = model.linearize_at(x, r, u)
    w0 = np.concatenate([x, r, u])
    jac = central_differences(lambda w: model(w[:12], w[12:15], w[15:]), w0)
    np.testing.assert_allclose(np.hstack([a, b_mat]), jac, atol=1e-5, rtol=1e-6)
    np.testing.assert_allclose(a @ np.concatenate([x, r]) + b_mat @ u + b, model(x, r, u), atol=1e-10)
    for mat_a, mat_b in zip(model.linearize("left"), model.linearize_at(*model.nominal("left"))):
        np.testing.assert_array_equal(mat_a, mat_b)


def test_feature_mask_matches_the_sparse_estimator(model):
    """The estimator's hand-written sparse structure (DESIGN §3) equals the CasADi-derived one, so the MPC's
    "sparse" residual pattern loses nothing with the sparse estimator."""
    residual = pytest.importorskip("estimation.residual")
    np.testing.assert_array_equal(residual.sparsity_pattern("sparse"), model.feature_mask)
