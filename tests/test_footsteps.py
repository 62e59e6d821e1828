"""perception.footsteps: the masks against brute force, the DP plan against enumeration of every sequence."""

import itertools

import numpy as np
import pytest

from perception.footsteps import FootstepPlannerConfig, footstep_masks, plan_footsteps
from perception.heightmap import HeightMap
from perception.planner import PlannerMap
from perception.regions import safe_centre_mask

CELL = 0.02


def _map(heights: np.ndarray, steppable: np.ndarray) -> PlannerMap:
    hm = HeightMap(heights, np.isfinite(heights).astype(np.int64), np.array([0.0, -0.6]), CELL)
    return PlannerMap(hm, heights, steppable, np.zeros_like(heights), (-1.0, 1.0), None, None)


def _grid():
    ny, nx = 60, 80
    x = (np.arange(nx) + 0.5) * CELL
    y = -0.6 + (np.arange(ny) + 0.5) * CELL
    return np.meshgrid(x, y)


def _potholes(unseen_from: float = 10.0):
    """1.6 x 1.2 m: a 0.25 m hole 5 cm deep at (0.6, -0.1), its rim (4 cm) not steppable; unseen (NaN)
    beyond x = ``unseen_from``."""
    X, Y = _grid()
    hole = (np.abs(X - 0.6) < 0.125) & (np.abs(Y + 0.1) < 0.125)
    h = np.where(hole, -0.05, 0.0)
    floor = (np.abs(X - 0.6) < 0.085) & (np.abs(Y + 0.1) < 0.085)
    steppable = ~hole | floor
    unseen = X > unseen_from
    h = np.where(unseen, np.nan, h)
    steppable &= ~unseen
    return _map(h, steppable)


def _brute_possible(pmap, half_length, half_width, tol=0.01):
    hm = pmap.height_map
    X, Y = hm.centers()
    out = np.zeros(hm.shape, bool)
    known = np.isfinite(hm.heights)
    for iy in range(hm.shape[0]):
        for ix in range(hm.shape[1]):
            cover = (np.abs(X - X[iy, ix]) <= half_length + CELL / 2 + 1e-9) & (
                np.abs(Y - Y[iy, ix]) <= half_width + CELL / 2 + 1e-9)
            seen = cover & known
            if not pmap.steppable[seen].all():
                continue
            out[iy, ix] = not seen.any() or np.ptp(hm.heights[seen]) < tol
    return out


def test_masks_safe_is_the_safe_centre_mask_and_possible_ignores_unseen_cells():
    pmap = _potholes(unseen_from=1.2)
    safe, possible = footstep_masks(pmap, 0.1, 0.03)
    np.testing.assert_array_equal(safe, safe_centre_mask(pmap, 0.1, 0.03))
    np.testing.assert_array_equal(possible, _brute_possible(pmap, 0.1, 0.03))
    X, _ = _grid()
    assert possible[X > 1.35].all() and not safe[X > 1.1].any()  # the unseen part: possible, never safe
    assert not possible[30 - 5, 30]  # (0.61, -0.09): the hole's middle, a foot would touch its rim


def _plan_cost(pmap, safe, possible, start, side, nominal, cfg, seq, previous=None):
    """The objective restated: node, edge, status and step-box costs of one sequence."""
    along, left = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    iy, ix, inside = pmap.height_map.cell_index(np.asarray(seq))
    cost = 0.0
    prev, prev_nom = start, start
    for k, p in enumerate(seq):
        if not inside[k]:
            status = 1
        else:
            status = 0 if safe[iy[k], ix[k]] else 1 if possible[iy[k], ix[k]] else 2
        cost += cfg.nominal_weight * np.sum((p - nominal[k]) ** 2) + [0.0, cfg.unknown_cost,
                                                                      cfg.blocked_cost][status]
        if k == 0 and previous is not None:
            cost += cfg.previous_weight * np.sum((p - previous) ** 2)
        d = p - prev
        s = side if k % 2 == 0 else -side
        if not (cfg.min_width <= s * d @ left <= cfg.max_width
                and cfg.min_along <= d @ along <= cfg.max_along):
            cost += cfg.box_cost
        cost += cfg.step_weight * np.sum((d - (nominal[k] - prev_nom)) ** 2)
        prev, prev_nom = p, nominal[k]
    return cost


@pytest.mark.parametrize("previous", [None, (0.40, -0.05)])
def test_plan_is_the_optimum_over_every_sequence(previous):
    pmap = _potholes(unseen_from=0.85)
    safe, possible = footstep_masks(pmap, 0.1, 0.03)
    cfg = FootstepPlannerConfig(radius=0.09, spacing=0.045, unknown_cost=0.01)
    start = np.array([0.2, 0.1])  # left stance foot; the right foot's toe would touch the hole's rim
    nominal = np.array([[0.40, -0.1], [0.6, 0.1], [0.8, -0.1]])
    plan = plan_footsteps(pmap, safe, possible, start, -1, nominal, 0.0, cfg, previous)
    g = np.arange(-2, 3) * cfg.spacing
    offsets = [o for o in itertools.product(g, g) if np.hypot(*o) <= cfg.radius + 1e-9]
    prev = None if previous is None else np.asarray(previous)
    best, best_seq = np.inf, None
    for combo in itertools.product(offsets, repeat=3):
        seq = nominal + np.array(combo)
        c = _plan_cost(pmap, safe, possible, start, -1, nominal, cfg, seq, prev)
        if c < best:
            best, best_seq = c, seq
    assert plan.feasible and np.isfinite(best)
    assert plan.cost == pytest.approx(best, abs=1e-12)
    np.testing.assert_allclose(plan.footholds, best_seq, atol=1e-12)
    assert plan.status[0] == 0  # the hole is avoided ...
    assert plan.status[2] == 1  # ... and the last step lies beyond what was seen


