"""The stack's perception drops the robot's own legs from the depth points (flat ground stays flat)."""

import numpy as np
import pytest

from srbd.stack import PerceptionModule, StackConfig


def _near_foot_lines(Y, y: float, half: float, width: float):
    """(ny, nx) bool: the cells within ``width`` (m) of either foot line of a path at ``y`` whose feet are
    ``half`` (m) either side of it (brute force over the cell centres ``Y``)."""
    return (np.abs(Y - (y + half)) <= width) | (np.abs(Y - (y - half)) <= width)


def _publish_hole(planner, hole_y: float):
    """Publish on ``planner`` a map of flat ground (z = 0) round (0.5, 0) with one 25 cm square hole, 5 cm
    deep, centred at (0.6, ``hole_y``); returns the published map, its cell centres X, Y and the hole's
    cells."""
    pmap = planner.assume_flat((0.5, 0.0), 0.0, radius=2.0)
    hm = pmap.height_map
    X, Y = hm.centers()
    hole = (np.abs(X - 0.6) < 0.125) & (np.abs(Y - hole_y) < 0.125)
    return planner._publish(np.where(hole, -0.05, 0.0), hm.counts, hm.origin, pmap.reach), X, Y, hole


def _recording_replan(feasible_from: int = 1):
    """A stand-in for the stack's one-solve ``replan``: it records each pinned foothold (3,) in the list it
    returns with it, and the ``feasible_from``-th pin and every later one are feasible."""
    from types import SimpleNamespace

    pinned = []

    def replan(footholds=None, regions=None):
        pinned.append(np.array(footholds)[0])
        return SimpleNamespace(ok=len(pinned) >= feasible_from)

    return replan, pinned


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


def test_safe_region_with_side_filter():
    """The stack's safe box for a foothold in a pothole: every centre in it safe (whole foot on level
    steppable cells, ``perception.regions``), and with ``side`` all on the swing foot's side of the stance
    foot by the minimum width (the nearest safe cell alone was often across the stance foot)."""
    from perception.regions import safe_centre_mask

    perception = PerceptionModule(StackConfig(perception=True))
    planner = perception.planner
    pmap, X, Y, hole = _publish_hole(planner, 0.0)
    hm = pmap.height_map
    mask = safe_centre_mask(pmap, 0.12, 0.03, 0.0)
    want = np.array([0.6, -0.05])  # a right foot in the middle of the hole's floor (too small for the foot)
    stance_left = np.array([0.45, 0.13])
    plain = perception.safe_region(want, 0.0, 0.12, 0.1)
    sided = perception.safe_region(want, 0.0, 0.12, 0.1, side=(stance_left, -1.0, 0.15))
    for r in (plain, sided):
        assert r is not None and r.moved
        gx = np.arange(r.lo[0], r.hi[0] + 1e-9, hm.cell_size)
        gy = np.arange(r.lo[1], r.hi[1] + 1e-9, hm.cell_size)
        iy, ix, inside = hm.cell_index(np.stack(np.meshgrid(gx, gy), -1).reshape(-1, 2))
        assert inside.all() and mask[iy, ix].all()
    assert sided.hi[1] <= stance_left[1] - 0.15 + 1e-9
    assert sided.distance >= plain.distance


def test_lane_half_width_sets_the_foot_lines_the_lane_choice_clears():
    """``lane_half_width``: a 25 cm hole centred 3 cm off the path blocks, with the standing pose's foot
    lines (± 0.135 m) and 6 cm of clearance, every lane within ± 0.3 m; with the feet where they land
    when walking (± 0.074 m) and 3 cm, the -0.3 m lane is clear, by brute force over the map's cells, and
    chosen."""
    from srbd.stack import ControllerStack

    offsets = (0.0, 0.15, -0.15, 0.3, -0.3)
    chosen = {}
    for half, clearance in ((0.0, 0.06), (0.074, 0.03)):
        stack = ControllerStack(StackConfig(perception=True, lane_offsets=offsets, lane_half_width=half,
                                            lane_clearance=clearance))
        stack.home = np.array([0.0, 0.0])
        planner = stack.perception.planner
        pmap, X, Y, hole = _publish_hole(planner, 0.03)
        hm = pmap.height_map
        blocked = hm.known & ~pmap.steppable & (X >= -0.1) & (X <= stack.config.lane_lookahead)
        lines = half if half > 0 else 0.5 * abs(stack.params.feet[0, 1] - stack.params.feet[1, 1])
        assert stack.lane_half_width == pytest.approx(lines)

        def free(off, lines=lines, clearance=clearance, blocked=blocked, Y=Y):
            return not blocked[_near_foot_lines(Y, off, lines, clearance)].any()

        chosen[half] = (stack.choose_lane(stack.config.start_time, np.array([0.0, 0.0])),
                        [o for o in offsets if free(o)])
    assert chosen[0.0][1] == []  # the standing pose's lines: no clear lane
    assert chosen[0.074] == (-0.3, [-0.3])
    with pytest.raises(ValueError, match="lane_half_width"):
        StackConfig(lane_half_width=-0.1)


def _lane_case(hole_y: float, **config):
    """A lane-choosing stack at the origin (``StackConfig(perception=True, **config)``) with
    :func:`_publish_hole`'s map published; returns the stack, the map, its cell centres X, Y, the
    not-steppable cells and the cells within the look-ahead."""
    from srbd.stack import ControllerStack

    stack = ControllerStack(StackConfig(perception=True, **config))
    stack.home = np.array([0.0, 0.0])
    pmap, X, Y, _ = _publish_hole(stack.perception.planner, hole_y)
    blocked = pmap.height_map.known & ~pmap.steppable
    ahead = (X >= -0.1) & (X <= stack.config.lane_lookahead)
    return stack, pmap, X, Y, blocked, ahead


def test_lane_line_tiebreak_leaves_a_lane_whose_foot_line_runs_into_the_hole():
    """``lane_line_tiebreak``: two lanes blocked by the clearance band at about the same distance (a tie);
    the first one's foot line itself meets the not-steppable cells soon, the other's stays clear (both
    checked by brute force over the cells the lines cross); without the field the tie keeps the first,
    with it the other wins. When the tie's pick is clear, nothing changes."""
    offsets = (0.0, -0.05)
    picks = {}
    for tiebreak in (False, True):
        for hole_y in (0.3, 0.4):
            stack, pmap, X, Y, blocked, ahead = _lane_case(hole_y, lane_offsets=offsets,
                                                           lane_line_tiebreak=tiebreak)
            look = stack.config.lane_lookahead
            half = stack.lane_half_width

            def clear_to(off, width, blocked=blocked, ahead=ahead, X=X, Y=Y, half=half, look=look):
                cells = ahead & blocked & _near_foot_lines(Y, off, half, width)
                return min(X[cells].min(), look) if cells.any() else look

            band = [clear_to(o, stack.config.lane_clearance) for o in offsets]
            line = [clear_to(o, 0.5 * pmap.height_map.cell_size) for o in offsets]
            if hole_y == 0.3:
                assert max(band) < look and abs(band[0] - band[1]) < 0.05  # both blocked: a tie
                assert line[1] > line[0] + stack.config.lane_switch_margin
            else:
                assert band[0] == look
            picks[tiebreak, hole_y] = stack.choose_lane(stack.config.start_time, np.array([0.0, 0.0]))
    assert picks == {(False, 0.3): 0.0, (True, 0.3): -0.05, (False, 0.4): 0.0, (True, 0.4): 0.0}
    with pytest.raises(ValueError, match="lane_line_tiebreak"):
        StackConfig(lane_line_tiebreak=True)


def test_lane_depth_tiebreak_takes_the_lane_whose_foot_lines_run_least_deep_into_the_hole():
    """``lane_depth_tiebreak``: ``lane_depths`` is, for every lane, the largest distance from a not-steppable
    cell its foot lines cross (within half a cell) to the nearest steppable-or-unknown cell, checked by brute
    force over the map's cells; two lanes blocked by the clearance band at about the same distance (a tie),
    the first one's foot line through the hole, the other's beside it: without the field the tie keeps the
    first, with it the shallower one wins. When the tie's pick is clear, nothing changes."""
    offsets = (0.0, -0.1)
    picks = {}
    for tiebreak in (False, True):
        for hole_y in (0.25, 0.45):
            stack, pmap, X, Y, blocked, ahead = _lane_case(hole_y, lane_offsets=offsets,
                                                           lane_depth_tiebreak=tiebreak)
            hm = pmap.height_map
            look = stack.config.lane_lookahead
            half = stack.lane_half_width
            free_xy = np.stack([X[~blocked], Y[~blocked]], -1)

            def depth(off, blocked=blocked, ahead=ahead, free_xy=free_xy, X=X, Y=Y, hm=hm, half=half):
                cells = ahead & blocked & _near_foot_lines(Y, off, half, 0.5 * hm.cell_size)
                pts = np.stack([X[cells], Y[cells]], -1)
                return max((np.linalg.norm(free_xy - p, axis=1).min() for p in pts), default=0.0)

            def clear_to(off, blocked=blocked, ahead=ahead, X=X, Y=Y, look=look, stack=stack, half=half):
                cells = ahead & blocked & _near_foot_lines(Y, off, half, stack.config.lane_clearance)
                return min(X[cells].min(), look) if cells.any() else look

            got = stack.lane_depths(stack.config.start_time, np.array([0.0, 0.0]), pmap, offsets)
            want = [depth(o) for o in offsets]
            assert got == pytest.approx(want, abs=1e-6)
            band = [clear_to(o) for o in offsets]
            if hole_y == 0.25:
                assert max(band) < look and abs(band[0] - band[1]) < 0.05  # both blocked: a tie
                assert want[1] < want[0] - stack.config.lane_depth_margin and want[0] > 0.05
            else:
                assert band[0] == look and want[0] == 0.0
            picks[tiebreak, hole_y] = stack.choose_lane(stack.config.start_time, np.array([0.0, 0.0]))
    assert picks == {(False, 0.25): 0.0, (True, 0.25): -0.1, (False, 0.45): 0.0, (True, 0.45): 0.0}
    with pytest.raises(ValueError, match="lane_depth_tiebreak"):
        StackConfig(lane_depth_tiebreak=True)
    with pytest.raises(ValueError, match="lane_depth_margin"):
        StackConfig(lane_offsets=offsets, lane_depth_tiebreak=True, lane_depth_margin=-0.01)


