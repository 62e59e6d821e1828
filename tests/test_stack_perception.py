"""The stack's perception drops the robot's own legs from the depth points (flat ground stays flat)."""

import numpy as np
import pytest

from srbd.stack import PerceptionModule, StackConfig


@pytest.fixture(scope="module")
def sim():
    from sim import CassieSim

    s = CassieSim()
    yield s
    s.close()


@pytest.mark.parametrize("hip_pitch, knee", [(1.1, -1.0), (1.0, -0.5)])
def test_swing_leg_in_view_is_not_terrain(sim, hip_pitch, knee):
    cassie = sim.cassie
    q = cassie.standing_configuration()
    q[cassie.joint_q_index("left-pitch-op")] = hip_pitch  # left leg swung forward, into the camera's view
    q[cassie.joint_q_index("left-knee-op")] = knee
    sim.reset(cassie.close_loops(q))
    above_ground = {}
    for self_filter in (False, True):
        perception = PerceptionModule(StackConfig(perception=True, perception_self_filter=self_filter))
        assert perception.update(0.0, sim, stance_foot_height=0.0)
        hm = perception.planner.map.height_map
        # ground truth: the terrain is flat at z = 0, so any cell above 2 cm is the robot
        above_ground[self_filter] = int(np.sum(hm.heights[hm.known] > 0.02))
    assert above_ground[False] > 10  # the oracle can fail: without the filter the leg is in the map
    assert above_ground[True] == 0