def test_plan_keeps_safe_nominal_footholds_and_steps_round_a_hole():
    pmap = _potholes()
    safe, possible = footstep_masks(pmap, 0.1, 0.03)
    start = np.array([0.1, 0.1])
    clear = np.array([[0.25, -0.1], [0.42, 0.1], [0.6, -0.3], [0.77, 0.1]])  # right, left, right, left
    plan = plan_footsteps(pmap, safe, possible, start, -1, clear, 0.0)
    assert plan.safe and plan.cost == pytest.approx(0.0, abs=1e-12)  # beside the hole: kept as they are
    np.testing.assert_allclose(plan.footholds, clear, atol=1e-12)
    blocked = np.array([[0.25, -0.1], [0.42, 0.1], [0.6, -0.1], [0.77, 0.1]])
    plan = plan_footsteps(pmap, safe, possible, start, -1, blocked, 0.0)
    assert not safe[pmap.height_map.cell_index(blocked[2:3])[:2]][0] and plan.safe
    # the hole is passed on its left, the feet shifted over two steps (the left one before the hole ahead)
    assert plan.footholds[2, 1] > 0.06 and plan.footholds[1, 1] > blocked[1, 1] + 0.05
    cfg = FootstepPlannerConfig()
    steps = np.diff(np.vstack([start, plan.footholds]), axis=0)
    sides = np.array([-1, 1, -1, 1])
    assert np.all(sides * steps[:, 1] >= cfg.min_width - 1e-9)
    assert np.all((steps[:, 0] >= cfg.min_along) & (steps[:, 0] <= cfg.max_along))
    # a clear map: exactly the nominal footholds, at no cost
    flat = _map(np.zeros((60, 80)), np.ones((60, 80), bool))
    s, p = footstep_masks(flat, 0.1, 0.03)
    plan = plan_footsteps(flat, s, p, start, -1, clear, 0.0)
    np.testing.assert_allclose(plan.footholds, clear, atol=1e-12)
    assert plan.cost == pytest.approx(0.0, abs=1e-12) and plan.safe


def test_a_step_outside_the_box_pays_the_box_cost_and_keeps_to_safe_cells():
    flat = _map(np.zeros((60, 80)), np.ones((60, 80), bool))
    s, p = footstep_masks(flat, 0.1, 0.03)
    crossed = np.array([[0.3, 0.2]])  # the right foot 10 cm left of the left stance foot
    cfg = FootstepPlannerConfig(radius=0.05)
    plan = plan_footsteps(flat, s, p, [0.1, 0.1], -1, crossed, 0.0, cfg)
    assert not plan.feasible and not plan.safe and not plan.in_box[0]
    assert plan.cost == pytest.approx(cfg.box_cost)
    np.testing.assert_allclose(plan.footholds, crossed, atol=1e-12)
    # a capture step 0.7 m out onto the hole: outside the box either way, it goes to the nearest safe cell
    pmap = _potholes()
    safe, possible = footstep_masks(pmap, 0.1, 0.03)
    plan = plan_footsteps(pmap, safe, possible, [0.6, 0.55], -1, [[0.6, -0.1]], 0.0, cfg)
    assert not plan.feasible and plan.status[0] == 2  # within 5 cm there is no safe cell
    narrow = FootstepPlannerConfig(max_width=0.3)  # a 0.3 m wide step would be beyond the radius
    plan = plan_footsteps(pmap, safe, possible, [0.6, 0.55], -1, [[0.6, -0.1]], 0.0, narrow)
    assert not plan.feasible and plan.status[0] == 0
    # the nearest safe centre: the hole's edge (y = 0.025 or -0.225) plus the foot's 4 cm and a grid step
    x, y = plan.footholds[0]
    assert x == pytest.approx(0.6) and abs(y + 0.1) == pytest.approx(0.175)


def test_bad_input_raises():
    flat = _map(np.zeros((60, 80)), np.ones((60, 80), bool))
    s, p = footstep_masks(flat, 0.1, 0.03)
    with pytest.raises(ValueError, match="finite"):
        plan_footsteps(flat, s, p, [0.1, np.nan], -1, [[0.3, -0.1]])
    with pytest.raises(ValueError, match="first_side"):
        plan_footsteps(flat, s, p, [0.1, 0.1], 0, [[0.3, -0.1]])
    with pytest.raises(ValueError):
        FootstepPlannerConfig(spacing=0.0)
    with pytest.raises(ValueError):
        FootstepPlannerConfig(min_width=0.6)