def test_lane_keep_current_keeps_a_clear_lane_instead_of_going_back_towards_0():
    """``lane_keep_current``: on the lane 0.3 with every lane clear (a hole far off the lanes' lines, at
    y = -0.9 m), the defaults go back to 0 and the field keeps 0.3; with a hole on 0.3's foot lines
    (checked by brute force over the cells), both leave it for the same lane."""
    offsets = (0.0, 0.15, -0.15, 0.3, -0.3)
    picks = {}
    for keep in (False, True):
        for hole_y in (-0.9, 0.3):
            stack, pmap, X, Y, blocked, ahead = _lane_case(hole_y, lane_offsets=offsets,
                                                           lane_keep_current=keep)
            stack.lane_target = stack.lane_offset = 0.3
            half = stack.lane_half_width
            on_lines = ahead & blocked & _near_foot_lines(Y, 0.3, half, stack.config.lane_clearance)
            assert on_lines.any() == (hole_y == 0.3)
            picks[keep, hole_y] = stack.choose_lane(stack.config.start_time, np.array([0.0, 0.0]))
    assert picks[False, -0.9] == 0.0 and picks[True, -0.9] == 0.3
    assert picks[False, 0.3] == picks[True, 0.3] != 0.3
    with pytest.raises(ValueError, match="lane_keep_current needs lane_offsets"):
        StackConfig(lane_keep_current=True)


@pytest.mark.parametrize("obstacles", ["not_steppable", "hazard"])
def test_lane_choice_clears_both_foot_lines(obstacles):
    """``lane_offsets``: with a hole on the left foot's line ahead, the path moves to the offset nearest to 0
    whose two foot lines (± half the step width ± the clearance) are free of obstacles ahead (not-steppable
    cells, or the terrain's hazard cells) — checked by brute force over the map's cells — and moves there
    at ``lane_rate``."""
    from srbd.stack import ControllerStack

    offsets = (0.0, 0.15, -0.15, 0.3, -0.3)
    stack = ControllerStack(StackConfig(perception=True, lane_offsets=offsets, lane_rate=0.2,
                                        lane_obstacles=obstacles))
    stack.home = np.array([0.0, 0.0])
    planner = stack.perception.planner
    pmap, X, Y, hole = _publish_hole(planner, 0.12)
    hm = pmap.height_map
    t0 = stack.config.start_time
    d = stack.choose_lane(t0, np.array([0.0, 0.0]))
    half = 0.5 * abs(stack.params.feet[0, 1] - stack.params.feet[1, 1])
    # the hazard: the hole's rim (tested in test_perception), not the map's eroded edge
    blocked = planner.hazard() if obstacles == "hazard" else hm.known & ~pmap.steppable
    ahead = (X >= -0.1) & (X <= stack.config.lane_lookahead)

    def free(off):
        return not blocked[ahead & _near_foot_lines(Y, off, half, 0.06)].any()

    assert not free(0.0) and free(d)
    assert all(not free(o) for o in offsets if abs(o) < abs(d))
    # a lane whose foot line runs off the map is not seen, so not clear: with only 0 (blocked ahead) and
    # 0.45 m (no hazard in its bands, but the outer one reaching 0.45 + half + 0.06 m, past the map's edge)
    # the blocked lane stays
    far = ControllerStack(StackConfig(perception=True, lane_offsets=(0.0, 0.45), lane_obstacles="hazard"))
    far.home = np.array([0.0, 0.0])
    far.perception.planner._map = pmap
    assert not planner.hazard()[ahead & _near_foot_lines(Y, 0.45, half, 0.06)].any()
    assert Y.max() < 0.45 + half + 0.06
    assert far.choose_lane(t0, np.array([0.0, 0.0])) == 0.0
    # ... whatever width is checked: its bare foot lines (0.45 + half < Y.max) are on the map
    assert 0.45 + half < Y.max()
    assert far.lane_clearances(t0, np.array([0.0, 0.0]), pmap, clearance=0.0)[1][-1] == 0.0
    # the reference path moves towards the lane at lane_rate
    y0 = stack.reference_xy(t0)[1]
    y1 = stack.reference_xy(t0 + 0.5)[1]
    assert y0 == pytest.approx(0.0) and y1 == pytest.approx(np.sign(d) * min(0.1, abs(d)))
    with pytest.raises(ValueError, match="lane_obstacles"):
        StackConfig(lane_obstacles="holes")
    with pytest.raises(ValueError, match="lane_rate"):
        StackConfig(lane_rate=0.0)
    # lateral_error_limit: the MPC's reference y within the limit of the measured CoM y, x untouched
    carrot = ControllerStack(StackConfig(perception=True, lane_offsets=offsets, lateral_error_limit=0.05))
    carrot.home = np.array([0.0, 0.0])
    x = np.zeros(12)
    x[1] = 0.4
    ref = carrot._mpc_reference(t0 + 1.0, x)
    assert ref[1] == pytest.approx(0.35) and ref[0] == pytest.approx(carrot.reference_xy(t0 + 1.0)[0])
    with pytest.raises(ValueError, match="lateral_error_limit"):
        StackConfig(lateral_error_limit=0.0)
    # lateral_return_speed: a sideways velocity reference (path y - CoM y) / 1 s, clipped
    back = ControllerStack(StackConfig(perception=True, lateral_return_speed=0.1))
    back.home = np.array([0.0, 0.0])
    assert back._return_velocity(t0 + 1.0, x) == pytest.approx(-0.1)  # 0.4 m off: the cap
    x[1] = -0.03
    assert back._return_velocity(t0 + 1.0, x) == pytest.approx(0.03)
    assert carrot._return_velocity(t0 + 1.0, x) == 0.0  # off by default
    with pytest.raises(ValueError, match="lateral_return_speed"):
        StackConfig(lateral_return_speed=-0.1)
    # lateral_return_deadband: only the error beyond it returns; within it, nothing
    far_off = ControllerStack(StackConfig(perception=True, lateral_return_speed=0.2,
                                          lateral_return_deadband=0.3))
    far_off.home = np.array([0.0, 0.0])
    for y, expected in ((-0.03, 0.0), (0.29, 0.0), (0.4, -0.1), (-0.45, 0.15), (2.4, -0.2)):
        x[1] = y
        assert far_off._return_velocity(t0 + 1.0, x) == pytest.approx(expected), y
    with pytest.raises(ValueError, match="lateral_return_deadband"):
        StackConfig(lateral_return_deadband=-0.1)


def test_lane_sweep_checks_the_foot_lines_of_the_change_itself():
    """``lane_sweep``: a lane's clearance is where the foot lines of the reference path's own change towards
    it, traced by querying ``reference_xy`` as the controller does (0.5 m/s forward, 0.2 m/s sideways),
    first meet a not-steppable cell (to within a cell); a far lane whose own lines are clear of a hole that
    a change started too late crosses is then no clearer than staying, so the path stays."""
    from srbd.stack import ControllerStack

    offsets = (0.0, 0.15, 0.3)

    def stack(sweep, com_x):
        s = ControllerStack(StackConfig(speed=0.5, perception=True, lane_offsets=offsets, lane_rate=0.2,
                                        lane_sweep=sweep))
        s.home = np.array([com_x, 0.0])
        return s

    for com_x in (0.0, 0.2):
        com = np.array([com_x, 0.0])
        plain, swept = stack(False, com_x), stack(True, com_x)
        pmap, X, Y, hole = _publish_hole(swept.perception.planner, -0.2)  # on the right foot's line
        plain.perception.planner._map = pmap
        t0 = swept.config.start_time
        blocked = pmap.height_map.known & ~pmap.steppable
        half, clearance = swept.lane_half_width, swept.config.lane_clearance
        cands, clear = swept.lane_clearances(t0, com, pmap)
        _, clear_plain = plain.lane_clearances(t0, com, pmap)
        for d, c, c_plain in zip(cands, clear, clear_plain):
            trace = stack(False, com_x)
            trace.reference_xy(t0)
            trace.lane_target = d
            hit = None
            for k in range(0, 201):  # every 10 ms, 5 mm of the walk
                x, y = trace.reference_xy(t0 + 0.01 * k)
                near = blocked & (np.abs(X - x) <= 0.01) & _near_foot_lines(Y, y, half, clearance)
                if near.any():
                    hit = x - com_x
                    break
            want = min(hit, swept.config.lane_lookahead) if hit is not None else swept.config.lane_lookahead
            assert abs(c - want) <= 0.02  # a cell
            assert c <= c_plain + 1e-9
        # the far lane's own lines are clear; the change towards it clears the hole when it starts 0.6 m
        # before the hole's centre, not 0.4 m before
        assert clear_plain[cands.index(0.3)] == plain.config.lane_lookahead
        in_time = com_x == 0.0
        assert (clear[cands.index(0.3)] == swept.config.lane_lookahead) == in_time
        assert plain.choose_lane(t0, com) == 0.3
        assert swept.choose_lane(t0, com) == (0.3 if in_time else 0.0)
    with pytest.raises(ValueError, match="lane_sweep needs lane_offsets"):
        StackConfig(lane_sweep=True)


