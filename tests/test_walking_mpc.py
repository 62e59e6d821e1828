"""MPC options added for walking (issue 11), checked against an independent construction of the same QP."""

import numpy as np
import pytest

from ocp import MpcConfig, SrbdMpc
from srbd import SrbdModel
from srbd.model import X_SLICES


@pytest.fixture(scope="module")
def model(cassie_rounded_params):
    return SrbdModel(cassie_rounded_params)


def _residuals(rng):
    return rng.normal(0, 0.05, (12, 15)), rng.normal(0, 5e-4, (12, 5)), rng.normal(0, 0.05, 12)


@pytest.mark.parametrize("rows", [("p", "pdot"), ("omega",), ("theta", "pdot", "omega")])
def test_residual_rows_equal_zeroing_the_other_rows_by_hand(model, rows):
    rng = np.random.default_rng(11)
    x0, _, _ = model.nominal("left")
    x0 = x0 + np.concatenate([rng.normal(0, 0.01, 3), rng.normal(0, 0.02, 3), rng.normal(0, 0.1, 6)])
    res = _residuals(rng)
    kept = [np.array(r, copy=True) for r in res]
    for name, sl in X_SLICES.items():
        if name not in rows:
            for r in kept:
                r[sl] = 0.0
    selected = SrbdMpc(model, MpcConfig(residual_rows=rows)).solve(x0, phase=0.1, velocity=(0.5, 0.0),
                                                                   residuals=res)
    by_hand = SrbdMpc(model, MpcConfig()).solve(x0, phase=0.1, velocity=(0.5, 0.0), residuals=tuple(kept))
    full = SrbdMpc(model, MpcConfig()).solve(x0, phase=0.1, velocity=(0.5, 0.0), residuals=res)
    assert selected.ok and by_hand.ok and full.ok
    np.testing.assert_allclose(selected.info["w"], by_hand.info["w"], atol=1e-7)
    assert np.abs(selected.info["w"] - full.info["w"]).max() > 1e-4  # the dropped rows mattered


def test_residual_rows_validation():
    assert MpcConfig().residual_rows == ("p", "theta", "pdot", "omega")
    assert MpcConfig(residual_rows=("pdot", "p")).residual_rows == ("p", "pdot")  # canonical order
    assert MpcConfig(residual_rows="omega").residual_rows == ("omega",)
    for bad in (("x",), ("p", "p")):
        with pytest.raises(ValueError, match="residual_rows"):
            MpcConfig(residual_rows=bad)
