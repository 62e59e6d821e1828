"""Terrain walking options of the stack (issue 11): the MPC's CoM height reference ramped across a terrain
step, and the footprint foothold check of the perception module.

Oracles: the smoothstep ramp evaluated by hand at the plan's knot times; a step edge whose footholds are
worked out by hand on the query grid.
"""

import numpy as np
import pytest

from ocp import MpcConfig, SrbdMpc
from srbd import SrbdModel, SrbdParams
from srbd.cassie import load_cassie


@pytest.fixture(scope="module")
def model():
    return SrbdModel(SrbdParams.from_cassie(load_cassie()))


def _xdes_z(mpc, model, phase, previous_ground):
    x0 = np.zeros(12)
    x0[:3] = model.params.com
    foot = model.params.feet[0].copy()
    ground = lambda x, y: 0.05  # noqa: E731  the next footholds are 5 cm up
    mpc.solve(x0, phase=phase, stance="left", stance_foot=foot, velocity=(0.5, 0.0), ground_height=ground,
              previous_ground=previous_ground)
    return mpc.qp.params["xdes"][:, 2].copy(), mpc.gait.plan(phase, "left"), float(foot[2])


@pytest.mark.parametrize("ramp", [0.0, 0.2])
def test_height_ramp_reference(model, ramp):
    mpc = SrbdMpc(model, MpcConfig(height_ramp=ramp, n_modes=3))
    phase, prev = 0.05, float(model.params.feet[0, 2]) - 0.05  # lifted off 5 cm below the stance foot
    z, plan, r0z = _xdes_z(mpc, model, phase, prev)
    height = float(model.params.com[2] - model.params.feet[:, 2].mean())
    grounds = np.array([r0z, 0.05, 0.05])
    previous = np.array([prev, r0z, 0.05])
    m = plan.interval_mode
    if ramp == 0:
        expected = grounds[m] + height
    else:
        s = np.clip((plan.knot_times - plan.mode_start[m]) / ramp, 0, 1)
        expected = previous[m] + (grounds[m] - previous[m]) * (3 * s ** 2 - 2 * s ** 3) + height
    np.testing.assert_allclose(z, expected, atol=1e-12)
    if ramp > 0:  # continuous across the mode boundary: no 5 cm jump in the reference
        assert np.max(np.abs(np.diff(z))) < 0.05 * 0.9


class _StepMap:
    """Ground 0.1 m for x < 1, 0 beyond; cells within 2.5 cm of the edge not steppable."""

    def is_steppable(self, xy):
        return np.abs(np.asarray(xy, float).reshape(-1, 2)[:, 0] - 1.0) > 0.025

    def height(self, xy, default=np.nan):
        return np.where(np.asarray(xy, float).reshape(-1, 2)[:, 0] < 1.0, 0.1, 0.0)


def test_footprint_query_keeps_the_heel_off_a_step_edge():
    from srbd.stack import PerceptionModule, StackConfig

    perc = PerceptionModule(StackConfig(perception=False))
    perc.planner = _StepMap()
    # centre 4 cm past the edge: the heel (12 cm back) is on the upper step. Nearest valid centre on the 2 cm
    # grid: heel beyond 1.025 -> x >= 1.16 (12 cm forward); backward the toe must stay < 0.975 -> x <= 0.84
    fh = perc.footprint_query(np.array([1.04, 0.1]), 0.0, 0.12)
    np.testing.assert_allclose(fh, [1.16, 0.1, 0.0], atol=1e-9)
    # far from the edge: unchanged, with the map's height
    np.testing.assert_allclose(perc.footprint_query(np.array([1.5, 0.0]), 0.0, 0.12), [1.5, 0.0, 0.0])
    np.testing.assert_allclose(perc.footprint_query(np.array([0.5, 0.0]), 0.0, 0.12), [0.5, 0.0, 0.1])
    # heading along y: the edge (along y) is crossed only by the foot's width (±3 cm), the centre moves in x
    fh = perc.footprint_query(np.array([1.04, 0.1]), np.pi / 2, 0.12)
    np.testing.assert_allclose(fh, [1.06, 0.1, 0.0], atol=1e-9)


def test_height_ramp_validation():
    with pytest.raises(ValueError, match="height_ramp"):
        MpcConfig(height_ramp=-0.1)


@pytest.mark.parametrize("dz", [-0.05, 0.05])
def test_swing_step_profile_derivatives_and_edge_clearance(dz):
    """Velocity and acceleration are the time derivatives of the position (central differences); the foot
    is at the higher of the two levels (plus clearance) while it crosses the middle third of the stride."""
    from ocp.osc import swing_trajectory

    p0, p1 = np.array([0.0, 0.0, 0.05]), np.array([0.3, 0.0, 0.05 + dz])
    ts = np.linspace(0.002, 0.348, 400)
    h = 1e-6
    for t in ts:
        pos, vel, acc = swing_trajectory(p0, p1, 0.0, 0.35, t, 0.08, step_profile=True)
        pp, vp, _ = swing_trajectory(p0, p1, 0.0, 0.35, t + h, 0.08, step_profile=True)
        pm, vm, _ = swing_trajectory(p0, p1, 0.0, 0.35, t - h, 0.08, step_profile=True)
        np.testing.assert_allclose(vel, (pp - pm) / (2 * h), atol=1e-5)
        np.testing.assert_allclose(acc, (vp - vm) / (2 * h), atol=2e-3)
        if 0.1 <= pos[0] <= 0.2:
            assert pos[2] > max(p0[2], p1[2]) + 0.03, (t, pos)
    # ends: at the lift-off and touchdown points with zero velocity
    for t, p in ((0.0, p0), (0.35 - 1e-9, p1)):
        pos, vel, _ = swing_trajectory(p0, p1, 0.0, 0.35, t, 0.08, step_profile=True)
        np.testing.assert_allclose(pos, p, atol=1e-6)
        np.testing.assert_allclose(vel, 0.0, atol=1e-4)


@pytest.mark.slow
@pytest.mark.parametrize("terrain,terrain_seed,min_steppable", [("steps", 0, 1.0), ("potholes", 4, 0.95)])
def test_walk_terrain_with_perception(tmp_path, terrain, terrain_seed, min_steppable):
    """Issue 11 on terrain, the `walk` experiment with perception and the terrain options (20 s at 0.5 m/s):
    no fall, at least 20 steps, the speed within 0.1 m/s of the command, and the footholds on cells the map
    called steppable when the foot landed and level under the whole foot by the terrain's ground truth.
    Potholes (seed 4: 57 steps, every foothold steppable when measured): all of terrain seeds 0-9 walked
    20 s when measured, but small changes (lateral_error_limit 0.15 instead of 0.1) made 3 of 4 seeds fall;
    the margin is thin."""
    from srbd.experiments import walk

    cfg = walk.Config(terrain=terrain, terrain_seed=terrain_seed, duration=20.0, gif=False,
                      terrain_adapt=True)
    m = walk.run(cfg, tmp_path, seed=0, progress=False)
    assert not m["fell"], m["fall_reason"]
    assert m["steps"] >= 20
    assert abs(m["speed_error"]) < 0.1
    assert m["footholds_steppable_fraction"] >= min_steppable
    assert m["footholds_on_flat_fraction"] >= min_steppable
    # every foothold counted once by the ground truth under it, none beside the walkway
    assert sum(m["footholds_ground"].values()) == len(m["touchdown_log"])
    assert m["footholds_ground"]["off_walkway"] == 0 and not m["left_walkway"]