def test_lane_change_slowdown_slows_the_reference_path_only_while_the_lane_moves():
    """``lane_change_slowdown``: while the lane reference moves sideways (0.3 m at ``lane_rate`` 0.2 m/s:
    1.5 s) the reference x advances at that fraction of ``speed`` and the MPC's forward velocity reference
    is the same; afterwards both are ``speed`` again. The analytic travel: 0.5 · (0.5 · 1.5 + 0.5) m."""
    from srbd.stack import ControllerStack

    def stack(slowdown):
        s = ControllerStack(StackConfig(speed=0.5, perception=True, lane_offsets=(0.0, 0.3), lane_rate=0.2,
                                        lane_change_slowdown=slowdown))
        s.home = np.array([0.0, 0.0])
        return s

    slow, plain = stack(0.5), stack(1.0)
    t0 = slow.config.start_time
    still = stack(0.5)
    still.reference_xy(t0 - 0.2)
    assert still.reference_xy(t0 - 0.1)[0] == 0.0  # before the take-over the path stands still
    for s in (slow, plain):
        s.reference_xy(t0)
        s.lane_target = 0.3
    speeds = []
    for k in range(1, 41):  # the controller's queries, every 50 ms for 2 s
        t = t0 + 0.05 * k
        ref, ref_plain = slow.reference_xy(t), plain.reference_xy(t)
        speeds.append(slow.forward_speed())
        assert ref[1] == pytest.approx(ref_plain[1])  # the lane moves the same
        assert ref_plain[0] == pytest.approx(0.5 * 0.05 * k)  # off: x = speed · t, as before
    assert ref[1] == pytest.approx(0.3)
    assert ref[0] == pytest.approx(0.5 * (0.5 * 1.5 + 0.5))
    # the lane arrives at t0 + 1.5 s (query 30, whose own speed depends on the round-off of the arrival)
    assert speeds[:29] == [0.25] * 29 and speeds[30:] == [0.5] * 10
    assert plain.forward_speed() == 0.5
    # the logged reference state carries the same forward speed
    slow.lane_target = 0.0  # a change back: slow again
    for s in (slow, plain):
        s.foot_centre = {"left": np.zeros(3), "right": np.zeros(3)}
    assert slow.reference_state(t0 + 2.05)[6] == 0.25 and plain.reference_state(t0 + 2.05)[6] == 0.5
    with pytest.raises(ValueError, match="lane_change_slowdown"):
        StackConfig(lane_change_slowdown=0.0)
    with pytest.raises(ValueError, match="lane_change_slowdown needs lane_offsets"):
        StackConfig(lane_change_slowdown=0.5)


def test_best_support_fallback_on_a_strip_narrower_than_the_foot():
    """``footprint_best_support``: on a 30 cm steppable strip across the heading (deep, out-of-reach holes
    either side) no whole 24 cm foot fits. The strip's steppable cells (gradient and foot-disc erosion)
    span x in [0.44, 0.58); the foot's 7 sample points 4 cm apart fit at most 4 along in 14 cm, so the best
    support is 4 x 3 points, and the nearest centre to the query x = 0.63 (on its 2 cm grid) with the heel
    point >= 0.44 and the fourth point < 0.58 is x = 0.57, at the query's y and the strip's height."""
    perception = PerceptionModule(StackConfig(perception=True))
    planner = perception.planner
    pmap = planner.assume_flat((0.5, 0.0), 0.0, radius=3.0)
    hm = pmap.height_map
    X, Y = hm.centers()
    pmap = planner._publish(np.where(np.abs(X - 0.51) < 0.15, 0.0, -0.5), hm.counts, hm.origin, pmap.reach)
    xs = np.unique(X[pmap.steppable])
    assert xs.min() - 0.01 == pytest.approx(0.44) and xs.max() + 0.01 == pytest.approx(0.58)
    query = np.array([0.63, 0.03])
    assert len(perception.footprint_candidates(query, 0.0, 0.12, radius=0.2)) == 0
    fh = perception.footprint_best_support(query, 0.0, 0.12, radius=0.2)
    assert fh is not None
    assert fh[0] == pytest.approx(0.57, abs=1e-9) and fh[1] == pytest.approx(0.03, abs=1e-9)
    assert fh[2] == pytest.approx(0.0, abs=1e-9)
    assert perception.footprint_best_support((3.5, 3.5), 0.0, 0.12, radius=0.1) is None  # off the map
    with pytest.raises(ValueError, match="foothold_fallback"):
        StackConfig(foothold_fallback="nearest")


def test_stride_candidates_stay_on_the_heading_line():
    """``footprint_candidates(across_limit=...)`` (the ``"stride"`` fallback): for a foot in the middle of
    a 30 cm deep hole, the nearest whole-foot spot is beside the hole (the foot's half-width 3 cm past the
    steppable edge, ~0.26 m away), while the spots on the heading line, a longer or a shorter step, need the
    foot's half-length 12 cm past it (~0.35 m away)."""
    perception = PerceptionModule(StackConfig(perception=True))
    planner = perception.planner
    pmap = planner.assume_flat((0.6, 0.0), 0.0, radius=3.0)
    hm = pmap.height_map
    X, Y = hm.centers()
    hole = (np.abs(X - 0.61) < 0.15) & (np.abs(Y - 0.01) < 0.15)
    planner._publish(np.where(hole, -0.5, 0.0), hm.counts, hm.origin, pmap.reach)
    query = np.array([0.61, 0.01])
    free = perception.footprint_candidates(query, 0.0, 0.12, radius=0.45)
    line = perception.footprint_candidates(query, 0.0, 0.12, radius=0.45, across_limit=0.04)
    assert len(free) and len(line)
    d_free = free[0, :2] - query
    d_line = line[:, :2] - query
    assert np.all(np.abs(d_line[:, 1]) <= 0.04 + 1e-9)
    assert abs(d_free[1]) > abs(d_free[0]) and 0.24 <= np.hypot(*d_free) <= 0.3
    assert abs(d_line[0, 0]) >= 0.33 and np.hypot(*d_line[0]) > np.hypot(*d_free)


@pytest.mark.parametrize("margin, expected", [(0.05, -0.15), (0.2, 0.0)])
def test_lane_switch_margin_keeps_the_path_at_a_jagged_step(margin, expected):
    """A 5 cm step up across the whole path whose edge is 10 cm further on the right (y <= 0.06 m, clear of
    lane -0.15's foot lines) than on the left: with the tie tolerance alone (0.05 m) the path moves to
    -0.15 m for those 10 cm; with ``lane_switch_margin`` 0.2 m the current lane 0 is kept."""
    from srbd.stack import ControllerStack

    stack = ControllerStack(StackConfig(perception=True, lane_offsets=(0.0, 0.15, -0.15),
                                        lane_switch_margin=margin, lane_obstacles="hazard"))
    stack.home = np.array([0.0, 0.0])
    planner = stack.perception.planner
    pmap = planner.assume_flat((0.5, 0.0), 0.0, radius=2.0)
    hm = pmap.height_map
    X, Y = hm.centers()
    edge = np.where(Y > 0.06, 0.6, 0.7)
    planner._publish(np.where(X > edge, 0.05, 0.0), hm.counts, hm.origin, pmap.reach)
    assert stack.choose_lane(stack.config.start_time, np.array([0.0, 0.0])) == expected
    with pytest.raises(ValueError, match="lane_switch_margin"):
        StackConfig(lane_switch_margin=0.0)


def test_footstep_plan_pins_or_boxes_the_planned_footholds():
    """``footstep_plan``: the MPC's own footholds kept when the joint plan is them; the plan pinned (first
    ``footstep_pins`` rows, z from the map) when a foothold lies on a hole, then only the first when that
    re-plan is infeasible; with ``footstep_region`` boxes of safe centres round the planned footholds."""
    from types import SimpleNamespace

    from perception.footsteps import footstep_masks, plan_footsteps
    from srbd.stack import ControllerStack

    def stack_with_hole(**fields):
        stack = ControllerStack(StackConfig(perception=True, foothold_footprint=0.12, footstep_plan=3,
                                            **fields))  # (speed 0: the third step's nominal is the first's)
        planner = stack.perception.planner
        _publish_hole(planner, -0.1)
        return stack

    calls = []

    def replan_returning(*oks):
        results = iter(oks)

        def replan(footholds=None, regions=None):
            calls.append((None if footholds is None else np.array(footholds),
                          None if regions is None else np.array(regions)))
            return SimpleNamespace(ok=next(results))
        return replan

    stance = np.array([0.3, 0.1, 0.0])  # left stance; the right foot swings
    clear = SimpleNamespace(footholds=np.array([stance, [0.25, -0.3, 0.0], [0.45, 0.15, 0.0]]))
    stack = stack_with_hole()
    stack._plan_footsteps(replan_returning(), "left", stance, clear, 0.0)
    assert calls == [] and stack.footstep_plan.safe  # beside the hole: the MPC's own footholds stand
    onto = SimpleNamespace(footholds=np.array([stance, [0.55, -0.1, 0.0], [0.75, 0.1, 0.0]]))
    stack._plan_footsteps(replan_returning(False, True), "left", stance, onto, 0.0)
    pmap = stack.perception.planner.map
    safe, possible = footstep_masks(pmap, 0.12, 0.03, 0.0)
    nominal = np.array([[0.55, -0.1], [0.75, 0.1], [0.55, -0.1]])
    want = plan_footsteps(pmap, safe, possible, stance[:2], -1, nominal, 0.0)
    np.testing.assert_allclose(stack.footstep_plan.footholds, want.footholds)
    assert want.status[0] == 0 and np.linalg.norm(want.footholds[0] - nominal[0]) > 0.05
    (first, _), (second, _) = calls
    np.testing.assert_allclose(first[:, :2], want.footholds[:2])
    np.testing.assert_allclose(first[:, 2], 0.0, atol=1e-9)  # on the flat around the hole
    np.testing.assert_allclose(second, first[:1])  # the pinned pair infeasible: only the first
    calls.clear()
    boxed = stack_with_hole(footstep_region=0.1)
    boxed._plan_footsteps(replan_returning(True), "left", stance, onto, 0.0)
    (rows, boxes), = calls
    assert np.isnan(rows[:, :2]).all() and np.isfinite(rows[:, 2]).all()
    for box, planned in zip(boxes, boxed.footstep_plan.footholds[:2]):
        assert np.all(box[0] <= planned + 1e-9) and np.all(planned <= box[1] + 1e-9)
        corners = np.array([[box[0, 0], box[0, 1]], [box[1, 0], box[1, 1]],
                            [box[0, 0], box[1, 1]], [box[1, 0], box[0, 1]]])
        iy, ix, inside = pmap.height_map.cell_index(corners)
        assert inside.all() and safe[iy, ix].all()
    with pytest.raises(ValueError, match="footstep_nominal"):
        StackConfig(footstep_nominal="lane")
    with pytest.raises(ValueError, match="footstep_pins"):
        StackConfig(footstep_plan=3, footstep_pins=0, foothold_footprint=0.12)
    with pytest.raises(ValueError, match="foothold_footprint"):
        StackConfig(footstep_plan=3)
    with pytest.raises(ValueError, match="footstep_region"):
        StackConfig(footstep_region=-0.1)


