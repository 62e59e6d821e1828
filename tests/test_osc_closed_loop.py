"""Closed-loop OSC on the PyBullet Cassie (sim.CassieSim): standing and stepping in place.

The oracle is the simulator: it integrates the real contact/loop physics, independent of the controller's
model; the tests check falling, height tracking, QP feasibility and torque limits on what it reports.
"""

import numpy as np
import pytest

from srbd.experiments import stand, step_in_place


def _check_common(m):
    assert not m["fell"], m.get("fall_reason")
    assert m["qp"]["infeasible"] == 0
    assert m["qp"]["torque_clipped"] == 0
    assert m["max_torque_ratio"] <= 1.0 + 1e-9


def test_stand_short_with_push(tmp_path):
    """1 s of standing with the 50 N, 0.1 s lateral push at 0.4 s (non-slow)."""
    m = stand.run(stand.Config.quick(), tmp_path, seed=0, progress=False)
    _check_common(m)
    assert m["duration_s"] == pytest.approx(1.0, abs=1e-3)
    assert m["height_error_max_m"] < 0.02
    assert m["push_survived"]
    # the push really moved the robot (the test would not notice a push that was never applied)
    assert m["lateral_excursion_m"] > 1e-3
    assert (tmp_path / "stand.png").exists()


@pytest.mark.slow
def test_stand_10s_with_push(tmp_path):
    m = stand.run(stand.Config(), tmp_path, seed=0, progress=False)
    _check_common(m)
    assert m["duration_s"] == pytest.approx(10.0, abs=1e-3)
    assert m["height_error_max_m"] < 0.02
    assert m["push_survived"]


@pytest.mark.slow
def test_step_in_place_10_steps(tmp_path):
    m = step_in_place.run(step_in_place.Config(), tmp_path, seed=0, progress=False)
    _check_common(m)
    assert m["steps"] >= 10
    assert np.isfinite(m["duration_s"])