@pytest.mark.parametrize("retries, feasible_at", [(0, 1), (2, 1), (2, 5)])
def test_foothold_retries_pin_the_next_candidates_while_the_re_plan_is_infeasible(retries, feasible_at):
    """``foothold_retries``: a right foot aimed into a hole is pinned to the ranked whole-foot candidates in
    turn while the re-plan is infeasible, each more than 5 cm from those tried (brute force over the ranked
    list), at most 1 + ``foothold_retries`` of them, stopping at the first feasible one."""
    from types import SimpleNamespace

    from srbd.stack import ControllerStack

    stack = ControllerStack(StackConfig(perception=True, foothold_footprint=0.12,
                                        foothold_search_radius=0.4, foothold_retries=retries))
    _publish_hole(stack.perception.planner, -0.1)
    stance, target = np.array([0.3, 0.15, 0.0]), np.array([0.6, -0.08, 0.0])
    replan, pinned = _recording_replan(feasible_at)
    stack._perceive_foothold(replan, "left", stance, SimpleNamespace(swing_target=target), 0.0)
    expected = []
    for c in stack.perception.footprint_candidates(target[:2], 0.0, 0.12, radius=0.4):
        if all(np.linalg.norm(c[:2] - e[:2]) > 0.05 for e in expected):
            expected.append(c)
    n = min(1 + retries, feasible_at)
    assert len(pinned) == n and len(expected) > n
    np.testing.assert_allclose(np.array(pinned), np.array(expected[:n]))


@pytest.mark.parametrize("inward, outward", [(1.0, 1.0), (3.0, 1.0), (3.0, 3.0)])
def test_lateral_weights_move_the_foot_out_of_a_hole_inward_outward_or_along(inward, outward):
    """``foothold_inward_weight`` and ``foothold_outward_weight``: a right foot aimed into a hole beside the
    left stance foot is pinned to the whole-foot candidate nearest by the weighted distance (brute force
    over every candidate): for weights 1 the plain nearest, on the inner side of the hole; for an inward
    weight of 3 the outer side; with both 3 a foot moved along the heading, past the hole's end."""
    from types import SimpleNamespace

    from srbd.stack import ControllerStack

    stack = ControllerStack(StackConfig(perception=True, foothold_footprint=0.12,
                                        foothold_search_radius=0.4, foothold_inward_weight=inward,
                                        foothold_outward_weight=outward))
    planner = stack.perception.planner
    _publish_hole(planner, -0.1)  # x from 0.475 to 0.725, y from -0.225 to 0.025
    stance, target = np.array([0.3, 0.15, 0.0]), np.array([0.6, -0.08, 0.0])
    replan, pinned = _recording_replan()
    stack._perceive_foothold(replan, "left", stance, SimpleNamespace(swing_target=target), 0.0)
    (fh,) = pinned
    cands = stack.perception.footprint_candidates(target[:2], 0.0, 0.12, radius=0.4)
    d = cands[:, :2] - target[:2]
    lateral = -d[:, 1]  # the right foot's side is -y
    metric = np.hypot(d[:, 0], lateral * np.where(lateral < 0, inward, outward))
    np.testing.assert_allclose(fh, cands[np.argmin(metric)])
    if inward == 1.0:
        assert fh[1] > 0.025  # the nearest: between the hole and the stance foot
    elif outward == 1.0:
        assert fh[1] < -0.225  # beyond the hole, on the swing foot's own side
    else:
        assert abs(fh[0] - 0.6) > 0.125 and -0.225 < fh[1] < 0.025  # before or past the hole, in its band
    for name in ("foothold_inward_weight", "foothold_outward_weight"):
        with pytest.raises(ValueError, match=name):
            StackConfig(**{name: 0.5})


def test_foothold_corridor_drops_the_candidates_beyond_it():
    """``foothold_corridor``: with an inward weight of 3 a right foot aimed into a hole is pinned beyond the
    hole's outer edge; with the corridor's bounds short of that edge the pin is the best-ranked candidate
    inside them (brute force over the ranked candidates); the bounds are the path's centre line ± the
    corridor, and none without it."""
    from types import SimpleNamespace

    from srbd.stack import ControllerStack

    cfg = StackConfig(perception=True, foothold_footprint=0.12, foothold_search_radius=0.4,
                      foothold_inward_weight=3.0, foothold_corridor=0.85)
    stack = ControllerStack(cfg)
    _publish_hole(stack.perception.planner, -0.1)  # x from 0.475 to 0.725, y from -0.225 to 0.025
    stance, target = np.array([0.3, 0.15, 0.0]), np.array([0.6, -0.08, 0.0])
    sol = SimpleNamespace(swing_target=target)
    replan, pinned = _recording_replan()
    stack._perceive_foothold(replan, "left", stance, sol, 0.0)
    assert pinned[0][1] < -0.225  # no bounds: beyond the hole
    bounds = (-0.2, 1.0)
    replan, pinned = _recording_replan()
    stack._perceive_foothold(replan, "left", stance, sol, 0.0, y_bounds=bounds)
    cands = stack.perception.footprint_candidates(target[:2], 0.0, 0.12, radius=0.4)
    cands = cands[(cands[:, 1] >= bounds[0]) & (cands[:, 1] <= bounds[1])]
    d = cands[:, :2] - target[:2]
    metric = np.hypot(d[:, 0], -d[:, 1] * np.where(-d[:, 1] < 0, 3.0, 1.0))
    np.testing.assert_allclose(pinned[0], cands[np.argmin(metric)])
    assert stack.corridor_y(5.0) is None  # before the reset there is no path
    stack.home = np.array([0.0, 0.2])
    assert stack.corridor_y(5.0) == pytest.approx((0.2 - 0.85, 0.2 + 0.85))
    assert ControllerStack(cfg.replace(foothold_corridor=0.0)).corridor_y(5.0) is None
    with pytest.raises(ValueError, match="foothold_corridor"):
        StackConfig(foothold_corridor=-0.1)


@pytest.mark.parametrize("gate", [False, True])
def test_lane_velocity_gate_stops_the_feed_forward_once_the_com_is_past_the_lane(gate):
    """``lane_velocity_gate``: a lane change from 0 to +0.45 m at 0.2 m/s (path y 0.1 m) feeds its speed to
    the MPC's lateral velocity reference while the CoM is short of the lane (y 0.3 m), and with the gate
    nothing once the CoM is at or past it (0.55, 0.9 m); a change the other way is gated by the mirror
    rule."""
    from srbd.stack import ControllerStack

    stack = ControllerStack(StackConfig(lane_offsets=(0.0, 0.45, -0.45), lane_velocity_gate=gate))
    stack.home = np.array([0.0, 0.1])
    stack.lane_target, stack.lane_velocity = 0.45, 0.2
    for com_y, short in ((0.3, True), (0.55, False), (0.9, False)):
        want = 0.2 if short or not gate else 0.0
        assert stack.lane_feedforward(5.0, np.array([2.0, com_y])) == want
    stack.lane_target, stack.lane_velocity = -0.45, -0.2
    for com_y, short in ((0.0, True), (-0.35, False)):
        want = -0.2 if short or not gate else 0.0
        assert stack.lane_feedforward(5.0, np.array([2.0, com_y])) == want
    stack.lane_velocity = 0.0
    assert stack.lane_feedforward(5.0, np.array([2.0, 0.0])) == 0.0


def _capture_case(**options):
    """A perception stack with whole-foot candidates (0.12 m, searched 0.4 m) and ``options``, over the hole
    of ``_publish_hole`` at y = −0.1 (x from 0.475 to 0.725, y from −0.225 to 0.025); and a CoM state at
    rest at (0.35, 0.10, 0.9) m for the caller's velocity."""
    from srbd.stack import ControllerStack

    config = {"perception": True, "foothold_footprint": 0.12, "foothold_search_radius": 0.4, **options}
    stack = ControllerStack(StackConfig(**config))
    _publish_hole(stack.perception.planner, -0.1)
    x = np.zeros(12)
    x[:3] = [0.35, 0.10, 0.9]
    return stack, x


def _capture_pin(target, velocity, **options):
    """The stack of ``_capture_case(foothold_capture=True, **options)`` (the options win) with the CoM
    moving at ``velocity`` (vx, vy) m/s, the left foot in stance at (0.3, 0.15) and the right aimed at
    ``target`` (3,), touchdown 0.2 s ahead: (stack, state, the first foothold pinned)."""
    from types import SimpleNamespace

    stack, x = _capture_case(**{"foothold_capture": True, **options})
    x[6:8] = velocity
    replan, pinned = _recording_replan()
    stack._perceive_foothold(replan, "left", np.array([0.3, 0.15, 0.0]), SimpleNamespace(
        swing_target=target, touchdown_time=0.2), 0.0, x=x)
    return stack, x, pinned[0]


def _nearest_candidates(stack, target):
    """The whole-foot candidates (0.12 m, within 0.4 m) of ``target`` in the nearest order, by brute force."""
    cands = stack.perception.footprint_candidates(target[:2], 0.0, 0.12, radius=0.4)
    return cands[np.argsort(np.linalg.norm(cands[:, :2] - target[:2], axis=1), kind="stable")]


def test_capture_point_puts_the_foot_that_stops_the_sideways_motion_first():
    """``foothold_capture``: the right foot aimed into a hole beside the left stance foot, whose nearest
    whole-foot candidate lies beside the stance foot's line. With the CoM swaying towards the stance foot
    (0.3 m/s) that nearest one is pinned; with the CoM moving right at 0.5 m/s the predicted capture point
    at touchdown lies right of it, and the first candidate (in the nearest order, brute force) whose margin
    outward of the capture point is at least the lesser of 2 cm and the MPC foothold's is pinned instead.
    The prediction is checked against the pendulum integrated by scipy."""
    from scipy.integrate import solve_ivp

    stance, target = np.array([0.3, 0.15, 0.0]), np.array([0.6, -0.08, 0.0])
    outward = np.array([0.0, -1.0])  # the right foot's side
    pinned = {}
    for vy in (0.3, -0.5):
        stack, x, pinned[vy] = _capture_pin(target, (0.0, vy))
        assert stack.capture_reorders == int(vy < 0)
        omega = np.sqrt(9.81 / 0.9)
        path = solve_ivp(lambda _, z, w=omega: [z[1], w ** 2 * (z[0] - stance[1])], (0.0, 0.2), [0.10, vy],
                         rtol=1e-10, atol=1e-12)
        xi = -(path.y[0, -1] + path.y[1, -1] / omega)  # along outward (-y)
        assert stack.lateral_capture_point(x, stance, outward, 0.2, 9.81) == pytest.approx(xi, abs=1e-6)
        cands = _nearest_candidates(stack, target)
        need = min(0.02, target[:2] @ outward - xi)
        first_ok = next(c for c in cands if c[:2] @ outward - xi >= need)
        np.testing.assert_allclose(pinned[vy], first_ok)
    assert pinned[0.3][1] > 0.025  # swaying towards the stance foot: the nearest, beside it
    assert pinned[-0.5][1] < -0.225  # moving right: beyond the hole, on the swing foot's own side
    with pytest.raises(ValueError, match="foothold_capture_margin"):
        StackConfig(foothold_capture_margin=float("nan"))


def test_capture_max_margin_keeps_the_far_outward_candidates_behind():
    """``foothold_capture_max_margin``: in the case above with the CoM moving right at 0.5 m/s, a bound just
    above the unbounded pin's margin outward of the capture point pins the same foot; a bound below it pins
    the first candidate (in the nearest order, brute force) whose margin lies between the lesser of 2 cm and
    the MPC foothold's and the bound, or the nearest when none does, as without capture (ties in distance
    either way); the MPC's own foothold beyond the bound goes behind too, and with
    ``foothold_capture_bound_nearest`` false only the candidates after the first do."""
    stance, target = np.array([0.3, 0.15, 0.0]), np.array([0.6, -0.08, 0.0])
    outward = np.array([0.0, -1.0])

    def pin(**options):
        return _capture_pin(target, (0.0, -0.5), **options)

    stack, x, free = pin()
    xi = stack.lateral_capture_point(x, stance, outward, 0.2, 9.81)
    free_margin = float(free[:2] @ outward - xi)
    _, _, same = pin(foothold_capture_max_margin=free_margin + 0.01)
    np.testing.assert_allclose(same, free)
    cands = _nearest_candidates(stack, target)
    need = min(0.02, target[:2] @ outward - xi)
    margins = cands[:, :2] @ outward - xi
    moved = []
    for bound in (free_margin - 0.01, 0.5 * free_margin, 0.01):
        _, _, bounded = pin(foothold_capture_max_margin=bound)
        window = cands[(margins >= need) & (margins <= bound)]
        pool = window if len(window) else cands
        # the nearest of the pool (candidates at the same distance may come in either order)
        assert any(np.allclose(bounded, c) for c in pool)
        distance = np.linalg.norm(bounded[:2] - target[:2])
        assert distance == pytest.approx(np.linalg.norm(pool[0, :2] - target[:2]))
        moved.append(not np.allclose(bounded, free))
    assert all(moved)  # every bound below the free pin's margin moves the pin
    # the bound holds for the MPC's own foothold too: 0.3 m outward of the capture point, it goes behind a
    # candidate 0.1 m outward of it under a 0.2 m bound, and stays first without one
    from srbd.stack import ControllerStack

    own, inner = np.array([1.0, -0.3, 0.0]), np.array([1.0, -0.1, 0.0])
    out, n_ok = ControllerStack._capture_first(np.stack([own, inner]), own, outward, 0.0, 0.02, 0.2)
    np.testing.assert_array_equal(out, [inner, own])
    assert n_ok == 1
    out, n_ok = ControllerStack._capture_first(np.stack([own, inner]), own, outward, 0.0, 0.02)
    np.testing.assert_array_equal(out, [own, inner])
    assert n_ok == 2
    # with bound_nearest false the first candidate (the one taken without capture) is not held to the
    # bound, 0.3 m outward, the MPC's own or a moved one; the others still are (one 0.35 m outward goes
    # behind), and a first one inward of the capture point still goes behind
    wide, beyond = own + np.array([0.02, -0.01, 0.0]), own + np.array([0.0, -0.05, 0.0])
    inward = np.array([1.0, 0.05, 0.0])
    for first in (own, wide):
        out, n_ok = ControllerStack._capture_first(np.stack([first, inner, beyond]), own, outward, 0.0, 0.02,
                                                   0.2, bound_nearest=False)
        np.testing.assert_array_equal(out, [first, inner, beyond])
        assert n_ok == 2
    out, n_ok = ControllerStack._capture_first(np.stack([inward, own, inner]), inner, outward, 0.0, 0.02, 0.2,
                                               bound_nearest=False)
    np.testing.assert_array_equal(out, [inner, inward, own])
    assert n_ok == 1
    with pytest.raises(ValueError, match="foothold_capture_max_margin"):
        StackConfig(foothold_capture_max_margin=0.0)



def test_capture_max_along_keeps_the_far_ahead_or_behind_candidates_behind():
    """``foothold_capture_max_along``: the right foot aimed near the hole's far edge, so its nearest
    whole-foot candidate lies ahead of the hole, with the CoM swaying towards the stance foot (0.3 m/s). A
    bound on the distance along the heading from the MPC's foothold at or above the unbounded pin's pins the
    same foot; a bound below it pins the first candidate (in the nearest order, brute force) whose margin
    outward of the capture point is at least the lesser of 2 cm and the MPC foothold's and which lies within
    the bound along the heading, or the nearest when none does. On a turned heading the bound holds ahead
    and behind alike and not across it."""
    from srbd.stack import ControllerStack

    stance, target = np.array([0.3, 0.15, 0.0]), np.array([0.72, -0.10, 0.0])
    outward = np.array([0.0, -1.0])

    def pin(**options):
        return _capture_pin(target, (0.0, 0.3), **options)

    stack, x, free = pin()
    xi = stack.lateral_capture_point(x, stance, outward, 0.2, 9.81)
    free_along = abs(free[0] - target[0])
    assert free_along > 0.05  # the unbounded pin moved the foot along the heading too
    _, _, same = pin(foothold_capture_max_along=free_along + 1e-6)
    np.testing.assert_allclose(same, free)
    cands = _nearest_candidates(stack, target)
    need = min(0.02, target[:2] @ outward - xi)
    ok = (cands[:, :2] @ outward - xi >= need)
    for bound in (free_along - 0.01, 0.5 * free_along, 0.01):
        _, _, bounded = pin(foothold_capture_max_along=bound)
        window = cands[ok & (np.abs(cands[:, 0] - target[0]) <= bound)]
        pool = window if len(window) else cands
        assert any(np.allclose(bounded, c) for c in pool)
        assert np.linalg.norm(bounded[:2] - target[:2]) == pytest.approx(
            np.linalg.norm(pool[0, :2] - target[:2]))
        assert not np.allclose(bounded, free)
    # a heading turned 0.7 rad: 0.25 m ahead and 0.25 m behind go behind a 0.2 m bound, 0.3 m across does not
    yaw = 0.7
    heading, side = np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)])
    own = np.array([1.0, 2.0, 0.0])
    ahead, behind, across = (np.r_[own[:2] + d, 0.0] for d in (0.25 * heading, -0.25 * heading, 0.3 * side))
    out, n_ok = ControllerStack._capture_first(np.stack([ahead, behind, across]), own, side, 0.0, 0.02,
                                               max_along=0.2)
    np.testing.assert_array_equal(out, [across, ahead, behind])
    assert n_ok == 1
    with pytest.raises(ValueError, match="foothold_capture_max_along"):
        StackConfig(foothold_capture_max_along=0.0)


def test_capture_wider_sagittal_searches_only_behind_the_capture_point():
    """``foothold_capture_wider_sagittal``: the right foot aimed into the hole with the CoM moving right (and
    forward at 0.3 m/s); within the 0.23 m search only feet inward of the capture point fit, so the 0.4 m
    capture search runs. Ranked with both lateral weights 2 (as ``WALK_TERRAIN``), off it pins a foot ahead
    of the hole, beyond the capture point along the heading; on it pins the first candidate (in that ranking,
    brute force) both outward of the lateral capture point by the lesser of 2 cm and the MPC foothold's
    margin and behind the sagittal one by the lesser of 5 cm and the MPC foothold's."""
    stance, target = np.array([0.3, 0.15, 0.0]), np.array([0.68, -0.08, 0.0])
    outward, backward = np.array([0.0, -1.0]), np.array([-1.0, 0.0])

    def pin(wider_sagittal):
        return _capture_pin(target, (0.3, -0.2), foothold_search_radius=0.23, foothold_capture_radius=0.4,
                            foothold_inward_weight=2.0, foothold_outward_weight=2.0,
                            foothold_capture_wider_sagittal=wider_sagittal)

    stack, x, off = pin(False)
    xi = stack.lateral_capture_point(x, stance, outward, 0.2, 9.81)
    xs = stack.lateral_capture_point(x, stance, backward, 0.2, 9.81)  # along backward
    assert np.linalg.norm(off[:2] - target[:2]) > 0.23  # from the wider search
    assert off[:2] @ backward - xs < 0  # ahead of the sagittal capture point
    _, _, on = pin(True)
    def metric(c):  # the ranking's distance from the target, both lateral weights 2
        return np.hypot(*((np.atleast_2d(c)[:, :2] - target[:2]) * [1.0, 2.0]).T)

    cands = stack.perception.footprint_candidates(target[:2], 0.0, 0.12, radius=0.4)
    cands = cands[np.argsort(metric(cands), kind="stable")]
    lateral_ok = cands[:, :2] @ outward - xi >= min(0.02, target[:2] @ outward - xi) - 1e-9
    behind_ok = cands[:, :2] @ backward - xs >= min(0.05, target[:2] @ backward - xs) - 1e-9
    first = cands[lateral_ok & behind_ok][0]
    assert np.linalg.norm(on[:2] - target[:2]) > 0.23 and not np.allclose(on, off)
    assert metric(on) == pytest.approx(metric(first))
    assert on[:2] @ backward - xs >= min(0.05, target[:2] @ backward - xs) - 1e-9

def test_sagittal_capture_keeps_a_moved_foot_behind_the_capture_point():
    """``foothold_sagittal_capture``: the right foot aimed into a hole just short of its far edge, so its
    nearest whole-foot candidate lies ahead of the hole. With the CoM slow (0.2 m/s) the capture point
    predicted at touchdown lies behind that candidate, which would stop the CoM short of the foot; the first
    candidate (in the nearest order, brute force) at least the lesser of 5 cm and the MPC foothold's margin
    behind it is pinned instead. With the CoM fast (1.2 m/s) the nearest one is behind the capture point and
    stays first. The prediction is checked against the pendulum integrated by scipy."""
    from scipy.integrate import solve_ivp

    stance, target = np.array([0.3, 0.15, 0.0]), np.array([0.76, -0.08, 0.0])
    for vx in (0.2, 1.2):
        stack, x, pin = _capture_pin(target, (vx, 0.0), foothold_capture=False,
                                     foothold_sagittal_capture=True)
        omega = np.sqrt(9.81 / 0.9)
        path = solve_ivp(lambda _, z, w=omega: [z[1], w ** 2 * (z[0] - stance[0])], (0.0, 0.2), [0.35, vx],
                         rtol=1e-10, atol=1e-12)
        xi = path.y[0, -1] + path.y[1, -1] / omega  # along the heading (+x)
        assert -stack.lateral_capture_point(x, stance, np.array([-1.0, 0.0]), 0.2, 9.81) == pytest.approx(
            xi, abs=1e-6)
        cands = _nearest_candidates(stack, target)
        assert cands[0, 0] > 0.725  # the nearest: ahead of the hole
        need = min(0.05, xi - target[0])
        first_ok = next(c for c in cands if xi - c[0] >= need)
        np.testing.assert_allclose(pin, first_ok)
        assert stack.sagittal_reorders == int(vx < 0.5)
        if vx < 0.5:
            assert pin[0] < xi - need + 1e-9 and np.any(pin != cands[0])
        else:
            np.testing.assert_allclose(pin, cands[0])
    with pytest.raises(ValueError, match="foothold_sagittal_margin"):
        StackConfig(foothold_sagittal_margin=float("inf"))


def test_capture_partition_keeps_the_mpc_foothold_first_on_its_own_margin():
    """The capture partition (``foothold_capture``, ``foothold_sagittal_capture``) asks of a candidate at
    least the lesser of the margin and the MPC foothold's own margin, so the MPC's foothold among the
    candidates always passes: over 1000 random headings, footholds and capture points it stays first (the
    margins computed for the matrix of candidates and for the foothold alone differ by a rounding on about
    1 in 11 of them), while a candidate 1 mm short of the margin is put behind the rest."""
    from srbd.stack import ControllerStack

    rng = np.random.default_rng(0)
    for _ in range(1000):
        yaw = rng.uniform(-np.pi, np.pi)
        direction = np.array([np.cos(yaw), np.sin(yaw)])
        target = rng.uniform(-5.0, 5.0, 3)
        own_margin = rng.uniform(-0.1, 0.1)
        xi = float(target[:2] @ direction) - own_margin
        short = target.copy()  # 1 mm short of the margin asked, min(0.05, own_margin)
        short[:2] -= (own_margin - min(0.05, own_margin) + 0.001) * direction
        cands = np.vstack([target, short, rng.uniform(-5.0, 5.0, (4, 3))])
        out, n_ok = ControllerStack._capture_first(cands, target, direction, xi, 0.05)
        np.testing.assert_array_equal(out[0], target)
        assert not any(np.array_equal(row, short) for row in out[:n_ok])


def _foot_lines_blocked(blocked, X, Y, x, y, half, clearance, dx, cell):
    """An obstacle cell overlapping the slice at ``x`` (± dx/2) within ``clearance`` of either foot line of
    a CoM at ``y`` (brute force over the map's cells)."""
    in_slice = blocked & (np.abs(X - x) < (dx + cell) / 2 - 1e-6)
    return bool((in_slice & _near_foot_lines(Y, y, half, clearance)).any())


def _path_graph_cost(stack, pmap, com_xy):
    """The cheapest lateral path's cost by Dijkstra over the same slices and costs (scipy), built from the
    map's cells by brute force: an independent check of ``lane_planner="path"``'s dynamic programme."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    cfg = stack.config
    hm = pmap.height_map
    X, Y = hm.centers()
    blocked = hm.known & ~pmap.steppable
    half = 0.5 * abs(stack.params.feet[0, 1] - stack.params.feet[1, 1])
    dx, dy = 0.1, hm.cell_size
    n = int(np.ceil(cfg.lane_lookahead / dx - 1e-9))
    ys = dy * np.arange(-round(cfg.lane_walkway / dy), round(cfg.lane_walkway / dy) + 1)
    max_move = cfg.lane_rate * dx / cfg.speed + 1e-9
    m = ys.size

    def node_cost(k, y):
        hit = _foot_lines_blocked(blocked, X, Y, com_xy[0] + k * dx, y, half, cfg.lane_clearance, dx, dy)
        return dx * cfg.lane_center_weight * abs(y) + cfg.lane_block_cost * hit

    rows, cols, vals = [], [], []
    for k in range(n):
        costs = [node_cost(k + 1, y) for y in ys]
        for i, yi in enumerate(ys):
            for j, yj in enumerate(ys):
                if abs(yj - yi) <= max_move:
                    rows.append(k * m + i)
                    cols.append((k + 1) * m + j)
                    vals.append(costs[j] + 1e-9)  # (a zero weight would read as no edge)
    graph = coo_matrix((vals, (rows, cols)), shape=((n + 1) * m, (n + 1) * m)).tocsr()
    start = int(np.argmin(np.abs(ys - com_xy[1])))
    dist = dijkstra(graph, indices=start)
    return float(dist[n * m:].min())


@pytest.mark.parametrize("com_y", [0.0, 0.3])
def test_lane_path_goes_round_the_hole_and_is_the_cheapest(com_y):
    """``lane_planner="path"``: from the measured CoM y the lateral path keeps both foot lines clear of the
    hole (brute force over the map's cells), moves at most ``lane_rate`` m/s sideways at the commanded
    speed, costs what Dijkstra finds over the same graph, and its y ``lane_preview`` m ahead is the target;
    the reference is brought to within ``lateral_error_limit`` of the CoM first. From y = 0.3 m the hole
    (y 0 to 0.25 m, 0.8 m ahead) is passed on the left: the right is too far to reach."""
    from srbd.stack import ControllerStack

    cfg = StackConfig(perception=True, speed=0.5, lane_offsets=(0.0,), lane_planner="path", lane_rate=0.2,
                      lateral_error_limit=0.1)
    stack = ControllerStack(cfg)
    stack.home = np.array([0.0, 0.0])
    planner = stack.perception.planner
    pmap = planner.assume_flat((0.5, com_y), 0.0, radius=2.0)  # the map centred on the robot, as it walks
    hm = pmap.height_map
    X, Y = hm.centers()
    hole = (np.abs(X - 0.9) < 0.125) & (np.abs(Y - 0.12) < 0.125)
    pmap = planner._publish(np.where(hole, -0.05, 0.0), hm.counts, hm.origin, pmap.reach)
    com = np.array([0.0, com_y])
    t0 = cfg.start_time
    target = stack.choose_lane(t0, com)
    path = stack.lane_path
    half = 0.5 * abs(stack.params.feet[0, 1] - stack.params.feet[1, 1])
    blocked = hm.known & ~pmap.steppable
    assert blocked[hole].any() and path[0, 1] == pytest.approx(com_y)
    assert np.all(np.abs(np.diff(path[:, 1])) <= cfg.lane_rate * 0.1 / cfg.speed + 1e-9)
    for x, y in path[1:]:
        hit = _foot_lines_blocked(blocked, X, Y, x, y, half, cfg.lane_clearance, 0.1, hm.cell_size)
        assert not hit, (x, y)
    passing = path[np.abs(path[:, 0] - 0.9) < 0.13, 1]
    assert (passing > 0.3).all() if com_y > 0 else (passing < -0.1).all()
    cost = _path_graph_cost(stack, pmap, com)
    dp_cost = sum(0.1 * cfg.lane_center_weight * abs(y) for y in path[1:, 1])
    assert dp_cost == pytest.approx(cost, abs=1e-6)
    assert target == pytest.approx(path[5, 1])  # lane_preview 0.5 m: the fifth slice
    assert abs(stack.lane_offset - com_y) <= cfg.lateral_error_limit + 1e-12
    with pytest.raises(ValueError, match="lane_planner"):
        StackConfig(lane_planner="dp")
    with pytest.raises(ValueError, match="lane_walkway"):
        StackConfig(lane_walkway=0.0)


def test_shorter_fallback_steps_next_to_the_stance_foot_never_across_the_hole():
    """``foothold_fallback="shorter"``: a whole-foot spot on the heading line between the stance foot and
    the MPC's foothold (``PerceptionModule.fallback_foothold``). A backward step to just before a 5 cm
    riser (the stance foot on the step, the map starting 0.23 m behind the target, so no whole foot fits on
    the low ground) goes onto the step next to the stance foot, where ``"cell"`` puts the foot across the
    riser; a foot aimed into a hole too small for it goes to the near rim, where ``"stride"`` goes across
    the hole to the far rim."""
    perception = PerceptionModule(StackConfig(perception=True))
    planner = perception.planner
    pmap = planner.assume_flat((1.1, 0.0), 0.0, radius=3.0)
    hm = pmap.height_map
    X, Y = hm.centers()
    riser = np.where(X < 0.68, np.nan, np.where(X > 1.0, 0.05, 0.0))
    planner._publish(riser, hm.counts, hm.origin, pmap.reach)
    stance, target = np.array([1.2, 0.09, 0.05]), np.array([0.915, -0.01])
    assert len(perception.footprint_candidates(target, 0.0, 0.12, radius=0.2)) == 0
    cell = perception.fallback_foothold(target, 0.0, 0.12, "cell")
    foot = cell[:2] + np.array([[-0.12, 0.0], [0.12, 0.0]])
    assert np.ptp(planner.height(foot)) > 0.04  # heel on the low ground, toe on the step
    fh = perception.fallback_foothold(target, 0.0, 0.12, "shorter", stance_foot=stance)
    assert fh[2] == pytest.approx(0.05, abs=1e-3) and target[0] < fh[0] <= stance[0] + 0.05
    assert len(perception.footprint_candidates(fh[:2], 0.0, 0.12, radius=1e-6)) == 1  # a whole foot
    # a 22 cm hole ahead of the stance foot, the foot aimed into it
    planner.reset()
    pmap = planner.assume_flat((0.6, 0.0), 0.0, radius=3.0)
    hm = pmap.height_map
    X, Y = hm.centers()
    hole = (np.abs(X - 0.61) < 0.11) & (np.abs(Y) < 0.3)
    planner._publish(np.where(hole, -0.05, 0.0), hm.counts, hm.origin, pmap.reach)
    stance, target = np.array([0.2, 0.1, 0.0]), np.array([0.64, -0.01])  # nearer the far rim
    stride = perception.fallback_foothold(target, 0.0, 0.12, "stride", stride_reach=0.4)
    shorter = perception.fallback_foothold(target, 0.0, 0.12, "shorter", stride_reach=0.4, stance_foot=stance)
    assert stride[0] > 0.72 + 0.12 - 1e-9  # across the hole: the whole foot past its far edge
    assert stance[0] - 0.05 <= shorter[0] <= 0.5 - 0.12 + 1e-9  # the near rim, the whole foot before it
    assert abs(shorter[2]) < 1e-3 and abs(stride[2]) < 1e-3
    with pytest.raises(ValueError, match="stance foot"):
        perception.fallback_foothold(target, 0.0, 0.12, "shorter")
    with pytest.raises(ValueError, match="foothold_fallback"):
        StackConfig(foothold_fallback="longer")


def test_perception_map_extent_and_offset_reach_the_planner():
    """``perception_map_extent``/``perception_map_offset`` set the planner's height-map grid; the defaults
    are ``HeightMapConfig``'s, so a default stack maps what a default planner maps."""
    from perception.heightmap import HeightMapConfig

    default = PerceptionModule(StackConfig(perception=True)).planner.config.height_map
    assert default == HeightMapConfig()
    longer = PerceptionModule(StackConfig(perception=True, perception_map_extent=(2.0, 1.2),
                                          perception_map_offset=(0.2, 0.0))).planner.config.height_map
    assert longer.extent == (2.0, 1.2) and longer.offset == (0.2, 0.0) and longer.shape == (60, 100)
    with pytest.raises(ValueError, match="extent"):
        PerceptionModule(StackConfig(perception=True, perception_map_extent=(0.0, 1.2)))


def test_perception_foot_radius_keeps_every_steppable_cell_that_far_from_a_rim():
    """``perception_foot_radius`` is the steppability erosion radius (default ``SteppabilityConfig``'s): on a
    walkway with a 25 cm hole, 5 cm deep, no walkway cell nearer the hole's rim than the radius is
    steppable, and every one farther than the radius and a cell and a half (the Sobel stencil's reach),
    away from the rim and the map's edge, is."""
    from perception.heightmap import SteppabilityConfig

    assert StackConfig().perception_foot_radius == SteppabilityConfig().foot_radius
    for radius in (0.06, 0.10):
        planner = PerceptionModule(StackConfig(perception=True, perception_foot_radius=radius)).planner
        assert planner.config.steppability.foot_radius == radius
        pmap, X, Y, hole = _publish_hole(planner, 0.0)
        hm = pmap.height_map
        steppable = pmap.steppable
        from_rim = np.hypot(np.maximum(np.abs(X - 0.6) - 0.125, 0), np.maximum(np.abs(Y) - 0.125, 0))
        from_edge = np.minimum.reduce([X - X.min(), X.max() - X, Y - Y.min(), Y.max() - Y])
        walkway = ~hole & (from_edge > radius + 1.5 * hm.cell_size)
        assert not steppable[walkway & (from_rim < radius)].any()
        assert steppable[walkway & (from_rim > radius + 1.5 * hm.cell_size)].all()
    with pytest.raises(ValueError, match="perception_foot_radius"):
        StackConfig(perception_foot_radius=-0.01)


def test_foot_fit_keeps_the_cell_fallback_out_of_a_hole_too_small_for_the_foot():
    """``perception_foot_fit``: for a foothold in the middle of a 25 cm hole, 5 cm deep, the cell fallback
    is a walkway cell (z = 0, outside the hole by the terrain's truth), not the hole's floor, whose 13 cm
    of steppable cells hold no 24 cm foot; without it the fallback pins the floor."""
    out = {}
    for fit in (False, True):
        perception = PerceptionModule(StackConfig(perception=True, foothold_footprint=0.12,
                                                  perception_foot_fit=fit))
        planner = perception.planner
        _publish_hole(planner, 0.0)
        want = np.array([0.6, 0.01])
        assert len(perception.footprint_candidates(want, 0.0, 0.12, radius=0.2)) == 0  # the fallback's case
        out[fit] = perception.fallback_foothold(want, 0.0, 0.12, "cell")
    assert out[False][2] == pytest.approx(-0.05)
    in_hole = (abs(out[False][0] - 0.6) < 0.125) and (abs(out[False][1]) < 0.125)
    assert in_hole
    fh = out[True]
    assert fh[2] == pytest.approx(0.0) and max(abs(fh[0] - 0.6), abs(fh[1])) > 0.125 + 0.06 - 1e-9
    with pytest.raises(ValueError, match="foothold_footprint"):
        StackConfig(perception=True, perception_foot_fit=True)


def test_fallback_footprint_finds_the_strip_between_holes_where_the_cell_fallback_takes_a_hole_floor():
    """``foothold_fallback_footprint``: two 5 cm deep holes 26 cm long side by side leave a 22 cm strip
    between them, eroded (gradient stencil and foot disc) to a few centimetres of steppable cells. A foot
    aimed into the right hole finds no margined whole foot (±12 cm along, ±3 cm across) within 0.2 m, so
    the cell fallback pins the nearest steppable centre cell, on the hole's floor, too short once eroded
    for the foot (which lands across the rim); the foot's centre line of ±9 cm fits in the strip and is
    pinned there, on the top. ``fallback_stances`` counts the swings in which no whole foot fitted."""
    from types import SimpleNamespace

    from srbd.stack import ControllerStack

    pinned, fallbacks = {}, {}
    for option in (0.0, 0.09):
        stack = ControllerStack(StackConfig(perception=True, foothold_footprint=0.12,
                                            foothold_height_at_target=True,
                                            foothold_fallback_footprint=option))
        planner = stack.perception.planner
        pmap = planner.assume_flat((0.5, 0.0), 0.0, radius=2.0)
        hm = pmap.height_map
        X, Y = hm.centers()
        along = (X > 0.49) & (X < 0.75)
        holes = along & (((Y > -0.30) & (Y < -0.01)) | ((Y > 0.21) & (Y < 0.50)))
        pmap = planner._publish(np.where(holes, -0.05, 0.0), hm.counts, hm.origin, pmap.reach)
        strip = pmap.steppable & along & (Y > -0.01) & (Y < 0.21)
        assert strip.any() and np.ptp(Y[strip]) < 0.06  # narrower than the margined foot's ±3 cm
        target = np.array([0.62, -0.08, 0.0])
        assert len(stack.perception.footprint_candidates(target[:2], 0.0, 0.12, radius=0.2)) == 0

        def replan(footholds=None, regions=None, option=option):
            pinned.setdefault(option, np.array(footholds)[0])  # the first swing's pin
            return SimpleNamespace(ok=True)

        for swing_start in (1.0, 1.0, 1.35):  # two checks in one swing, one in the next
            stack.gait.fsm.swing_start = swing_start
            stack._perceive_foothold(replan, "left", np.array([0.3, 0.2, 0.0]),
                                     SimpleNamespace(swing_target=target, cost=1.0), 0.0)
        stack.gait.fsm.swing_start = 1.7  # a foothold on the open top: no fallback
        stack._perceive_foothold(replan, "left", np.array([0.3, 0.2, 0.0]),
                                 SimpleNamespace(swing_target=np.array([0.2, -0.6, 0.0]), cost=1.0), 0.0)
        fallbacks[option] = stack.fallback_stances
    assert fallbacks == {0.0: 2, 0.09: 2}  # the swings in which no whole foot fitted within 0.2 m
    cell, line = pinned[0.0], pinned[0.09]
    assert cell[2] == pytest.approx(-0.05, abs=1e-3) and -0.30 < cell[1] < -0.01  # the right hole's floor
    assert line[2] == pytest.approx(0.0, abs=1e-3) and -0.01 + 0.06 <= line[1] <= 0.21 - 0.06 + 1e-9
    assert 0.49 < line[0] < 0.75 and np.hypot(*(line[:2] - target[:2])) <= 0.2 + 1e-9
    feet = line[:2] + np.linspace(-0.09, 0.09, 7)[:, None] * np.array([1.0, 0.0])
    assert stack.perception.planner.is_steppable(feet).all()  # the whole centre line on steppable cells
    with pytest.raises(ValueError, match="foothold_fallback_footprint"):
        StackConfig(foothold_footprint=0.12, foothold_fallback_footprint=0.15)
    with pytest.raises(ValueError, match="foothold_fallback_footprint"):
        StackConfig(foothold_fallback_footprint=-0.1)


def _two_holes_pin(**config):
    """The fallback scene of the level and region tests: two 5 cm deep holes 24 cm long (x 0.20-0.44 and
    0.74-0.98 m), one behind the other with a 30 cm gap, |y| < 0.25 m, and a left foot aimed at (0.40, 0)
    inside the first, where no margined whole foot fits within 0.2 m. Returns the foothold (3,) the
    stack pins with ``StackConfig(perception=True, foothold_footprint=0.12, foothold_height_at_target=True,
    **config)``, its stack and the published map."""
    from types import SimpleNamespace

    from srbd.stack import ControllerStack

    stack = ControllerStack(StackConfig(perception=True, foothold_footprint=0.12,
                                        foothold_height_at_target=True, **config))
    planner = stack.perception.planner
    pmap = planner.assume_flat((0.5, 0.0), 0.0, radius=2.0)
    hm = pmap.height_map
    X, Y = hm.centers()
    holes = (((X > 0.20) & (X < 0.44)) | ((X > 0.74) & (X < 0.98))) & (np.abs(Y) < 0.25)
    pmap = planner._publish(np.where(holes, -0.05, 0.0), hm.counts, hm.origin, pmap.reach)
    target = np.array([0.40, 0.0, 0.0])
    assert len(stack.perception.footprint_candidates(target[:2], 0.0, 0.12, radius=0.2)) == 0
    replan, pinned = _recording_replan()
    stack._perceive_foothold(replan, "left", np.array([0.3, 0.2, 0.0]),
                             SimpleNamespace(swing_target=target, cost=1.0), 0.0)
    return pinned[-1], stack, pmap


def test_level_fallback_pins_the_top_between_holes_where_the_foot_rests_on_toe_and_heel():
    """``foothold_fallback="level"``: two 5 cm deep holes 24 cm long, one behind the other with a 30 cm gap,
    wide across. A foot aimed into the first finds no margined whole foot within 0.2 m and no steppable
    centre line of ±9 cm (the gap, eroded by the foot disc, is 14 cm of steppable cells), so the cell
    fallback, alone or after the centre-line search, pins the hole's floor, where the 18 cm foot (toe to
    heel) coming down meets the rim; ``"support"`` takes the top next to the rim, with the heel over the
    hole. The level fallback pins the gap, where the ground truth under toe and heel is the top; with a
    line of ±11 cm, which the 24 cm floor holds, it pins the floor."""
    pinned, truth = {}, {}
    target = np.array([0.40, 0.0, 0.0])  # _two_holes_pin's
    cases = (("cell", 0.0, 0.14), ("cell", 0.09, 0.14), ("support", 0.0, 0.14), ("level", 0.0, 0.14),
             ("level", 0.0, 0.11))
    for kind, line, level_line in cases:
        key = (kind, line, level_line)
        pinned[key], _, _ = _two_holes_pin(foothold_fallback=kind, foothold_fallback_footprint=line,
                                           foothold_level_footprint=level_line)
        toe_heel = pinned[key][0] + np.array([-0.09, 0.09])
        in_hole = ((toe_heel > 0.20) & (toe_heel < 0.44)) | ((toe_heel > 0.74) & (toe_heel < 0.98))
        truth[key] = np.where(in_hole, -0.05, 0.0)  # the ground under toe and heel
    for key in (("cell", 0.0, 0.14), ("cell", 0.09, 0.14), ("level", 0.0, 0.11)):
        assert pinned[key][2] == pytest.approx(-0.05, abs=1e-3) and 0.20 < pinned[key][0] < 0.44
    assert pinned[("support", 0.0, 0.14)][2] == pytest.approx(0.0, abs=1e-3)
    assert truth[("support", 0.0, 0.14)].min() < 0
    level = pinned[("level", 0.0, 0.14)]
    assert level[2] == pytest.approx(0.0, abs=1e-3) and np.all(truth[("level", 0.0, 0.14)] == 0.0)
    assert 0.44 < level[0] < 0.74 and np.hypot(*(level[:2] - target[:2])) <= 0.2 + 1e-9
    with pytest.raises(ValueError, match="foothold_level_footprint"):
        StackConfig(foothold_level_footprint=0.0)
    with pytest.raises(ValueError, match="'level'"):
        StackConfig(foothold_fallback="top")


def test_region_fallback_takes_the_top_by_the_rim_where_the_cell_fallback_takes_a_floor_too_small():
    """``foothold_fallback="region"``: the scene of the level test (two 5 cm deep holes 24 cm long, a 30 cm
    gap, wide across). A foot aimed into the first finds no margined whole foot within 0.2 m; the cell
    fallback pins the hole's floor, which holds no ±9 cm foot along the heading, so the region fallback pins
    the nearest steppable cell of the top instead: on the top's height, outside both holes, on a steppable
    cell, and no farther from the MPC's foothold than the planner's 0.3 m reach."""
    from perception.heightmap import foot_holding_regions

    target = np.array([0.40, 0.0, 0.0])  # _two_holes_pin's
    cell, _, _ = _two_holes_pin(foothold_fallback="cell")
    region, stack, pmap = _two_holes_pin(foothold_fallback="region")
    planner = stack.perception.planner
    assert cell[2] == pytest.approx(-0.05, abs=1e-3) and 0.20 < cell[0] < 0.44
    assert region[2] == pytest.approx(0.0, abs=1e-3) and 0.44 < region[0] < 0.74  # the gap
    assert not (0.20 < region[0] < 0.44 or 0.74 < region[0] < 0.98)
    assert bool(planner.is_steppable(region[None, :2])[0])
    assert np.hypot(*(region[:2] - target[:2])) <= 0.3 + 1e-9
    # the floor cells are steppable but lie in no region that holds the foot: the reason it is skipped
    iy, ix, _ = pmap.height_map.cell_index(cell[None, :2])
    held = foot_holding_regions(pmap.steppable, 0.09, 0.03, 0.0, pmap.height_map.cell_size)
    assert pmap.steppable[iy[0], ix[0]] and not held[iy[0], ix[0]]
    with pytest.raises(ValueError, match="foothold_region_footprint"):
        StackConfig(foothold_region_footprint=0.0)


def test_swing_target_from_map_aims_a_foothold_inside_a_hole_at_the_holes_floor():
    """``swing_target_from_map``: a followed plan's foothold inside a 5 cm deep hole at the top's height (the
    MPC's own foothold after a failed pinned re-plan) is aimed at the map's floor; one on the top, or within
    1 cm of the map, is left as it is; each swing counts once."""
    from types import SimpleNamespace

    from srbd.stack import ControllerStack

    targets = {}
    for on in (False, True):
        stack = ControllerStack(StackConfig(perception=True, swing_target_from_map=on))
        planner = stack.perception.planner
        pmap = planner.assume_flat((0.5, 0.0), 0.0, radius=2.0)
        hm = pmap.height_map
        X, Y = hm.centers()
        hole = (np.abs(X - 0.6) < 0.125) & (np.abs(Y) < 0.125)
        planner._publish(np.where(hole, -0.05, 0.0), hm.counts, hm.origin, pmap.reach)
        in_hole = stack._swing_target_of(SimpleNamespace(swing_target=np.array([0.6, 0.02, 0.0])))
        again = stack._swing_target_of(SimpleNamespace(swing_target=np.array([0.61, 0.0, 0.0])))
        on_top = stack._swing_target_of(SimpleNamespace(swing_target=np.array([0.2, 0.0, 0.006])))
        targets[on] = (in_hole, again, on_top, stack.swing_heights_from_map)
    assert targets[False][0][2] == 0.0 and targets[False][3] == 0
    assert targets[True][0][2] == pytest.approx(-0.05, abs=1e-6)
    assert targets[True][1][2] == pytest.approx(-0.05, abs=1e-6)
    np.testing.assert_array_equal(targets[True][0][:2], [0.6, 0.02])  # only the height changes
    assert targets[True][2][2] == 0.006  # within 1 cm of the map: kept
    assert targets[True][3] == 1  # one swing
