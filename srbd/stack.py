"""The controller composition (DESIGN §1): gait schedule -> perception -> MPC -> OSC, estimator every tick.

Parts, each with ``reset()`` and ``update(t, ...)`` taking the *sim* time ``t`` (the injected clock; nothing
reads a wall clock except the timers that measure cost), so a run is deterministic for a configuration:

* :class:`GaitScheduler`: start-up (stand in double support for ``standing_time``, then shift the CoM over
  the first stance foot for ``weight_shift_time``: a smooth ramp over its first half, then a hold so the
  CoM settles), then the stance FSM (``ocp.osc_stance.StanceFSM``) of
  alternating single stance with the MPC's ``mode_duration``: touchdown from the measured normal force
  (``use_contact``) or on the schedule only (a planned-wrong switch, Fig. 6).
* :class:`PerceptionModule`: every ``1/perception_rate`` s a depth image -> ``perception.FootholdPlanner``;
  the MPC's next foothold is queried (moved to the nearest steppable cell when needed, pinned in the MPC)
  and the ground height of every planned foothold comes from the map. Off: flat ground at the stance foot.
* :class:`MpcModule`: ``ocp.SrbdMpc`` every ``1/mpc_rate`` s and at every stance switch; the plan's input is
  held between solves (``MpcSolution.input_at``).
* :class:`ResidualModule`: dense and sparse ``estimation.ResidualEstimator`` fed every single-stance tick
  with ``(x, r, u, ẋ)`` and the nominal ``(A, B, b)`` of the active (planned) stance; ``u`` is the measured
  stance-foot contact force and its moment about the foot centre ``r`` (from the centre of pressure:
  ``(cop − r) × f``, rows y, z; the free twisting moment is not in the sim's readout). The estimate of
  ``residual_structure`` enters the MPC when ``residuals`` is on.
* :class:`ControllerStack`: composes them and builds the ``ocp.osc.LowLevelPlan`` for the OSC.

The closed loop (``srbd.closed_loop.run_closed_loop``) calls ``stack.update(t, obs) -> tau`` before the sim
step and ``stack.observe(t, obs, xdot, contacts)`` after it (the estimator needs ``ẋ`` over the tick).
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from ocp.config import MpcConfig

STRUCTURES = ("dense", "sparse")
IMPACT_HANDLING = ("none", "downweight", "skip")
STANCE_FORCE = ("jacobian", "track", "none")
LINEARIZATION = ("nominal", "reference")
MODE_CODE = {"double": 0, "left": 1, "right": -1}
FOOT_HALF_WIDTH = 0.03  # m: the whole-foot checks' half width across the heading (the foot is a line)
REACH_ACTIVE = 0.005  # m: a reach-box face this close to the planned foothold counts as active


def _within_y(y, bounds, tol: float) -> np.ndarray:
    """(n,) bool: which y values (n,) (m) lie within ``bounds`` (lo, hi) (m), ``tol`` (m) either way."""
    y = np.asarray(y, float)
    return (y >= bounds[0] - tol) & (y <= bounds[1] + tol)


def _nominal_mpc() -> MpcConfig:
    return MpcConfig()


@dataclass(frozen=True)
class StackConfig:
    """Every setting of the controller stack (SI units), validated; saved with every result.

    Command: ``speed`` (m/s, world x), ``lateral_speed`` (m/s, world y).
    MPC: ``mpc`` (``ocp.MpcConfig``: horizon, weights, gait ``mode_duration``), ``mpc_rate`` (Hz, >= 30),
    ``solver`` ("clarabel"/"osqp"), ``model_variant`` ("report"/"full": the SRBD whose linearization the MPC
    uses), ``linearization`` ("nominal": the report's static standing point per stance; "reference": re-
    linearized at every solve about the current state, stance foot and weight-supporting force, passed to
    the MPC as an extra residual ``(A_ref − A, B_ref − B, b_ref − b)``).
    Residuals: ``residuals`` (feed the estimate to the MPC), ``residual_structure`` ("dense"/"sparse"),
    ``window`` (samples, at the sim rate), ``ridge`` (λ), ``impact_handling`` ("none"/"downweight"/"skip",
    ``estimation.ResidualEstimator``), ``per_stance`` (one estimator per stance mode, the MPC gets the
    current and the next mode's), ``residual_gain`` (scales the residual given to the MPC; 1 = as
    estimated), ``residual_use`` ("affine": the report, ``(Â, B̂, b̂)`` enter every knot's dynamics;
    "offset": only the residual evaluated at the latest sample, ``Â[x;r] + B̂u + b̂``, as a constant ``b̂``
    over the horizon — the local fit is not extrapolated along the plan), ``offset_at_switch`` (with
    "offset", the first solve after a stance switch: "last_sample" the residual at the old stance's last
    sample, an extrapolation; "none" no residual for that solve; "hold" the offset of the last solve before
    the switch, fitted and evaluated within the old stance; "stride" the offset of the first within-stance
    solve of the same foot's previous stance, a stride earlier at about the same phase; see
    ``ResidualModule.residuals_for_mpc``).
    ``touchdown_force_ramp`` (s; 0 = off, the report): for that long after each stance switch the force sent
    to the OSC moves linearly from the new stance foot's measured contact force at the switch to the MPC's
    planned force, and the planned moment from zero: a bumpless hand-over for the OSC's force objective.
    In this sim the load moves to the new foot within one 0.5 ms tick (flat ground, 0.5 m/s: its force reads
    0.02 times its stance median one tick before the switch and 1.03 times at it), so the measured force is
    the touchdown's, not a small one.
    Perception: ``perception`` on/off, ``perception_rate`` (Hz), ``perception_self_filter`` (drop the
    robot's own legs from the depth points: spheres along each tarsus and foot), ``perception_map_extent``
    and ``perception_map_offset`` (m, x and y: the height map's size and its centre's offset from the body
    in the heading frame, ``perception.heightmap.HeightMapConfig``; the default keeps 0.4 m behind the
    body, too little for a whole foot a backward step away: ``WALK_TERRAIN`` keeps 0.8 m),
    ``perception_foot_fit`` (only cells under a whole foot, ``foothold_footprint`` along and ±3 cm across,
    that fits on the steppable region at one of four headings stay steppable: a pothole's floor too small
    for the foot is then not a fallback foothold; ``perception.heightmap.foot_fit_mask``),
    ``perception_foot_radius`` (m: the steppable region is eroded by a disc of this radius, so every
    steppable cell is at least this far from a rim, a hazard or the map's edge;
    ``perception.heightmap.SteppabilityConfig.foot_radius``, whose default it is).
    Start-up: ``standing_time`` (s of double-support standing), ``weight_shift_time`` (s moving the CoM over
    the first stance foot), ``shift_fraction`` (0: stay at the middle, 1: over the foot), ``first_stance``.
    Low level: ``stance_force`` ("jacobian": the report's ``τ = −Jᵀf`` on the stance leg; "track": force
    objective in the OSC; "none"), ``w_force``, ``osc_friction`` (the OSC's friction coefficient: its
    inscribed pyramid bounds each contact point's |f_x|, |f_y| by ``osc_friction``/√2 · f_z; the default 0.6
    against the MPC's cone of 0.7 and the simulated 1.0; ``WALK_TERRAIN`` sets 0.9), ``com_tracking`` (the
    OSC also tracks the MPC's planned CoM along the heading in single stance; off = the report: orientation,
    CoM height and swing foot only),
    ``height_from_plan`` (the OSC's CoM height target is the MPC plan's CoM height now instead of the stance
    foot height + the nominal height, which steps by the terrain step at a stance switch),
    ``swing_height`` (m), ``swing_apex_above_higher`` (the apex is ``swing_height`` above the higher of the
    lift-off and touchdown heights, not above their mean: clears a step up), ``swing_step_profile`` (the
    swing's vertical blend in the first half of the swing up a step, in the second half down one:
    ``ocp.osc.swing_trajectory``), ``foothold_height_at_target``
    (perception: the swing target's ground height is the map's at the MPC's optimized foothold, re-planned
    with it pinned when it differs by > 5 mm from the height the MPC used, which was queried at the
    nominal foothold; off: only a foothold on a not-steppable cell is re-planned), ``foothold_footprint``
    (m, perception: > 0 checks the whole foot, this half-length along the heading and ±3 cm across, for
    steppable and level (< 1 cm) cells and moves the foothold to the nearest such point within 0.2 m: a foot
    centre on a steppable cell 4 cm past a step edge otherwise lands with its heel on the edge; 0 = only
    the centre's cell), ``foothold_search_radius`` (m: how far from the MPC's foothold that search
    looks before falling back to the nearest steppable centre cell, e.g. a pothole's floor too small for
    the foot), ``foothold_fallback_radius`` (m: > ``foothold_search_radius`` searches again this far for a
    whole-foot foothold before that fallback; 0 = off), ``foothold_fallback_footprint`` (m: > 0, at most
    ``foothold_footprint``: when no whole foot fits, searches the same radius again for the foot's centre
    line alone, this half-length along the heading and nothing across (the map's steppable cells are already
    eroded by the foot radius), e.g. the foot's own 0.09 m, before that fallback: between clustered holes
    the nearest steppable centre cell is often a hole floor too short for the margined foot, where the real
    foot lands across the rim, while a strip between the holes holds the foot; 0 = off),
    ``foothold_fallback`` (``"cell"``: that nearest
    steppable centre cell; ``"support"``: the foothold within the search radius with the most of the foot on
    level steppable cells, ``PerceptionModule.footprint_best_support``; ``"stride"``: first a whole-foot
    foothold a longer or shorter step away, within ``foothold_stride_reach`` m along the heading and 4 cm
    across, then the nearest cell; ``"shorter"``: as ``"stride"``, but only a shorter step, no farther along
    the heading from the stance foot than the MPC's: at a riser next to the stance foot, never across a
    hole; ``"level"``: the nearest point within the search radius whose centre cell is steppable and
    whose foot line, ``foothold_level_footprint`` m either way along the heading, lies on mapped ground level
    (1 cm) with it, steppable or not: toe and heel rest at the centre's height, and no higher ground, a hole's
    rim, stops the foot short of it, as it does a foot aimed at a hole's floor; then the nearest cell;
    ``"region"``: the nearest steppable centre cell in a steppable region that holds a whole foot
    (``foothold_region_footprint`` m either way along the heading, ±3 cm across) somewhere,
    ``perception.heightmap.foot_holding_regions``: the nearest cell, except that a hole's floor too small
    for the foot is never taken, so the foot goes to the top by the rim, where it lands anyway;
    ``WALK_TERRAIN`` sets it: on fresh potholes seeds 570-649 12 footholds off steppable cells against 25,
    4 runs fell or left the walkway against 6, ``docs/potholes.md``),
    ``foothold_region_footprint`` (m, > 0: that half-length, the foot's toe-heel 0.09 m),
    ``foothold_corridor`` (m, >= 0; 0 = off): foot centres stay within this of the reference path's centre
    line (its y before the lane offset): in an MPC step whose free plan steps beyond it the free footholds
    are bounded in y to it (a linear bound in the QP, so the plan itself steps inside; not the pinned ones;
    if no plan keeps to it, the CoM near or past its edge, the free plan is kept) and perception's
    candidates and fallback outside it are dropped (the walkway as the route's corridor: a stagger round a
    hole otherwise ends on the lower ground beside a potholes walkway, which the map rightly calls
    steppable; off: on the two exits it was tried on it took the capture step away, one fell and one
    staggered 4 m off, ``docs/potholes.md``),
    ``foothold_level_footprint`` (m, > 0: that half-length; 0.14 = the foot's toe-heel half-length 0.09 m
    and 5 cm for the swing's descent: a 25 cm hole's floor holds a line of ±11 cm, but a foot coming down
    into it meets the rim), ``foothold_min_width`` (m,
    perception: a moved foothold keeps at least this lateral distance, across the heading, on its own side
    of the stance foot; 0 = any side: the nearest safe cell
    next to a hole was often beside or across the stance foot, where the pinned re-plan is infeasible),
    ``foothold_inward_weight`` (perception with ``foothold_footprint``: the whole-foot candidates are
    ranked by their distance from the MPC's foothold with its part towards the stance foot, across the
    heading, counted this many times: a foot moved inward, under the CoM, can no longer stop the CoM's
    sideways swing, one moved outward or along the heading still can; 1 = the nearest),
    ``foothold_outward_weight`` (the same for the part away from the stance foot: a foot moved outward
    makes a wider step, which throws the CoM back the other way; on potholes seed 254 two such moves,
    0.16 and 0.12 m, made steps 0.49 and 0.86 m wide, the start of the stagger off the walkway; 1 = the
    nearest; ``WALK_TERRAIN`` sets both to 2, so a move along the heading wins more often),
    ``foothold_capture`` (perception with ``foothold_footprint``: the whole-foot candidates that land
    outward of the lateral capture point predicted at touchdown, by at least the lesser of
    ``foothold_capture_margin`` (m) and the MPC's own foothold's margin, come first, in their order: a foot
    landing inward of it cannot stop the CoM's sideways motion, which then carries the CoM past the new
    stance foot; on potholes seed 389 perception moved a foot 0.1-0.2 m inward out of a hole, 3 cm beside
    a CoM moving that way at 0.38 m/s, and the robot staggered off the walkway. The prediction is the
    linear inverted pendulum's about the stance foot's line: ξ(t) = s + (ξ₀ − s) e^{ω t}, ξ₀ = p + v/ω,
    ω = √(g / (z − z_s)), from the measured CoM over the plan's time to touchdown; when none within
    ``foothold_search_radius`` lands outward of it, ``foothold_capture_radius`` (m, if larger) is searched
    for one that does; off here, a terrain default with the bound below since the forty-first session;
    alone with a 0.3 m radius, on 160 potholes seeds 1 run fell or left the walkway
    against the defaults' 3, not established, and on seed 259 the wider search took a foothold at the
    edge of the MPC's reach box, whose pinned re-plan failed on every other solve);
    ``foothold_capture_max_margin`` (m, inf = no bound) keeps the candidates landing further than this
    outward of the capture point out of the first part, so a far outward one (259's was 0.38 m) is not
    taken before the nearest; the MPC's own foothold too, so the bound also shortens the MPC's own wide
    steps when a candidate within it is safe; with 0.2 m and the 0.3 m search on fresh potholes seeds
    1025-1126, 1 run fell (1082) against the defaults' 2 that left the walkway, and 2 runs came far off
    their lane against 12, paired p = 0.013; off: a fall where the defaults had none; on 1082 the
    whole-foot candidates nearest a left foothold aimed into a hole lay 0.20-0.22 m outward, just past the
    bound, so a candidate 15 cm shorter was pinned for 2 cm less width, the CoM passed the foot at touchdown
    and ran forward at 1.2 m/s), ``foothold_capture_bound_nearest`` (false: the first candidate in their
    order, the one taken without capture, is not held to the bound, which then only keeps the search from
    going further outward than it; with the 0.2 m bound and the 0.3 m search a terrain default in
    ``WALK_TERRAIN`` since the forty-first session: on fresh potholes seeds 1127-1214 1 run fell or left
    against 3, paired p = 0.63), ``foothold_capture_max_along`` (m, inf = no bound: a candidate further
    than this along the heading, either way, from the MPC's foothold is not put first, so the wider capture
    search widens the step, not lengthens it; on potholes seed 1215 the 0.3 m search put a right foot 0.30 m
    ahead of a foothold in a hole, 0.48 m ahead of the stance foot, the CoM stopped short of it, the next
    left step went 0.9 m back, and the robot staggered off the walkway and fell; off: with 0.2 m, on 17
    development seeds 9 fell or left against the default's 4), ``foothold_capture_wider_sagittal`` (the
    wider capture search only among the feet behind the capture point along the heading by the lesser of
    ``foothold_sagittal_margin`` and the MPC foothold's margin, the rule of ``foothold_sagittal_capture``;
    off: on the same 17 seeds 4 fell or left against 4, 1215 walks, 578 leaves; with
    ``foothold_sagittal_capture`` as well 2 of 18 development seeds against 5, then on fresh potholes seeds
    1305-1350 0 of 46 against 0, backward steps 8 against 22, 3 footholds off steppable cells against 0),
    ``foothold_sagittal_capture`` (perception with ``foothold_footprint``: the same along the heading; the
    whole-foot candidates at least the lesser of ``foothold_sagittal_margin`` (m) and the MPC foothold's
    margin behind the capture point predicted at touchdown come first, in their order: a foot moved to or
    beyond it stops the CoM short of the foot, and the next step has to go backwards; on potholes seed 578
    perception moved a foot 0.18 m forward out of a hole, onto the capture point, the robot stopped, stepped
    0.5 m back, and staggered off the walkway; the MPC's own foothold, when safe, is never moved; off: on
    fresh potholes seeds 838-871 it cut the backward steps (> 0.3 m) from 12 to 3 but 3 of 34 runs fell or
    left the walkway against the defaults' 1),
    ``foothold_retries`` (perception: when the re-plan pinned to a moved foothold is infeasible, try up to
    this many further candidates, each > 5 cm from the ones tried; 0 = keep the unpinned plan),
    ``foothold_cost_gate`` (perception with ``foothold_footprint``; > 1: a feasible pinned re-plan whose
    full cost is more than this many times the free plan's is not taken at once: up to
    ``foothold_gate_tries`` further candidates, each > 5 cm from the ones tried, are re-planned in the order
    of their distance, the first within the gate is taken, else the cheapest; a pin beside the stance foot
    or across the CoM's path costs the MPC 100-1000 times its free plan, a plan the robot does not follow;
    with ``pin_reach_slack`` the first gated pin is also re-planned with the soft reach box, taken if it is
    the cheapest; 0 = off, the nearest feasible pin),
    ``foothold_region`` (m, perception with ``foothold_footprint`` > 0: > 0 gives the MPC, instead of one
    pinned safe point, a box of safe foot centres (``perception.regions``) of at most this half-size about
    the nearest safe cell, inside which it optimizes the foothold; 0 = the pinned point),
    ``foothold_region_choice`` (with ``foothold_region``: also the nearest safe boxes ahead, behind, left and
    right of the MPC's foothold, one QP each, the lowest MPC cost wins),
    ``footstep_plan`` (perception with ``foothold_footprint`` > 0: the next this many footholds planned
    jointly on the map, ``perception.footsteps``, near the MPC's own footholds (extrapolated a stride per
    step past the horizon), and the first ``footstep_pins`` of them pinned in the MPC; replaces the
    one-foothold repair; 0 = off), ``footstep_radius`` (m: the candidate grid's radius round each nominal
    foothold), ``footstep_nominal`` (``"mpc"``: the nominal footholds are the MPC's own over its horizon;
    ``"stride"``: only its first, the later ones a stride on from the stance and first footholds),
    ``footstep_along_scale`` (the along-heading part of the plan's distances weighted this much more),
    ``footstep_region`` (m; > 0: instead of pins, boxes of safe foot centres of at most this half-size
    round the planned footholds, inside which the MPC places them; 0 = pins),
    ``lane_offsets`` (m, perception: candidate lateral offsets of the reference path; () = off): at every
    map update the path moves to the offset whose two foot lines (± ``lane_half_width`` m, 0 = half the
    standing pose's foot separation, 0.135 m, ± ``lane_clearance`` m) stay free of obstacles furthest
    ahead of the CoM (``lane_obstacles``:
    ``"not_steppable"`` cells, or the terrain's ``"hazard"`` cells, without the foot-disc erosion that also
    marks the map's edge, and then a foot line off the map is not clear; up to
    ``lane_lookahead`` m; ties to the offset nearest to 0 and to the current one; another lane must be
    clearer than the current one by ``lane_switch_margin`` m, except towards 0), at most ``lane_rate`` m/s
    sideways (a one-dimensional path
    planner round the holes: one-step foothold repair cannot clear a hole that blocks a foot's line),
    ``lane_planner`` (with ``lane_offsets``): ``"offsets"`` (the above, lanes fixed round the reference
    path) or ``"path"``: the lateral path from the measured CoM y over ``lane_lookahead`` m ahead, by
    dynamic programming over 0.1 m slices and the map's cells across (within ``lane_walkway`` m of the
    reference path), sideways at most ``lane_rate`` m/s at the commanded speed; each slice costs
    ``lane_center_weight`` per m off the reference path per m, plus ``lane_block_cost`` where an obstacle
    lies within ``lane_clearance`` of either foot line; the path's y ``lane_preview`` m ahead becomes the
    lane target, and the reference is first brought to within ``lateral_error_limit`` of the CoM. The
    fixed lanes are placed round the reference path, so once the CoM has drifted from it (by more than
    0.2 m for a median 30 % of a walking run on potholes) they check foot lines the robot is not on,
    and a lane change checks only the lane, not the ground crossed on the way,
    ``lateral_error_limit`` (m; None = off): the MPC's reference CoM y is clipped to within this of the
    measured CoM y (a carrot: a lane change or a drift asks for at most this much sideways correction
    at once; the lagging CoM otherwise built up a 0.5 m error that the MPC then corrected with a fall),
    ``lateral_return_speed`` (m/s; 0 = off): the MPC's lateral velocity reference gets (path y − CoM y) per
    second, clipped to ± this, a gentle return to the path that the carrot does not give,
    ``lateral_return_deadband`` (m, >= 0; with ``lateral_return_speed``): the return acts only on the part
    of |path y − CoM y| beyond this, so the CoM's ordinary lag behind a lane change is left to the carrot
    and only a robot thrown off its path (a stagger round a hole that ends beside the walkway) is brought
    back,
    ``lane_velocity_gate`` (with ``lane_offsets``; off): the lane change's sideways speed enters the MPC's
    lateral velocity reference only while the measured CoM has not yet passed the lane it changes to (a CoM
    already past it, after a stagger round a hole, was driven further out by the feed-forward: 0.2 m/s
    outward against a position error clipped to ``lateral_error_limit``; off: on fresh potholes seeds
    718-837 2 of 120 runs fell or left the walkway against the defaults' 1, ``docs/potholes.md``),
    ``lane_change_slowdown`` (with ``lane_offsets``; 1 = off): while the lane reference moves sideways the
    reference path moves forward at this fraction of ``speed`` (its x is the integral of that, the MPC's
    forward velocity reference the same): at 0.5 m/s and ``lane_rate`` 0.2 m/s a change of 0.45 m otherwise
    takes 1.1 m of the walk, more than the 1 m look-ahead in which the hole was seen, and the feet
    straddle it,
    ``lane_sweep`` (with ``lane_offsets``; off): a lane's clearance is checked on the foot lines of the
    change itself, from the current lane offset towards the lane at ``lane_rate`` m/s sideways per the
    forward speed (at zero or backward speed, the lane's own lines), instead of on the lane's own lines from
    the CoM on (a far lane clear of the hole was chosen although the change towards it crossed the hole's
    lines, and the feet straddled it late; with the forty-third session's terrain defaults 0 of 18
    development seeds fell or left against 5, but on the 195 fresh potholes seeds 1351-1545 1 against 0:
    with every lane's swept lines crossing the same cells near the CoM, the lanes tie and the tie goes to
    lane 0, seed 1464),
    ``lane_line_tiebreak`` (with ``lane_offsets``; off): when the lane the tie picks has a foot line that
    itself (within half a cell) meets an obstacle ahead sooner, by more than ``lane_switch_margin`` m, than
    another lane of the tie does, the lane of the tie whose foot lines themselves stay clear furthest wins
    (with clustered holes every lane was blocked by the clearance at about the same distance, and the tie
    kept a lane whose foot line ran into a hole while another's only grazed the clearance: potholes seed
    146),
    ``lane_depth_tiebreak`` (with ``lane_offsets``; off): after that, the lane of the tie whose foot lines
    run least deep into the obstacles within the look-ahead (``ControllerStack.lane_depths``: the largest
    distance from a crossed obstacle cell to the nearest clear cell, about how far the foot repair must
    move a foothold there) wins when it is shallower than the tie's pick by more than ``lane_depth_margin``
    m (when every lane is blocked the tie went by where the first obstacle is, not by how deep the lines
    run into it, and both lanes' lines often met the eroded cells within 6 cm of each other),
    ``lane_keep_current`` (with ``lane_offsets``; off): the current lane, while it is nearly the clearest
    (within ``lane_switch_margin``), is kept instead of moving towards 0 (just past a hole every lane is
    clear and the path went back towards 0, and a change begun then, or soon after for the next hole, was
    under way as the CoM reached that hole in most straddled passages: the nineteenth session; with
    ``lane_sweep`` it keeps the lane on such a tie and walks 1464, but falls on 1 of the 18 development
    seeds, 1189, the forty-fourth session),
    ``pin_reach_slack`` (per metre; 0 = off): a foothold pinned (or boxed) by perception whose re-plan is
    infeasible (out of the MPC's hard reach box) is re-planned once more with the reach box soft at this L1
    weight (``MpcConfig.reach_slack``, a second QP built alike) instead of keeping the MPC's own, unsafe
    foothold; every feasible solve is the hard box's, unchanged, ``reach_slack_free`` (with
    ``pin_reach_slack``: an infeasible free solve, as in a sideways stagger with the CoM swinging away from
    the stance foot, is re-planned with the soft box too, instead of following the last plan shifted),
    ``step_timing_advance`` (s; 0 = off): step timing as a decision of the stance: each MPC solve whose next
    foothold sits on a lateral face of the reach box at touchdown (within 5 mm; the MPC wants the foot
    further out, or further in, than the leg can go) moves the planned touchdown this much earlier, down to
    ``step_timing_min_swing`` s after lift-off; the MPC then plans with the shorter stance and the swing
    trajectory lands sooner (not on a swing up or down a step, > 1 cm: a hurried one caught the riser).
    Stepping sooner is the one recovery left when the CoM swings sideways faster than the foot placement
    can catch (a line-footed biped has no ankle roll torque),
    ``swing_to_safe_foothold`` (perception, the one-foothold repair: when the re-plan pinned to the safe
    foothold is infeasible, the swing foot still goes to that foothold, while the MPC's forces come from its
    own plan, whose foothold perception rejected; off: the foot follows that plan, into the hole),
    ``swing_target_from_map`` (perception: the swing target's height is the map's at the target when they
    differ by more than 1 cm: when the pinned re-plan fails, the MPC falls back to its own plan, whose
    foothold was never checked against the map and whose height is the ground at the nominal foothold; at
    the target's freeze (``freeze_fraction``) such a foothold inside a hole was aimed at the top's height,
    and the foot dropped 4-5 cm onto the hole's floor, 6 of 2,253 footholds on potholes seeds 240-279, two
    of them the start of a fall or a stagger off the walkway),
    ``swing_down_speed`` (m/s: after the planned touchdown the swing foot's reference keeps descending at
    this speed until contact, ``OscConfig.swing_down_speed``; a foot aimed at the surface's height over a
    hole otherwise takes 0.17 s to find its 5 cm deeper floor, the stance foot holding the CoM that long),
    ``swing_duration`` (s
    from lift-off to the swing trajectory's touchdown; None = the mode duration), ``use_contact`` (FSM
    touchdown from contact forces; False = on the schedule only),
    ``freeze_fraction`` (the swing target is held after this fraction of the swing), ``impact_invariant``
    (the OSC's impact-invariant projection), ``control_decimation`` (OSC every k sim ticks, zero-order hold).
    ``dt``: sim tick (s).
    """

    speed: float = 0.0
    lateral_speed: float = 0.0
    mpc: MpcConfig = field(default_factory=_nominal_mpc)
    mpc_rate: float = 50.0
    solver: str = "clarabel"
    model_variant: str = "report"
    linearization: str = "nominal"
    residuals: bool = False
    residual_structure: str = "sparse"
    window: int = 140
    ridge: float = 0.2
    impact_handling: str = "none"
    per_stance: bool = False
    residual_gain: float = 1.0
    residual_use: str = "affine"
    offset_at_switch: str = "last_sample"
    touchdown_force_ramp: float = 0.0
    perception: bool = False
    perception_rate: float = 10.0
    perception_self_filter: bool = True
    perception_map_extent: tuple[float, float] = (1.6, 1.2)
    perception_map_offset: tuple[float, float] = (0.4, 0.0)
    perception_foot_fit: bool = False
    perception_foot_radius: float = 0.06
    standing_time: float = 0.3
    weight_shift_time: float = 0.8
    shift_fraction: float = 0.7
    first_stance: str = "left"
    stance_force: str = "jacobian"
    w_force: float = 1e-3
    osc_friction: float = 0.6
    com_tracking: bool = False
    height_from_plan: bool = False
    swing_height: float = 0.08
    swing_apex_above_higher: bool = False
    swing_step_profile: bool = False
    foothold_height_at_target: bool = False
    foothold_footprint: float = 0.0
    foothold_search_radius: float = 0.2
    foothold_fallback_radius: float = 0.0
    foothold_fallback_footprint: float = 0.0
    foothold_fallback: str = "cell"
    foothold_stride_reach: float = 0.35
    foothold_level_footprint: float = 0.14
    foothold_region_footprint: float = 0.09
    foothold_corridor: float = 0.0
    foothold_min_width: float = 0.0
    foothold_inward_weight: float = 1.0
    foothold_outward_weight: float = 1.0
    foothold_capture: bool = False
    foothold_capture_margin: float = 0.02
    foothold_capture_radius: float = 0.0
    foothold_capture_max_margin: float = float("inf")
    foothold_capture_bound_nearest: bool = True
    foothold_capture_max_along: float = float("inf")
    foothold_capture_wider_sagittal: bool = False
    foothold_sagittal_capture: bool = False
    foothold_sagittal_margin: float = 0.05
    foothold_retries: int = 0
    foothold_cost_gate: float = 0.0
    foothold_gate_tries: int = 4
    foothold_region: float = 0.0
    foothold_region_choice: bool = False
    footstep_plan: int = 0
    footstep_pins: int = 2
    footstep_radius: float = 0.25
    footstep_nominal: str = "mpc"
    footstep_along_scale: float = 1.0
    footstep_region: float = 0.0
    lane_offsets: tuple[float, ...] = ()
    lane_half_width: float = 0.0
    lane_lookahead: float = 1.0
    lane_rate: float = 0.2
    lane_clearance: float = 0.06
    lane_switch_margin: float = 0.05
    lane_obstacles: str = "not_steppable"
    lane_planner: str = "offsets"
    lane_center_weight: float = 1.0
    lane_block_cost: float = 100.0
    lane_preview: float = 0.5
    lane_walkway: float = 0.9
    lateral_error_limit: float | None = None
    lateral_return_speed: float = 0.0
    lateral_return_deadband: float = 0.0
    lane_change_slowdown: float = 1.0
    lane_velocity_gate: bool = False
    lane_sweep: bool = False
    lane_line_tiebreak: bool = False
    lane_depth_tiebreak: bool = False
    lane_depth_margin: float = 0.03
    lane_keep_current: bool = False
    pin_reach_slack: float = 0.0
    reach_slack_free: bool = False
    step_timing_advance: float = 0.0
    step_timing_min_swing: float = 0.2
    swing_to_safe_foothold: bool = False
    swing_target_from_map: bool = False
    swing_down_speed: float = 0.3
    swing_duration: float | None = None
    use_contact: bool = True
    freeze_fraction: float = 0.7
    impact_invariant: bool = False
    control_decimation: int = 1
    dt: float = 0.0005

    def __post_init__(self):
        if not isinstance(self.mpc, MpcConfig):
            if isinstance(self.mpc, dict):
                object.__setattr__(self, "mpc", MpcConfig.from_dict(self.mpc))
            else:
                raise ValueError(f"mpc must be an ocp.MpcConfig, got {type(self.mpc).__name__}")
        choices = {"residual_structure": STRUCTURES, "impact_handling": IMPACT_HANDLING,
                   "stance_force": STANCE_FORCE, "linearization": LINEARIZATION,
                   "model_variant": ("report", "full"), "solver": ("clarabel", "osqp"),
                   "first_stance": ("left", "right"), "residual_use": ("affine", "offset"),
                   "offset_at_switch": ("last_sample", "none", "hold", "stride")}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"StackConfig.{name}={getattr(self, name)!r}; choose one of {allowed}")
        if self.offset_at_switch in ("hold", "stride") and self.per_stance:
            raise ValueError(f"offset_at_switch={self.offset_at_switch!r} holds one offset for every mode: "
                             "not with per_stance")
        for name in ("speed", "lateral_speed"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"StackConfig.{name} must be finite (m/s)")
        if not (np.isfinite(self.mpc_rate) and self.mpc_rate >= 30.0):
            raise ValueError(f"mpc_rate must be >= 30 Hz, got {self.mpc_rate}")
        if not (self.dt > 0 and np.isfinite(self.dt)):
            raise ValueError(f"dt must be > 0 s, got {self.dt}")
        if self.mpc_rate * self.dt > 1.0:
            raise ValueError(f"mpc_rate {self.mpc_rate} Hz is above the sim rate {1 / self.dt} Hz")
        if isinstance(self.window, bool) or int(self.window) != self.window or self.window < 1:
            raise ValueError(f"window must be a positive integer (samples), got {self.window!r}")
        if not (np.isfinite(self.ridge) and self.ridge >= 0):
            raise ValueError(f"ridge must be >= 0, got {self.ridge}")
        if not (np.isfinite(self.residual_gain) and self.residual_gain >= 0):
            raise ValueError(f"residual_gain must be >= 0, got {self.residual_gain}")
        if self.perception_foot_fit and not self.foothold_footprint > 0:
            raise ValueError("perception_foot_fit needs foothold_footprint > 0 (the foot it fits)")
        if not (self.perception_rate > 0 and np.isfinite(self.perception_rate)):
            raise ValueError(f"perception_rate must be > 0 Hz, got {self.perception_rate}")
        for name in ("standing_time", "weight_shift_time"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"{name} must be >= 0 s, got {getattr(self, name)}")
        if not 0.0 <= self.shift_fraction <= 1.0:
            raise ValueError(f"shift_fraction must be in [0, 1], got {self.shift_fraction}")
        if not 0.0 <= self.freeze_fraction <= 1.0:
            raise ValueError(f"freeze_fraction must be in [0, 1], got {self.freeze_fraction}")
        if not (self.swing_height >= 0 and np.isfinite(self.swing_height)):
            raise ValueError(f"swing_height must be >= 0 m, got {self.swing_height}")
        if not (np.isfinite(self.step_timing_advance) and self.step_timing_advance >= 0):
            raise ValueError(f"step_timing_advance must be >= 0 s, got {self.step_timing_advance}")
        if not (np.isfinite(self.step_timing_min_swing)
                and 0 < self.step_timing_min_swing <= self.mpc.mode_duration):
            raise ValueError(f"step_timing_min_swing must be in (0, mode_duration], got "
                             f"{self.step_timing_min_swing}")
        if self.swing_duration is not None and not self.swing_duration > 0:
            raise ValueError(f"swing_duration must be None or > 0 s, got {self.swing_duration}")
        if int(self.control_decimation) != self.control_decimation or self.control_decimation < 1:
            raise ValueError(f"control_decimation must be a positive integer, got {self.control_decimation}")
        if not (np.isfinite(self.foothold_search_radius) and self.foothold_search_radius > 0):
            raise ValueError(f"foothold_search_radius must be > 0 m, got {self.foothold_search_radius}")
        if not (np.isfinite(self.foothold_fallback_radius) and self.foothold_fallback_radius >= 0):
            raise ValueError(f"foothold_fallback_radius must be >= 0 m, got {self.foothold_fallback_radius}")
        if not (np.isfinite(self.foothold_fallback_footprint) and self.foothold_fallback_footprint >= 0):
            raise ValueError("foothold_fallback_footprint must be >= 0 m, got "
                             f"{self.foothold_fallback_footprint}")
        if self.foothold_fallback_footprint > self.foothold_footprint:
            raise ValueError("foothold_fallback_footprint must be at most foothold_footprint "
                             f"({self.foothold_footprint} m), got {self.foothold_fallback_footprint}")
        if self.foothold_fallback not in ("cell", "support", "stride", "shorter", "level", "region"):
            raise ValueError("foothold_fallback must be 'cell', 'support', 'stride', 'shorter', 'level' or "
                             "'region', "
                             f"got {self.foothold_fallback!r}")
        if not (np.isfinite(self.foothold_level_footprint) and self.foothold_level_footprint > 0):
            raise ValueError(f"foothold_level_footprint must be > 0 m, got {self.foothold_level_footprint}")
        if not (np.isfinite(self.foothold_corridor) and self.foothold_corridor >= 0):
            raise ValueError(f"foothold_corridor must be >= 0 m, got {self.foothold_corridor}")
        if not (np.isfinite(self.foothold_region_footprint) and self.foothold_region_footprint > 0):
            raise ValueError(f"foothold_region_footprint must be > 0 m, got {self.foothold_region_footprint}")
        if not (np.isfinite(self.foothold_stride_reach) and self.foothold_stride_reach > 0):
            raise ValueError(f"foothold_stride_reach must be > 0 m, got {self.foothold_stride_reach}")
        if not (np.isfinite(self.foothold_min_width) and self.foothold_min_width >= 0):
            raise ValueError(f"foothold_min_width must be >= 0 m, got {self.foothold_min_width}")
        if not (np.isfinite(self.foothold_capture_radius) and self.foothold_capture_radius >= 0):
            raise ValueError(f"foothold_capture_radius must be >= 0 m, got {self.foothold_capture_radius}")
        if not self.foothold_capture_max_margin > 0:
            raise ValueError(f"foothold_capture_max_margin must be > 0 m, got "
                             f"{self.foothold_capture_max_margin}")
        if not self.foothold_capture_max_along > 0:
            raise ValueError(f"foothold_capture_max_along must be > 0 m, got "
                             f"{self.foothold_capture_max_along}")
        if not np.isfinite(self.foothold_capture_margin):
            raise ValueError(f"foothold_capture_margin must be finite (m), got "
                             f"{self.foothold_capture_margin}")
        if not np.isfinite(self.foothold_sagittal_margin):
            raise ValueError(f"foothold_sagittal_margin must be finite (m), got "
                             f"{self.foothold_sagittal_margin}")
        for name in ("foothold_inward_weight", "foothold_outward_weight"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 1):
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        object.__setattr__(self, "lane_offsets", tuple(float(d) for d in np.atleast_1d(self.lane_offsets)))
        if not all(np.isfinite(self.lane_offsets)):
            raise ValueError(f"lane_offsets must be finite (m), got {self.lane_offsets}")
        if self.lateral_error_limit is not None and not (
                np.isfinite(self.lateral_error_limit) and self.lateral_error_limit > 0):
            raise ValueError(f"lateral_error_limit must be None or > 0 m, got {self.lateral_error_limit}")
        if not (np.isfinite(self.pin_reach_slack) and self.pin_reach_slack >= 0):
            raise ValueError(f"pin_reach_slack must be >= 0, got {self.pin_reach_slack}")
        if self.reach_slack_free and self.pin_reach_slack <= 0:
            raise ValueError("reach_slack_free needs pin_reach_slack > 0 (the soft box's weight)")
        if not (np.isfinite(self.swing_down_speed) and self.swing_down_speed > 0):
            raise ValueError(f"swing_down_speed must be > 0 m/s, got {self.swing_down_speed}")
        if not (np.isfinite(self.lateral_return_speed) and self.lateral_return_speed >= 0):
            raise ValueError(f"lateral_return_speed must be >= 0 m/s, got {self.lateral_return_speed}")
        if not (np.isfinite(self.lateral_return_deadband) and self.lateral_return_deadband >= 0):
            raise ValueError(f"lateral_return_deadband must be >= 0 m, got {self.lateral_return_deadband}")
        if not (np.isfinite(self.lane_change_slowdown) and 0 < self.lane_change_slowdown <= 1):
            raise ValueError(f"lane_change_slowdown must be in (0, 1], got {self.lane_change_slowdown}")
        if self.lane_change_slowdown != 1.0 and (not self.lane_offsets or self.lane_planner != "offsets"):
            raise ValueError("lane_change_slowdown needs lane_offsets with lane_planner='offsets'")
        for name in ("lane_sweep", "lane_line_tiebreak", "lane_depth_tiebreak", "lane_keep_current"):
            if getattr(self, name) and (not self.lane_offsets or self.lane_planner != "offsets"):
                raise ValueError(f"{name} needs lane_offsets with lane_planner='offsets'")
        if not (np.isfinite(self.lane_depth_margin) and self.lane_depth_margin >= 0):
            raise ValueError(f"lane_depth_margin must be >= 0 m, got {self.lane_depth_margin}")
        if self.lane_obstacles not in ("not_steppable", "hazard"):
            raise ValueError("lane_obstacles must be 'not_steppable' or 'hazard', got "
                             f"{self.lane_obstacles!r}")
        if self.lane_planner not in ("offsets", "path"):
            raise ValueError(f"lane_planner must be 'offsets' or 'path', got {self.lane_planner!r}")
        for name in ("lane_center_weight", "lane_block_cost", "lane_preview", "lane_half_width",
                     "perception_foot_radius"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not (np.isfinite(self.lane_walkway) and self.lane_walkway > 0):
            raise ValueError(f"lane_walkway must be > 0 m, got {self.lane_walkway}")
        if not (np.isfinite(self.lane_switch_margin) and self.lane_switch_margin >= 0.05):
            raise ValueError(f"lane_switch_margin must be >= 0.05 m (the tie tolerance), got "
                             f"{self.lane_switch_margin}")
        for name in ("lane_lookahead", "lane_rate", "lane_clearance"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not (np.isfinite(self.foothold_region) and self.foothold_region >= 0):
            raise ValueError(f"foothold_region must be >= 0 m, got {self.foothold_region}")
        if int(self.foothold_retries) != self.foothold_retries or self.foothold_retries < 0:
            raise ValueError(f"foothold_retries must be a non-negative integer, got {self.foothold_retries}")
        if not (np.isfinite(self.foothold_cost_gate) and (self.foothold_cost_gate == 0
                                                          or self.foothold_cost_gate > 1)):
            raise ValueError(f"foothold_cost_gate must be 0 (off) or > 1, got {self.foothold_cost_gate}")
        if int(self.foothold_gate_tries) != self.foothold_gate_tries or self.foothold_gate_tries < 1:
            raise ValueError(f"foothold_gate_tries must be a positive integer, got "
                             f"{self.foothold_gate_tries}")
        for name in ("footstep_plan", "footstep_pins"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < 0:
                raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
        if self.footstep_nominal not in ("mpc", "stride"):
            raise ValueError(f"footstep_nominal must be 'mpc' or 'stride', got {self.footstep_nominal!r}")
        if self.footstep_plan and self.footstep_pins < 1:
            raise ValueError("footstep_plan needs footstep_pins >= 1")
        if self.footstep_plan and not self.foothold_footprint > 0:
            raise ValueError("footstep_plan plans whole-foot footholds: it needs foothold_footprint > 0")
        if not (np.isfinite(self.footstep_radius) and self.footstep_radius > 0):
            raise ValueError(f"footstep_radius must be > 0 m, got {self.footstep_radius}")
        for name in ("footstep_along_scale", "footstep_region"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not (self.w_force >= 0 and np.isfinite(self.w_force)):
            raise ValueError(f"w_force must be >= 0, got {self.w_force}")
        if not (np.isfinite(self.osc_friction) and self.osc_friction > 0):
            raise ValueError(f"osc_friction must be > 0, got {self.osc_friction}")
        if not (np.isfinite(self.touchdown_force_ramp) and self.touchdown_force_ramp >= 0):
            raise ValueError(f"touchdown_force_ramp must be >= 0 s, got {self.touchdown_force_ramp}")

    @property
    def start_time(self) -> float:
        """Sim time (s) at which the MPC takes over (first lift-off)."""
        return self.standing_time + self.weight_shift_time

    @property
    def mpc_period_ticks(self) -> int:
        return max(1, int(round(1.0 / (self.mpc_rate * self.dt))))

    def replace(self, **changes: Any) -> StackConfig:
        """A copy with fields replaced; ``mpc__<field>`` keys replace fields of the MPC config."""
        mpc_changes = {k[len("mpc__"):]: v for k, v in changes.items() if k.startswith("mpc__")}
        rest = {k: v for k, v in changes.items() if not k.startswith("mpc__")}
        if mpc_changes:
            rest["mpc"] = self.mpc.replace(**mpc_changes)
        return dataclasses.replace(self, **rest)

    def to_dict(self) -> dict[str, Any]:
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["mpc"] = self.mpc.to_dict()
        return out


@dataclass
class Observation:
    """What the stack reads from the robot at one tick: Pinocchio ``q, v``, the SRBD state ``x`` (12) and the
    per-foot contact readout (``sim.FootContact``: force, cop, in_contact) of the last step."""

    q: np.ndarray
    v: np.ndarray
    x: np.ndarray
    contacts: dict


@dataclass
class Timers:
    """Accumulated wall time (s) per component and call counts."""

    seconds: dict = field(default_factory=dict)
    calls: dict = field(default_factory=dict)

    def add(self, name: str, dt: float) -> None:
        self.seconds[name] = self.seconds.get(name, 0.0) + dt
        self.calls[name] = self.calls.get(name, 0) + 1


# ----------------------------------------------------------------------------------------------------------
class GaitScheduler:
    """Start-up phases then the stance FSM. ``update(t, normal_forces) -> mode`` ("double"/"left"/"right")."""

    def __init__(self, config: StackConfig):
        from ocp.osc_stance import FsmConfig, StanceFSM, StepSchedule

        self.config = config
        mode_duration = config.mpc.mode_duration
        self.schedule = StepSchedule(single_support=mode_duration, double_support=0.0,
                                     start_time=config.start_time, first_stance=config.first_stance)
        self._fsm_args = (StanceFSM, self.schedule, FsmConfig(use_contact=config.use_contact))
        self.reset()

    def reset(self) -> None:
        cls, schedule, fsm_config = self._fsm_args
        self.fsm = cls(schedule, fsm_config)
        self.mode = "double"
        self.switched = False

    @property
    def phase_name(self) -> str:
        return self.mode if self.fsm.steps or self.mode != "double" else "startup"

    def update(self, t: float, normal_forces: dict) -> str:
        before = self.mode
        self.mode = self.fsm.update(t, normal_forces)
        self.switched = self.mode != before
        return self.mode

    def phase(self, t: float) -> float:
        """s since the current stance started (0 in double support)."""
        return 0.0 if self.mode == "double" else max(t - self.fsm.swing_start, 0.0)

    def shift_weight(self, t: float) -> float:
        """Start-up CoM shift fraction in [0, shift_fraction]: 0 while standing, ramps during the shift."""
        cfg = self.config
        if t <= cfg.standing_time or cfg.weight_shift_time == 0:
            return 0.0 if t <= cfg.standing_time else cfg.shift_fraction
        # ramp over the first half, then hold so the CoM settles (no lateral velocity at the hand-over)
        s = min((t - cfg.standing_time) / (0.5 * cfg.weight_shift_time), 1.0)
        return cfg.shift_fraction * (3 * s * s - 2 * s ** 3)


class PerceptionModule:
    """Depth camera -> foothold planner at ``perception_rate``; ``query``/``height`` for the MPC."""

    def __init__(self, config: StackConfig):
        self.config = config
        self.enabled = config.perception
        self.planner = None
        if self.enabled:
            from perception.heightmap import HeightMapConfig, SteppabilityConfig
            from perception.planner import FootholdPlanner, FootholdPlannerConfig

            grid = HeightMapConfig(extent=tuple(config.perception_map_extent),
                                   offset=tuple(config.perception_map_offset))
            fit = config.foothold_footprint if config.perception_foot_fit else 0.0
            steppability = SteppabilityConfig(foot_radius=config.perception_foot_radius,
                                              fit_half_length=fit,
                                              fit_half_width=FOOT_HALF_WIDTH if fit else 0.0)
            self.planner = FootholdPlanner(FootholdPlannerConfig(height_map=grid, steppability=steppability))
        self.reset()

    def reset(self) -> None:
        self._next = 0.0
        self.updates = 0
        self.failures = 0
        self.moved = 0
        self.queries = 0
        self._masks_map = self._masks = self._masks_key = None  # foot masks of one map snapshot
        if self.planner is not None:
            self.planner.reset()

    def prime(self, center_xy, height: float) -> None:
        """Ground under the robot at reset (the camera cannot see it): flat at ``height``."""
        if self.planner is not None:
            self.planner.assume_flat(center_xy, height, 0.5)

    def update(self, t: float, sim, stance_foot_height: float) -> bool:
        if self.planner is None or t + 1e-12 < self._next:
            return False
        frame = sim.depth_image()
        exclude = self.leg_spheres(sim) if self.config.perception_self_filter else ()
        try:
            self.planner.update(frame.depth, frame.camera, frame.extrinsics, frame.world_from_pelvis,
                                stance_foot_height=stance_foot_height, exclude=exclude)
            self.updates += 1
        except ValueError:  # e.g. nothing in view: the planner keeps its last valid map
            self.failures += 1
        self._next = t + 1.0 / self.config.perception_rate
        return True

    # (link, point in the link frame, radius m): the swing foot and lower leg come into the camera's view
    # just before touchdown, right where the next foothold is queried; as a bump in the height map they made
    # the flat ground around the foothold "not steppable" (at 1 m/s most footholds were moved).
    # Link x axes run along the shin (0.44 m to the tarsus joint) and the tarsus (0.41 m to the ankle).
    _LEG_SPHERES = (("shin", (0.15, 0.0, 0.0), 0.07), ("shin", (0.30, 0.0, 0.0), 0.07),
                    ("tarsus", (0.0, 0.0, 0.0), 0.07), ("tarsus", (0.13, 0.0, 0.0), 0.07),
                    ("tarsus", (0.26, 0.0, 0.0), 0.07), ("tarsus", (0.39, 0.0, 0.0), 0.07),
                    ("foot", (0.0, 0.0, 0.0), 0.08))

    def leg_spheres(self, sim) -> list[tuple[np.ndarray, float]]:
        """World spheres ``(centre (3,), radius m)`` covering both lower legs and feet at the sim's state."""
        import pinocchio as pin

        cassie = sim.cassie
        q, _ = sim.state()
        data = cassie.model.createData() if not hasattr(self, "_data") else self._data
        self._data = data
        pin.framesForwardKinematics(cassie.model, data, q)
        spheres = []
        for side in ("left", "right"):
            for link, point, radius in self._LEG_SPHERES:
                frame = data.oMf[cassie.frame_id(f"{side}-{link}")]
                spheres.append((frame.act(np.asarray(point, float)), radius))
        spheres.extend((c, 0.06) for c in sim.contact_points_world(q))  # toe and heel
        return spheres

    def _foot_samples(self, xy, yaw: float, half_length: float, radius: float, spacing: float,
                      across_limit: float | None = None, half_width: float = FOOT_HALF_WIDTH):
        """Offsets (C, 2) within ``radius`` of ``xy`` (and within ``across_limit`` across the heading)
        nearest first, and for each the foot's 21 sample points (7 along ±``half_length``, 3 across
        ±``half_width``, 3 cm): steppable (C, 21) and height (C, 21, NaN off the map)."""
        n = int(round(radius / spacing))
        g = np.arange(-n, n + 1) * spacing
        off = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
        off = off[np.argsort(np.hypot(off[:, 0], off[:, 1]), kind="stable")]
        off = off[np.hypot(off[:, 0], off[:, 1]) <= radius + 1e-9]
        along = np.array([np.cos(yaw), np.sin(yaw)])
        across = np.array([-along[1], along[0]])
        if across_limit is not None:
            off = off[np.abs(off @ across) <= across_limit + 1e-9]
        ls = np.linspace(-half_length, half_length, 7)
        ws = np.array([-half_width, 0.0, half_width])
        foot = (ls[:, None, None] * along + ws[None, :, None] * across).reshape(-1, 2)  # (21, 2)
        flat = (np.asarray(xy, float)[:2] + off[:, None, :] + foot[None, :, :]).reshape(-1, 2)
        ok = self.planner.is_steppable(flat).reshape(len(off), -1)
        h = np.asarray(self.planner.height(flat, default=np.nan)).reshape(len(off), -1)
        return off, ok, h

    def footprint_candidates(self, xy, yaw: float, half_length: float, radius: float = 0.2,
                             spacing: float = 0.02, across_limit: float | None = None,
                             half_width: float = FOOT_HALF_WIDTH) -> np.ndarray:
        """Footholds (C, 3), nearest to ``xy`` first (within ``radius`` m, on a ``spacing`` m grid, and
        within ``across_limit`` m across the heading), whose whole foot (``half_length`` m along the heading
        ``yaw``, ±``half_width`` across, 3 cm) lies on steppable cells within 1 cm of one height; (0, 3) when
        there is none (or no map)."""
        if self.planner is None:
            return np.zeros((0, 3))
        off, ok, h = self._foot_samples(xy, yaw, half_length, radius, spacing, across_limit, half_width)
        ok = ok.all(axis=1)
        with np.errstate(invalid="ignore"):
            ok &= np.isfinite(h).all(axis=1) & (np.ptp(h, axis=1) < 0.01)
        centres = np.asarray(xy, float)[:2] + off[ok]
        return np.column_stack([centres, np.median(h[ok], axis=1)]) if ok.any() else np.zeros((0, 3))

    def footprint_best_support(self, xy, yaw: float, half_length: float, radius: float = 0.2,
                               spacing: float = 0.02) -> np.ndarray | None:
        """When no whole foot fits: the foothold (3,) within ``radius`` m with the most of the foot's 21
        sample points on steppable cells level (1 cm) with their median, nearest among equals; its height is
        that median. None without a steppable point in reach (or no map)."""
        if self.planner is None:
            return None
        off, ok, h = self._foot_samples(xy, yaw, half_length, radius, spacing)
        hs = np.where(ok, h, np.nan)
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows: no support at all
            level = np.nanmedian(hs, axis=1)
            support = (ok & (np.abs(h - level[:, None]) < 0.01)).sum(axis=1)
        best = int(np.argmax(support))  # first of the maxima: the nearest (offsets are sorted by distance)
        if support[best] == 0:
            return None
        return np.array([*(np.asarray(xy, float)[:2] + off[best]), level[best]])

    def level_candidates(self, xy, yaw: float, half_length: float, radius: float = 0.2,
                         spacing: float = 0.02) -> np.ndarray:
        """Footholds (C, 3), nearest to ``xy`` first (within ``radius`` m, on a ``spacing`` m grid), whose
        centre cell is steppable and whose foot line (``half_length`` m either way along the heading ``yaw``,
        7 points) lies on mapped cells within 1 cm of the centre's height, steppable or not; the height is the
        centre's. (0, 3) when there is none (or no map)."""
        if self.planner is None:
            return np.zeros((0, 3))
        off, ok, h = self._foot_samples(xy, yaw, half_length, radius, spacing, half_width=0.0)
        centre = h.shape[1] // 2  # the middle of 7 along by 3 across (row-major): the centre
        with np.errstate(invalid="ignore"):
            level = np.isfinite(h).all(axis=1) & (np.abs(h - h[:, centre:centre + 1]).max(axis=1) < 0.01)
        keep = ok[:, centre] & level
        if not keep.any():
            return np.zeros((0, 3))
        return np.column_stack([np.asarray(xy, float)[:2] + off[keep], h[keep, centre]])

    def region_cell(self, xy, yaw: float, half_length: float) -> np.ndarray | None:
        """The steppable cell centre (3,) nearest ``xy`` within the planner's ``max_move`` whose steppable
        region (8-connected) holds a whole foot, ``half_length`` m along the heading ``yaw`` and ±3 cm
        across, somewhere (``perception.heightmap.foot_holding_regions``), or None (or no map)."""
        from perception.heightmap import foot_holding_regions

        if self.planner is None or self.planner.map is None:
            return None
        pmap = self.planner.map
        hm = pmap.height_map
        ok = foot_holding_regions(pmap.steppable, half_length, 0.03, yaw, hm.cell_size)
        iy, ix = np.nonzero(ok)
        if not len(iy):
            return None
        centres = hm.cell_center(iy, ix)
        d = np.hypot(*(centres - np.asarray(xy, float)[:2]).T)
        k = int(np.argmin(d))
        if d[k] > self.planner.config.max_move:
            return None
        return np.array([centres[k, 0], centres[k, 1], hm.heights[iy[k], ix[k]]])

    def fallback_foothold(self, xy, yaw: float, half_length: float, kind: str = "cell",
                          radius: float = 0.2, stride_reach: float = 0.35,
                          stance_foot=None, level_half_length: float = 0.14,
                          region_half_length: float = 0.09) -> np.ndarray | None:
        """A foothold (3,) for ``xy`` when no whole foot fits nearby (``StackConfig.foothold_fallback``):
        ``"cell"`` the nearest steppable centre cell (:meth:`query`); ``"stride"`` first a whole-foot one on
        the heading line within ``stride_reach`` m (4 cm across), then the cell; ``"shorter"`` the same, but
        only a spot between ``stance_foot`` (3,) and ``xy`` along the heading (up to 5 cm past the stance
        foot): a shorter step, never a longer one across what blocks ``xy``; ``"support"``
        :meth:`footprint_best_support` within ``radius``; ``"level"`` the first of :meth:`level_candidates`
        within ``radius`` (``level_half_length`` m), then the cell; ``"region"`` :meth:`region_cell`
        (``region_half_length`` m), then the cell. None without one; counts a move."""
        if kind == "shorter" and stance_foot is None:
            raise ValueError("the 'shorter' fallback needs the stance foot")
        if kind in ("stride", "shorter"):
            line = self.footprint_candidates(xy, yaw, half_length, radius=stride_reach, across_limit=0.04)
            if kind == "shorter" and len(line):
                along = np.array([np.cos(yaw), np.sin(yaw)])
                stance = np.asarray(stance_foot, float)[:2]
                step = (np.asarray(xy, float)[:2] - stance) @ along
                ahead = ((line[:, :2] - stance) @ along) * (1.0 if step >= 0 else -1.0)
                line = line[(ahead >= -0.05) & (ahead <= abs(step) + 1e-9)]
            if not len(line):
                return self.query(xy)
            fh = line[0]
        elif kind == "support":
            fh = self.footprint_best_support(xy, yaw, half_length, radius=radius)
        elif kind == "level":
            level = self.level_candidates(xy, yaw, level_half_length, radius=radius)
            if not len(level):
                return self.query(xy)
            fh = level[0]
        elif kind == "region":
            fh = self.region_cell(xy, yaw, region_half_length)
            if fh is None:
                return self.query(xy)
        else:
            return self.query(xy)  # (counts its own move)
        self.moved += int(fh is not None and np.linalg.norm(fh[:2] - np.asarray(xy, float)[:2]) > 1e-9)
        return fh

    def footprint_query(self, xy, yaw: float, half_length: float, radius: float = 0.2,
                        spacing: float = 0.02) -> np.ndarray | None:
        """The nearest of :meth:`footprint_candidates` (3,), or None."""
        if self.planner is None:
            return None
        self.queries += 1
        c = self.footprint_candidates(xy, yaw, half_length, radius, spacing)
        if len(c) == 0:
            return None
        self.moved += int(np.linalg.norm(c[0, :2] - np.asarray(xy, float)[:2]) > 1e-9)
        return c[0]

    def safe_region(self, xy, yaw: float, half_length: float, max_half_size: float, side=None):
        """``perception.regions.SafeRegion`` for a desired foothold ``xy`` (a foot ``half_length`` m along
        the heading ``yaw``, ±3 cm across, on steppable cells level to 1 cm), or None. ``side``:
        ``(stance_foot_xy, sign, min_width)`` keeps only centres at least ``min_width`` m across the heading
        on the ``sign`` side (+1 left) of the stance foot."""
        regions = self.safe_regions(xy, yaw, half_length, max_half_size, side, directions=False)
        return regions[0] if regions else None

    def safe_regions(self, xy, yaw: float, half_length: float, max_half_size: float, side=None,
                     directions: bool = True) -> list:
        """:meth:`safe_region`, then (``directions``) the nearest safe box ahead of, behind, left and right of
        ``xy`` (half-planes in the heading frame), duplicates (seeds within 4 cm) dropped: the candidates
        among which the MPC's cost chooses. Empty without a safe cell in reach."""
        from perception.regions import safe_region

        pmap = self.planner.map
        mask = self.foot_masks(yaw, half_length)[0]
        X, Y = pmap.height_map.centers()
        if side is not None:
            foot, sign, width = side
            lateral = -np.sin(yaw) * (X - foot[0]) + np.cos(yaw) * (Y - foot[1])
            mask = mask & (sign * lateral >= width)
        first = safe_region(pmap, xy, mask, max_move=0.3, max_half_size=max_half_size)
        out = [] if first is None else [first]
        if not directions or first is None or not first.moved:
            return out
        along = np.cos(yaw) * (X - xy[0]) + np.sin(yaw) * (Y - xy[1])
        across = -np.sin(yaw) * (X - xy[0]) + np.cos(yaw) * (Y - xy[1])
        for half_plane in (along > 0, along < 0, across > 0, across < 0):
            r = safe_region(pmap, xy, mask & half_plane, max_move=0.3, max_half_size=max_half_size)
            if r is not None and all(np.linalg.norm(r.centre[:2] - c.centre[:2]) > 0.04 for c in out):
                out.append(r)
        return out

    def foot_masks(self, yaw: float, half_length: float):
        """``perception.footsteps.footstep_masks`` of the current map: (safe, possible) foot centres for a
        foot ``half_length`` m along the heading ``yaw``, ±3 cm across (``safe`` is
        ``perception.regions.safe_centre_mask``); one pair per map snapshot and heading (yaw to 0.01 rad)."""
        from perception.footsteps import footstep_masks

        pmap = self.planner.map
        key = (round(float(yaw), 2), half_length)
        if self._masks_map is not pmap or self._masks_key != key:
            self._masks = footstep_masks(pmap, half_length, FOOT_HALF_WIDTH, yaw)
            self._masks_map, self._masks_key = pmap, key
        return self._masks

    def height_fn(self, default: float):
        if self.planner is None:
            return None
        planner = self.planner
        return lambda x, y: planner.height(x, y, default=default)

    def query(self, xy) -> np.ndarray | None:
        """Steppable foothold (3,) for the nominal ``xy``, or None (perception off / no steppable cell)."""
        if self.planner is None:
            return None
        self.queries += 1
        fh = self.planner.query(np.asarray(xy, float)[:2])
        if not fh.ok:
            return None
        self.moved += int(fh.moved)
        return np.asarray(fh.xyz, float)


class ResidualModule:
    """Dense and sparse residual estimators (one window, or one per stance), fed every single-stance tick."""

    def __init__(self, config: StackConfig, model):
        from estimation.residual import PerStanceEstimator, ResidualEstimator

        self.config = config
        self.model = model
        kwargs = dict(window=int(config.window), ridge=float(config.ridge),
                      impact_handling=config.impact_handling)
        if config.per_stance:
            self.estimators = {s: PerStanceEstimator(structure=s, **kwargs) for s in STRUCTURES}
        else:
            self.estimators = {s: ResidualEstimator(structure=s, **kwargs) for s in STRUCTURES}
        self.reset()

    def reset(self) -> None:
        for est in self.estimators.values():
            est.reset()
        self.samples = 0
        self.last_z = None
        self.last_z_of = {}  # stance -> (z, u) of its latest sample: per_stance offsets are evaluated there
        self.held = None  # the offsets of the last solve within a stance (offset_at_switch="hold")
        self.stride_prior = {}  # stance -> offsets of its last stance's first within-stance solve ("stride")
        self._prior_stance = None

    def _get(self, structure: str, stance: str):
        est = self.estimators[structure]
        return est[stance] if self.config.per_stance else est

    def predict(self, stance: str, x, r, u) -> dict:
        """One-step-ahead ẋ predictions (12,) of the nominal, dense and sparse models from the samples so far
        (out of sample: call before :meth:`update` with this sample)."""
        A, B, b = self.model.linearize(stance)
        z = np.concatenate([x, r, u, [1.0]])
        nominal = A @ z[:15] + B @ u + b
        out = {"nominal": nominal}
        for s in STRUCTURES:
            out[s] = nominal + self._get(s, stance).coefficients() @ z
        return out

    def update(self, t: float, stance: str, x, r, u, xdot, impact: bool = False) -> None:
        A, B, b = self.model.linearize(stance)
        for s in STRUCTURES:
            if self.config.per_stance:
                self.estimators[s].add(stance, x, r, u, xdot, A, B, b, impact=impact)
            else:
                self.estimators[s].add(x, r, u, xdot, A, B, b, impact=impact)
        self.samples += 1
        self.last_z = (stance, np.concatenate([x, r]), np.asarray(u, float).copy())
        self.last_z_of[stance] = self.last_z[1:]

    def residuals_for_mpc(self, stances: tuple[str, ...]):
        """``(Â, B̂, b̂)`` per mode (leading axis n_modes) of the configured structure, times the gain.

        ``residual_use="offset"``: each mode's residual evaluated at the last sample, a constant. Just after a
        switch that sample is the old stance's (its foot, its force fading to zero), and the estimate, fitted
        on samples in which the foot did not move, extrapolates: offsets of 3-6 m/s² on the CoM
        acceleration in the first solve of every stance (flat ground, 0.5 m/s). ``offset_at_switch``:
        ``"last_sample"`` uses it anyway (the field's default), ``"none"`` gives no residual for that solve,
        ``"hold"`` the offsets of the last solve before the switch (evaluated at a sample within that stance;
        not with ``per_stance``, whose rows are per mode): at 0.5 m/s the first plan then costs what the
        next does (ratio 1.01 against 12.3) and steps ahead, but at 1.0 m/s the walk wanders 0.47 m
        sideways (0.06 m without), so it is an option. ``"stride"``: the offsets of the first solve within
        the same foot's previous stance (one MPC period after its switch): the residual depends on the phase
        of the stance (flat ground, 0.5 m/s: about −0.3 m/s² along x and +0.2 along z early in a stance,
        about zero late in it, the same for both feet), and ``"hold"`` carries the late-stance one into
        the new stance's start; no residual before that stance has had one (``WALK_RESIDUALS`` uses it).
        With ``per_stance`` each mode's estimator is evaluated at the latest sample of its own stance (zero
        before it has one): the other stance's fit, evaluated at this stance's sample, extrapolates across
        the feet and threw the robot 1.3 s after the take-over on flat ground. It still falls there, 3 s
        after it: when a stance starts, its window holds only the end of its previous phase."""
        g = self.config.residual_gain
        if self.config.residual_use == "offset":
            last = getattr(self, "last_z", None)
            switch = last is not None and last[0] != stances[0]
            if last is None or (switch and self.config.offset_at_switch == "none"):
                return None
            if switch and self.config.offset_at_switch == "hold" and self.held is not None:
                return self.held
            if switch and self.config.offset_at_switch == "stride":
                return self.stride_prior.get(stances[0])
            offs = np.zeros((len(stances), 12))
            for k, s in enumerate(stances):
                point = self.last_z_of.get(s) if self.config.per_stance else last[1:]
                if point is not None:
                    a, b, c = self._get(self.config.residual_structure, s).estimate()
                    offs[k] = a @ point[0] + b @ point[1] + c
            out = (np.zeros((len(stances), 12, 15)), np.zeros((len(stances), 12, 5)), g * offs)
            if not switch:
                self.held = out
                if self._prior_stance != stances[0]:  # the first solve within this stance
                    self.stride_prior[stances[0]] = out
                    self._prior_stance = stances[0]
            return out
        est = [self._get(self.config.residual_structure, s).estimate() for s in stances]
        return tuple(g * np.stack([e[k] for e in est]) for k in range(3))


class MpcModule:
    """``ocp.SrbdMpc`` at ``mpc_rate`` and at every stance switch; holds the plan between solves."""

    def __init__(self, config: StackConfig, model):
        from ocp.mpc import SrbdMpc

        self.config = config
        self.model = model
        self.mpc = SrbdMpc(model, config.mpc, solver=config.solver)
        self.soft_mpc = None  # the same QP with a soft reach box, for pinned re-plans out of reach
        if config.pin_reach_slack > 0:
            self.soft_mpc = SrbdMpc(model, config.mpc.replace(reach_slack=config.pin_reach_slack),
                                    solver=config.solver)
        self.reset()

    def reset(self) -> None:
        self.mpc.reset()
        if self.soft_mpc is not None:
            self.soft_mpc.reset()
        self.solution = None
        self.t_solve = -np.inf
        self.solves = 0
        self.failures = 0
        self.soft_solves = 0
        self.solved_now = False

    def due(self, t: float, switched: bool, tick: int) -> bool:
        return self.solution is None or switched or tick % self.config.mpc_period_ticks == 0

    def update(self, t: float, x, stance: str, phase: float, stance_foot, reference_xy, residuals,
               ground_height, footholds, previous_ground=None, foothold_regions=None, velocity=None,
               soft_box: bool = False, foothold_y_bounds=None):
        """One solve (straight away on the soft-box QP with ``soft_box``, if there is one), kept as the plan
        followed."""
        if velocity is None:
            velocity = (self.config.speed, self.config.lateral_speed)
        args = dict(phase=phase, stance=stance, stance_foot=stance_foot, velocity=velocity,
                    residuals=residuals, ground_height=ground_height, reference_xy=reference_xy,
                    footholds=footholds, previous_ground=previous_ground, foothold_regions=foothold_regions,
                    foothold_y_bounds=foothold_y_bounds)
        if soft_box and self.soft_mpc is not None:
            sol = self.soft_mpc.solve(x, **args)
            self.soft_solves += 1
            return self._followed(t, sol)
        sol = self.mpc.solve(x, **args)
        # only a certified-infeasible pin (or free solve, with reach_slack_free): a max-iteration stop is not
        # evidence that the box cannot be met.
        # The hard MPC's fallback plan (for its next failure) stays its own last fresh plan.
        if self.soft_mpc is not None and sol.status == "infeasible" and (
                footholds is not None or self.config.reach_slack_free):
            soft = self.soft_mpc.solve(x, **args)
            self.soft_solves += 1
            if soft.ok:
                sol = soft
        return self._followed(t, sol)

    def _followed(self, t: float, sol):
        self.solution = sol
        self.t_solve = t
        self.solves += 1
        self.failures += int(not sol.ok)
        return sol

    def input_at(self, t: float) -> np.ndarray:
        return self.solution.input_at(t - self.t_solve)

    def state_at(self, t: float) -> np.ndarray:
        return self.solution.state_at(t - self.t_solve)


# ----------------------------------------------------------------------------------------------------------
class ControllerStack:
    """The full controller: ``reset(sim)``, ``update(t, obs, tick, sim) -> tau``, ``observe(...)``."""

    def __init__(self, config: StackConfig, cassie=None):
        from ocp.osc import LowLevelController, OscConfig
        from srbd.cassie import load_cassie
        from srbd.model import SrbdModel
        from srbd.params import SrbdParams

        if not isinstance(config, StackConfig):
            raise ValueError(f"config must be a StackConfig, got {type(config).__name__}")
        self.config = config
        self.cassie = load_cassie() if cassie is None else cassie
        self.params = SrbdParams.from_cassie(self.cassie)
        # each lane's foot lines lie this far (m) either side of it: by default half the standing pose's
        # foot separation (0.135 m), though walking at 0.5 m/s the feet land 0.074 m either side of the CoM
        self.lane_half_width = (config.lane_half_width if config.lane_half_width > 0
                                else 0.5 * abs(float(self.params.feet[0, 1] - self.params.feet[1, 1])))
        self.model = SrbdModel(self.params)  # the report's nominal model: estimator labels
        self.mpc_model = SrbdModel(self.params, variant=config.model_variant)
        osc_cfg = OscConfig(stance_force=config.stance_force, w_force=config.w_force,
                            friction=config.osc_friction, swing_height=config.swing_height,
                            impact_invariant=config.impact_invariant,
                            swing_step_profile=config.swing_step_profile,
                            swing_down_speed=config.swing_down_speed,
                            w_com_sagittal=1.0 if config.com_tracking else 0.0)
        self.osc = LowLevelController.from_cassie(self.cassie, osc_cfg)
        self.gait = GaitScheduler(config)
        self.perception = PerceptionModule(config)
        self.residual = ResidualModule(config, self.model)
        self.mpc = MpcModule(config, self.mpc_model)
        self.timers = Timers()
        self.height = float(config.mpc.height if config.mpc.height is not None
                            else self.params.com[2] - self.params.feet[:, 2].mean())
        self.reset()

    # ------------------------------------------------------------------------------------------------
    def reset(self, sim=None) -> None:
        """Forget everything; with ``sim``, take the start pose (home CoM, foot heights) from it."""
        self.gait.reset()
        self.perception.reset()
        self.residual.reset()
        self.mpc.reset()
        self.timers = Timers()
        self.tau = np.zeros(len(self.osc.tau_limit))
        self.plan = None
        self.home = None
        self.swing_target = None
        self.foot_centre = {}
        self.last_sample = None
        self.touchdowns: list[tuple[float, str, np.ndarray, np.ndarray]] = []
        self.touchdown_steppable: list[bool] = []
        self._prev_mode = "double"
        self._target_frozen = None
        self._liftoff_ground = None
        self._touchdown_force = None  # touchdown_force_ramp: the stance foot's force at the switch (3,), N
        self.lane_target = 0.0
        self.lane_offset = 0.0
        self.lane_velocity = 0.0  # m/s: the reference path's sideways speed while it changes lane
        self._lane_progress = 0.0  # lane_change_slowdown: the reference path's forward travel (m)
        self._lane_time = None
        self.lane_changes = 0
        self._lane_counted = 0.0
        self.lane_path = None  # lane_planner="path": the last planned (x, y) of the path (n, 2), m
        self.footstep_plan = None  # the last perception.footsteps.FootstepPlan
        self._footstep_previous = None  # (lift-off time, first foothold xy) of the last plan
        self.footstep_unsafe = 0  # plans whose pinned footholds were not all on seen safe cells
        self.touchdowns_advanced = 0  # stances whose touchdown step_timing_advance moved earlier
        self.touchdown_advance_s = 0.0  # their advances, summed (s)
        self._advanced_swing = None
        self._safe_swing_target = None  # (lift-off time, foothold (3,)): swing_to_safe_foothold's target
        self.safe_swing_stances = 0  # stances in which the swing foot went to a foothold the plan did not
        self.swing_heights_from_map = 0  # swings whose target height swing_target_from_map corrected
        self.fallback_stances = 0  # swings in which no whole foot fitted within foothold_search_radius
        self._fallback_swing = None  # the lift-off time of the last such swing
        self.capture_reorders = 0  # checks in which foothold_capture put another candidate first
        self.sagittal_reorders = 0  # checks in which foothold_sagittal_capture put another candidate first
        self.corridor_solves = 0  # MPC steps whose free plan stepped beyond foothold_corridor, solved in it
        self.corridor_infeasible = 0  # of those, the steps with no plan inside it (the free one followed)
        self._height_corrected_swing = -np.inf  # the lift-off time of the last such swing
        self._map_height_key = None  # (plan, perception updates, the map's height at its swing target)
        self.gated_pins = 0  # pinned re-plans foothold_cost_gate found too costly
        self.gated_pins_replaced = 0  # ... and replaced by another candidate's re-plan
        self.gated_pins_soft = 0  # ... re-planned with the soft reach box (with pin_reach_slack)
        if sim is not None:
            q, v = sim.state()
            self.osc.set_nominal(q)
            self.osc.compute_terms(q, v)
            self.home = self.osc.com[:2].copy()
            ground = float(np.mean([self.osc.foot_position(f)[2] for f in ("left", "right")]))
            self.perception.prime(self.home, ground)

    def reference_xy(self, t: float) -> np.ndarray:
        """Desired CoM (x, y) now: the start position moving with the command from the MPC's take-over
        (plus the lane offset in y, ``lane_offsets``)."""
        cfg = self.config
        tau = max(t - cfg.start_time, 0.0)
        out = self.home + np.array([cfg.speed, cfg.lateral_speed]) * tau
        if cfg.lane_offsets:
            out[1] += self._advance_lane(t)
        if cfg.lane_change_slowdown != 1.0:
            out[0] = self.home[0] + self._lane_progress
        return out

    def forward_speed(self, moving: bool | None = None) -> float:
        """The reference path's forward speed (m/s): ``speed``, times ``lane_change_slowdown`` while the
        lane reference has not reached the chosen lane (now, or as ``moving`` says)."""
        if moving is None:
            moving = abs(self.lane_target - self.lane_offset) > 1e-9
        return self.config.speed * (self.config.lane_change_slowdown if moving else 1.0)

    def _mpc_reference(self, t: float, x) -> np.ndarray:
        """The reference CoM (x, y) given to the MPC: :meth:`reference_xy`, with y clipped to within
        ``lateral_error_limit`` of the measured CoM y."""
        ref = self.reference_xy(t)
        limit = self.config.lateral_error_limit
        if limit is not None:
            ref[1] = float(np.clip(ref[1], x[1] - limit, x[1] + limit))
        return ref

    def lane_feedforward(self, t: float, x) -> float:
        """The lane change's sideways velocity (m/s) for the MPC's reference: ``lane_velocity``, or with
        ``lane_velocity_gate`` 0 once the measured CoM y (``x[1]``) has reached or passed the lane changed to
        (the path's y plus ``lane_target``)."""
        v = self.lane_velocity
        if not self.config.lane_velocity_gate or v == 0.0 or self.home is None:
            return v
        ahead = self._path_y(t) + self.lane_target - float(x[1])  # towards the lane, m
        return v if np.sign(v) * ahead > 0 else 0.0

    def _return_velocity(self, t: float, x) -> float:
        """Sideways velocity (m/s) added to the MPC's reference towards the reference path:
        (path y − CoM y), less ``lateral_return_deadband`` towards 0, / 1 s, clipped to
        ± ``lateral_return_speed`` (0: off). The position carrot (``lateral_error_limit``) alone left a
        robot pushed off the walkway walking 3.8 m beside it."""
        cap = self.config.lateral_return_speed
        if cap <= 0 or self.home is None:
            return 0.0
        error = self.reference_xy(t)[1] - float(x[1])
        beyond = np.sign(error) * max(abs(error) - self.config.lateral_return_deadband, 0.0)
        return float(np.clip(beyond, -cap, cap))

    def _advance_lane(self, t: float) -> float:
        """The lane offset (m) at ``t``: towards the chosen lane at most ``lane_rate`` m/s."""
        if self._lane_time is not None and t > self._lane_time:
            if self.config.lane_change_slowdown != 1.0:  # the forward travel, at the interval start's speed
                start = self.config.start_time
                self._lane_progress += self.forward_speed() * max(t - max(self._lane_time, start), 0.0)
            step = self.config.lane_rate * (t - self._lane_time)
            self.lane_offset += float(np.clip(self.lane_target - self.lane_offset, -step, step))
            gap = self.lane_target - self.lane_offset
            self.lane_velocity = float(np.sign(gap)) * self.config.lane_rate if abs(gap) > 1e-9 else 0.0
        if self._lane_time is None or t > self._lane_time:
            self._lane_time = t
        return self.lane_offset

    def choose_lane(self, t: float, com_xy) -> float:
        """Pick the lane (``lane_offsets``) from the current map: the one whose foot lines stay clear of
        measured not-steppable cells furthest ahead (up to ``lane_lookahead``); returns its offset (m)."""
        cfg = self.config
        pmap = self.perception.planner.map if self.perception.planner is not None else None
        if not cfg.lane_offsets or pmap is None or self.home is None:
            return self.lane_target
        if cfg.lane_planner == "path":
            return self._plan_lane_path(t, com_xy, pmap)
        candidates, clear = self.lane_clearances(t, com_xy, pmap)
        # the clearest lane wins, ties (within 5 cm) go to the lane nearest to 0 and to the current one
        best = max(clear)
        threshold = best - 0.05
        current = clear[candidates.index(self.lane_target)] if self.lane_target in candidates else None
        nearly_clearest = current is not None and current >= best - cfg.lane_switch_margin
        if nearly_clearest:
            threshold = min(threshold, current)  # the current lane is nearly the clearest: keep it or go
            # towards 0 (a step edge crosses every lane; its jagged image must not shift the path)
        if nearly_clearest and cfg.lane_keep_current:
            d = self.lane_target  # no return towards 0 just past a hole, to change again at the next one
        else:
            d = next(d for d, c in zip(candidates, clear) if c >= threshold)
        if cfg.lane_line_tiebreak:
            # the tie's lanes by how far their foot lines themselves stay clear; max keeps the first
            tie = [k for k, c in enumerate(clear) if c >= threshold]
            _, lines = self.lane_clearances(t, com_xy, pmap, clearance=0.5 * pmap.height_map.cell_size)
            k = max(tie, key=lambda k: lines[k])
            if lines[k] > lines[candidates.index(d)] + cfg.lane_switch_margin:
                d = candidates[k]
        if cfg.lane_depth_tiebreak:
            # the tie's lanes by how deep their foot lines run into the obstacles; min keeps the first
            tie = [k for k, c in enumerate(clear) if c >= threshold]
            depths = self.lane_depths(t, com_xy, pmap, [candidates[k] for k in tie])
            j = int(np.argmin(depths))
            if depths[j] < depths[tie.index(candidates.index(d))] - cfg.lane_depth_margin:
                d = candidates[tie[j]]
        if d != self.lane_target:
            self.lane_changes += 1
        self.lane_target = float(d)
        return self.lane_target

    def lane_clearances(self, t: float, com_xy, pmap, clearance: float | None = None
                        ) -> tuple[list[float], list[float]]:
        """The candidate lane offsets (m, in the order ``choose_lane`` breaks ties) and how far ahead of the
        CoM (m, capped at ``lane_lookahead``) each one's foot lines, widened by ``clearance`` (m; None =
        ``lane_clearance``) either side, stay clear of ``lane_obstacles`` on the map snapshot ``pmap`` (with
        ``"hazard"``, 0 for a lane whose lines widened by ``lane_clearance`` run off the map); with
        ``lane_sweep`` the foot lines are those of the change itself, from the current lane offset towards
        the candidate at ``lane_rate`` per the forward speed."""
        cfg = self.config
        clearance = cfg.lane_clearance if clearance is None else float(clearance)
        X, Y = pmap.height_map.centers()
        blocked = self._lane_obstacles(pmap)
        ahead = (X >= com_xy[0] - 0.1) & (X <= com_xy[0] + cfg.lane_lookahead)
        half = self.lane_half_width
        base_y = self._path_y(t)
        candidates = sorted(cfg.lane_offsets, key=lambda d: abs(d) + abs(d - self.lane_target))
        forward = self.forward_speed(moving=True)
        clear = []
        y_lo, y_hi = float(Y.min()), float(Y.max())
        reach = half + cfg.lane_clearance  # whether a lane is seen does not depend on the width checked
        for d in candidates:
            off_map = base_y + d - reach < y_lo or base_y + d + reach > y_hi
            if off_map and cfg.lane_obstacles == "hazard":  # (~steppable marks the map's edge itself)
                clear.append(0.0)  # a foot line off the map: not seen, so not clear
                continue
            band = ahead & blocked & self._lane_band(X, Y, com_xy, base_y, d, forward, clearance)
            clear.append(min(float((X[band] - com_xy[0]).min()), cfg.lane_lookahead) if band.any()
                         else cfg.lane_lookahead)
        return candidates, clear

    def _lane_band(self, X, Y, com_xy, base_y: float, d: float, forward: float, clearance: float):
        """(ny, nx) bool: the cells within ``clearance`` (m) of lane ``d``'s two foot lines (with
        ``lane_sweep``, of the change towards it from the current lane offset)."""
        cfg = self.config
        offset = d
        if cfg.lane_sweep and forward > 1e-6:
            # the lane reference reaches d after |gap| / lane_rate s, forward · that m ahead
            gap = d - self.lane_offset
            moved = np.clip(X - com_xy[0], 0.0, None) * (cfg.lane_rate / forward)
            offset = self.lane_offset + np.sign(gap) * np.minimum(moved, abs(gap))
        half = self.lane_half_width
        return ((np.abs(Y - (base_y + offset + half)) <= clearance)
                | (np.abs(Y - (base_y + offset - half)) <= clearance))

    def lane_depths(self, t: float, com_xy, pmap, candidates) -> list[float]:
        """How deep (m) each lane ``d`` of ``candidates`` runs into ``lane_obstacles`` within
        ``lane_lookahead`` ahead of the CoM: the largest distance, over the cells its foot lines cross
        (within half a cell), from an obstacle cell to the nearest cell that is none (Euclidean distance
        transform of the obstacle mask; 0 for lines that meet no obstacle). It is about how far the foot
        repair has to move a foothold on that line sideways or along to reach a cell clear of the
        obstacle."""
        cfg = self.config
        hm = pmap.height_map
        X, Y = hm.centers()
        blocked = self._lane_obstacles(pmap)
        # distance (cells) from each blocked cell to the nearest free one; off the image counts as blocked
        depth = cv2.distanceTransform(blocked.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        depth = depth.astype(float) * hm.cell_size
        ahead = (X >= com_xy[0] - 0.1) & (X <= com_xy[0] + cfg.lane_lookahead)
        base_y = self._path_y(t)
        forward = self.forward_speed(moving=True)
        out = []
        for d in candidates:
            cells = ahead & self._lane_band(X, Y, com_xy, base_y, d, forward, 0.5 * hm.cell_size)
            out.append(float(depth[cells].max()) if cells.any() else 0.0)
        return out

    def corridor_y(self, t: float) -> tuple[float, float] | None:
        """The (lo, hi) world y (m) the foot centres keep to at ``t`` (``foothold_corridor`` about the
        reference path's centre line), or None when it is off or before the reset."""
        half = self.config.foothold_corridor
        if half <= 0 or self.home is None:
            return None
        centre = self._path_y(t)
        return centre - half, centre + half

    def _path_y(self, t: float) -> float:
        """The reference path's y (m) at ``t``, before its lane offset."""
        return float(self.home[1] + self.config.lateral_speed * max(t - self.config.start_time, 0.0))

    def _lane_obstacles(self, pmap):
        """(ny, nx) bool: the cells ``lane_obstacles`` names, of the map snapshot ``pmap``."""
        if self.config.lane_obstacles == "hazard":
            # the terrain's own obstacles: ~steppable's foot-disc erosion also marks the map's edge, a ring
            # 6 cm wide at |y - y_com| = 0.55 m, so every lane beyond ±0.3 m looks blocked just behind the
            # CoM and the choice can flip back to a blocked lane (potholes seed 0)
            return self.perception.planner.hazard()
        return pmap.height_map.known & ~pmap.steppable

    def _plan_lane_path(self, t: float, com_xy, pmap) -> float:
        """``lane_planner="path"``: the cheapest lateral path from the CoM's y over the slices ahead (see
        ``StackConfig``); stores it in ``lane_path`` and returns the lane target (m, from the reference
        path)."""
        cfg = self.config
        hm = pmap.height_map
        X, Y = hm.centers()
        blocked = self._lane_obstacles(pmap)
        half = self.lane_half_width
        path_y = self._path_y(t)
        dx, dy = 0.1, hm.cell_size
        n = max(int(np.ceil(cfg.lane_lookahead / dx - 1e-9)), 1)
        J = int(round(cfg.lane_walkway / dy))
        ys = path_y + dy * np.arange(-J, J + 1)
        # hit[k, j]: an obstacle cell overlapping slice k (com_x + k dx ± dx/2) within the clearance of a
        # foot line of a CoM at ys[j]; slice 0 is where the feet already are. A cell on a slice boundary
        # counts in both.
        hit = np.zeros((n + 1, ys.size), dtype=bool)
        bx, by = X[blocked] - com_xy[0], Y[blocked]
        near = np.zeros((by.size, ys.size), dtype=bool)
        for side in (1.0, -1.0):
            near |= np.abs(by[:, None] - (ys[None, :] + side * half)) <= cfg.lane_clearance
        for edge in (-0.5, 0.5):
            k_of = np.floor((bx + edge * (dy - 1e-6)) / dx + 0.5).astype(int)
            keep = (k_of >= 1) & (k_of <= n)
            np.logical_or.at(hit, k_of[keep], near[keep])
        if cfg.lane_obstacles == "hazard":  # a foot line off the map is not seen, so not clear
            y_lo, y_hi = float(Y.min()), float(Y.max())
            hit[1:, (ys - half - cfg.lane_clearance < y_lo) | (ys + half + cfg.lane_clearance > y_hi)] = True
        node = dx * cfg.lane_center_weight * np.abs(ys - path_y)[None, :] + cfg.lane_block_cost * hit
        shift = int(np.floor(cfg.lane_rate * dx / max(cfg.speed, 1e-3) / dy + 1e-9))
        shift = min(shift, ys.size - 1)
        j0 = int(np.argmin(np.abs(ys - float(com_xy[1]))))
        value = np.full(ys.size, np.inf)
        value[j0] = 0.0
        parent = np.zeros((n + 1, ys.size), dtype=int)
        idx = np.arange(ys.size)
        for k in range(1, n + 1):
            best = np.full(ys.size, np.inf)
            arg = idx.copy()
            for s in range(-shift, shift + 1):  # from j - s to j; a tie keeps the source tried first (+y)
                src = idx - s
                ok = (src >= 0) & (src < ys.size)
                cand = np.full(ys.size, np.inf)
                cand[ok] = value[src[ok]]
                better = cand < best - 1e-12
                best = np.where(better, cand, best)
                arg = np.where(better, src, arg)
            value = best + node[k]
            parent[k] = arg
        j = int(np.argmin(value))
        route = [j]
        for k in range(n, 0, -1):
            j = int(parent[k, j])
            route.append(j)
        route = np.array(route[::-1])
        self.lane_path = np.column_stack([com_xy[0] + dx * np.arange(n + 1), ys[route]])
        k_preview = min(int(round(cfg.lane_preview / dx)), n)
        target = float(ys[route[k_preview]] - path_y)
        self._advance_lane(t)
        if cfg.lateral_error_limit is not None:  # the path starts at the CoM: so does its reference
            rel = float(com_xy[1]) - path_y
            self.lane_offset = float(np.clip(self.lane_offset, rel - cfg.lateral_error_limit,
                                             rel + cfg.lateral_error_limit))
        if abs(target - self._lane_counted) >= 0.05:  # counted as a lane change: a move of 5 cm or more
            self.lane_changes += 1
            self._lane_counted = target
        self.lane_target = target
        return self.lane_target

    def reference_state(self, t: float) -> np.ndarray:
        """The MPC's desired state now (12): reference CoM xy, stance-foot height + CoM height, level
        attitude, the commanded velocity, zero angular velocity (double support: the middle of the feet)."""
        cfg = self.config
        xr = np.zeros(12)
        if self.home is None or not self.foot_centre:
            return xr
        mode = self.gait.mode
        z = self.foot_centre[mode][2] if mode != "double" else 0.5 * (
            self.foot_centre["left"][2] + self.foot_centre["right"][2])
        xr[:2] = self.reference_xy(t)
        xr[2] = (self._ramped_ground(t, z) if mode != "double" else z) + self.height
        if t >= cfg.start_time:
            xr[6:8] = (self.forward_speed(), cfg.lateral_speed)
        return xr

    def _ramped_ground(self, t: float, stance_z: float) -> float:
        """Ground (m) under the CoM height reference in single stance: the stance foot's height, ramped from
        the lift-off height of the swing foot over ``mpc.height_ramp`` s after the switch (as the MPC's)."""
        ramp = self.config.mpc.height_ramp
        if ramp <= 0 or self._liftoff_ground is None:
            return stance_z
        s = min(max((t - self.gait.fsm.swing_start) / ramp, 0.0), 1.0)
        return self._liftoff_ground + (stance_z - self._liftoff_ground) * s * s * (3.0 - 2.0 * s)

    def _reference_residual(self, stances, x, r0):
        """Extra residual moving the MPC's linearization from the static point to the current state."""
        out_a, out_b, out_c = [], [], []
        for i, s in enumerate(stances):
            a0, b0, c0 = self.mpc_model.linearize(s)
            xr = np.array(x, float)
            if i == 0:
                r = np.asarray(r0, float)
            else:
                r = xr[:3] + (self.params.feet[1 if s == "right" else 0] - self.params.com)
                r[2] = r0[2]
            xr[3:5] = 0.0  # level reference attitude (roll, pitch), current yaw and rates
            from srbd.params import weight_supporting_force

            f = weight_supporting_force(self.params.mass, xr[:3], r, self.params.gravity)
            u = np.concatenate([f, [0.0, 0.0]])
            a, b, c = self.mpc_model.linearize_at(xr, r, u)
            out_a.append(a - a0)
            out_b.append(b - b0)
            out_c.append(c - c0)
        return np.stack(out_a), np.stack(out_b), np.stack(out_c)

    def update(self, t: float, obs: Observation, tick: int, sim=None) -> np.ndarray:
        """One control tick at sim time ``t``: returns the joint torques (10,)."""
        cfg = self.config
        timers = self.timers
        if tick % cfg.control_decimation != 0 and self.plan is not None:
            return self.tau
        t0 = time.perf_counter()
        osc = self.osc
        osc.compute_terms(obs.q, obs.v)
        if self.home is None:
            self.home = osc.com[:2].copy()
        forces = {f: float(c.force[2]) for f, c in obs.contacts.items()}
        mode = self.gait.update(t, forces)
        for f in ("left", "right"):
            self.foot_centre[f] = osc.foot_position(f)
        if self._prev_mode != "double" and mode != self._prev_mode and self.swing_target is not None:
            landed = "right" if self._prev_mode == "left" else "left"
            self.touchdowns.append((t, landed, self.foot_centre[landed].copy(), self.swing_target.copy()))
            if self.perception.planner is not None:  # the map as it was when the foot landed
                ok = self.perception.planner.is_steppable(self.foot_centre[landed][None, :2])[0]
                self.touchdown_steppable.append(bool(ok))
        if mode != self._prev_mode:
            self._target_frozen = None
            if mode != "double":  # the swing foot's height at lift-off: the ground the CoM ramps from
                self._liftoff_ground = float(self.foot_centre["right" if mode == "left" else "left"][2])
                self._touchdown_force = np.array(obs.contacts[mode].force, dtype=float)
        self._prev_mode = mode
        R, _ = osc.base_pose()
        yaw = float(np.arctan2(R[1, 0], R[0, 0]))
        timers.add("gait", time.perf_counter() - t0)

        if mode == "double":
            mid = 0.5 * (self.foot_centre["left"] + self.foot_centre["right"])
            first = self.foot_centre[cfg.first_stance]
            w = self.gait.shift_weight(t)
            from ocp.osc import make_plan

            com_z = float(mid[2] + self.height)
            plan = make_plan(stance="double", com_height=com_z, pelvis_rpy=[0.0, 0.0, 0.0],
                             com_xy=(mid + w * (first - mid))[:2])
        else:
            plan = self._single_stance_plan(t, obs, mode, tick, sim, yaw)
        self.plan = plan
        t1 = time.perf_counter()
        self.tau = osc.update(t, obs.q, obs.v, plan, terms_ready=True)
        timers.add("osc", time.perf_counter() - t1)
        return self.tau

    def _single_stance_plan(self, t, obs, mode, tick, sim, yaw):
        from ocp.osc import make_plan

        cfg = self.config
        timers = self.timers
        stance_foot = self.foot_centre[mode].copy()
        # perception
        tp = time.perf_counter()
        if sim is not None and self.perception.update(t, sim, float(stance_foot[2])):
            if cfg.lane_offsets:
                self.choose_lane(t, obs.x[:2])
            timers.add("perception", time.perf_counter() - tp)
        # MPC
        self.mpc.solved_now = False
        if self.mpc.due(t, self.gait.switched, tick):
            tm = time.perf_counter()
            phase = self.gait.phase(t)
            if cfg.step_timing_advance > 0 and self.gait.fsm.planned_touchdown is not None:
                # the MPC's stance ends at the (possibly advanced) planned touchdown
                phase = max(cfg.mpc.mode_duration - (self.gait.fsm.planned_touchdown - t), 0.0)
            stances = self.mpc.mpc.gait.plan(phase, mode).stances
            residuals = None
            if cfg.residuals:
                te = time.perf_counter()
                residuals = self.residual.residuals_for_mpc(stances)
                timers.add("estimator", time.perf_counter() - te)
            if cfg.linearization == "reference":
                ref = self._reference_residual(stances, obs.x, stance_foot)
                residuals = ref if residuals is None else tuple(a + b for a, b in zip(residuals, ref))
            ground = None
            if self.perception.enabled:
                ground = self.perception.height_fn(float(stance_foot[2]))
            reference = self._mpc_reference(t, obs.x)
            velocity = (self.forward_speed(),
                        cfg.lateral_speed + self.lane_feedforward(t, obs.x) + self._return_velocity(t, obs.x))
            corridor = self.corridor_y(t)
            y_bounds = None  # the corridor binds only once the free plan steps beyond it (see below)

            def replan(footholds=None, regions=None, soft_box=False):
                """One MPC solve of this step, with the given foothold pins or boxes (``soft_box``: with
                the soft reach box of ``pin_reach_slack``)."""
                return self.mpc.update(t, obs.x, mode, phase, stance_foot, reference, residuals, ground,
                                       footholds, self._liftoff_ground, foothold_regions=regions,
                                       velocity=velocity, soft_box=soft_box, foothold_y_bounds=y_bounds)

            sol = replan()
            if corridor is not None and sol.ok and not _within_y(sol.footholds[1:, 1], corridor, 1e-6).all():
                # bounded only when it binds: an inactive bound still moves an interior-point solution
                # (by ~1e-4 m), and the run would part from the one without the corridor at once
                y_bounds = corridor
                self.corridor_solves += 1
                bounded = replan()
                if bounded.ok:
                    sol = bounded
                else:  # no plan keeps to it (the CoM beyond its edge): the free plan, followed again
                    y_bounds = None
                    self.corridor_infeasible += 1
                    self.mpc.solution = sol
            if self.perception.enabled and sol.ok:
                if cfg.footstep_plan:
                    self._plan_footsteps(replan, mode, stance_foot, sol, yaw)
                else:
                    self._perceive_foothold(replan, mode, stance_foot, sol, yaw, x=obs.x, y_bounds=corridor)
            self.mpc.solved_now = True
            if cfg.step_timing_advance > 0:
                self._advance_touchdown(t, self.mpc.solution)
            timers.add("mpc", time.perf_counter() - tm)
        sol = self.mpc.solution
        u = self._ramped_input(t, self.mpc.input_at(t))
        swing_phase = (t - self.gait.fsm.swing_start) / cfg.mpc.mode_duration
        target = self._swing_target_of(sol)
        if self._target_frozen is not None and swing_phase > cfg.freeze_fraction:
            target = self._target_frozen
        self._target_frozen = target
        self.swing_target = target
        touchdown = self.gait.fsm.planned_touchdown if cfg.swing_duration is None \
            else self.gait.fsm.swing_start + cfg.swing_duration
        xdes = self.mpc.state_at(t)
        apex = cfg.swing_height
        if cfg.swing_apex_above_higher and self._liftoff_ground is not None:
            apex += 0.5 * abs(float(target[2]) - self._liftoff_ground)
        return make_plan(stance=mode, force=u[:3], moment=np.array([0.0, u[3], u[4]]),
                         swing_target=target, liftoff_time=self.gait.fsm.swing_start,
                         touchdown_time=touchdown, swing_height=apex,
                         com_height=float(xdes[2]) if cfg.height_from_plan
                         else float(self._ramped_ground(t, float(stance_foot[2])) + self.height),
                         pelvis_rpy=[0.0, 0.0, 0.0],
                         com_xy=xdes[:2] if cfg.com_tracking else None,
                         com_velocity=xdes[6:9] if cfg.com_tracking else None)

    def _ramped_input(self, t: float, u: np.ndarray) -> np.ndarray:
        """The wrench (5,) sent to the OSC: the MPC's ``u``, or with ``touchdown_force_ramp`` within that
        many s of the stance switch, the force blended linearly from the measured touchdown force and the
        moment from zero."""
        ramp = self.config.touchdown_force_ramp
        if ramp <= 0 or self._touchdown_force is None:
            return u
        s = min(max((t - self.gait.fsm.swing_start) / ramp, 0.0), 1.0)
        out = np.array(u, dtype=float)
        out[:3] = self._touchdown_force + s * (out[:3] - self._touchdown_force)
        out[3:] *= s
        return out

    def _advance_touchdown(self, t: float, sol) -> None:
        """``step_timing_advance``: the planned touchdown ``step_timing_advance`` s earlier (not before
        ``step_timing_min_swing`` after lift-off, nor within one MPC period of now) when the plan's next
        foothold is on a lateral face of its reach box at the touchdown knot, and level (1 cm) with the
        swing foot's lift-off."""
        cfg = self.config
        margin = sol.info.get("reach_margin") if sol.ok and not sol.shifted else None
        if margin is None or not margin[0, 0, 1] < REACH_ACTIVE:
            return
        if self._liftoff_ground is not None and abs(float(sol.swing_target[2]) - self._liftoff_ground) > 0.01:
            return  # a swing up or down a step keeps its full time (a hurried one caught the riser)
        fsm = self.gait.fsm
        earliest = max(fsm.swing_start + cfg.step_timing_min_swing, t + 1.0 / cfg.mpc_rate)
        advanced = max(fsm.planned_touchdown - cfg.step_timing_advance, earliest)
        if advanced < fsm.planned_touchdown:
            if self._advanced_swing != fsm.swing_start:  # the first advance of this stance
                self._advanced_swing = fsm.swing_start
                self.touchdowns_advanced += 1
            self.touchdown_advance_s += fsm.planned_touchdown - advanced
            fsm.planned_touchdown = advanced

    def _plan_footsteps(self, replan, mode, stance_foot, sol, yaw) -> None:
        """``footstep_plan`` footholds planned jointly on the map (``perception.footsteps``) near the MPC's
        own ones (past the horizon: the same foot's nominal one a stride on); unless the MPC's own already
        are the plan, the first ``footstep_pins`` are given to a re-plan: with ``footstep_region`` as safe
        boxes round them, else (or when that is infeasible) pinned, then only the first when that is
        infeasible too. ``replan(footholds, regions)`` is one MPC solve of this step."""
        from perception.footsteps import FootstepPlannerConfig, plan_footsteps

        cfg = self.config
        perception = self.perception
        if perception.planner.map is None:
            return
        perception.queries += 1
        own = np.asarray(sol.footholds, float)[1:]
        horizon = 1 if cfg.footstep_nominal == "stride" else len(own)
        seq = [np.asarray(stance_foot, float)[:2], *own[:horizon, :2]]
        stride = 2.0 * cfg.mpc.mode_duration * np.array([self.forward_speed(),
                                                          cfg.lateral_speed + self.lane_velocity])
        while len(seq) < cfg.footstep_plan + 1:
            seq.append(seq[-2] + stride)
        nominal = np.array(seq[1 : cfg.footstep_plan + 1])
        liftoff = self.gait.fsm.swing_start
        previous = None
        if self._footstep_previous is not None and self._footstep_previous[0] == liftoff:
            previous = self._footstep_previous[1]
        safe, possible = perception.foot_masks(yaw, cfg.foothold_footprint)
        config = FootstepPlannerConfig(radius=cfg.footstep_radius, along_scale=cfg.footstep_along_scale)
        plan = plan_footsteps(perception.planner.map, safe, possible, seq[0], 1 if mode == "right" else -1,
                              nominal, yaw, config, previous)
        self.footstep_plan = plan
        self._footstep_previous = (liftoff, plan.footholds[0].copy())
        pins = min(cfg.footstep_pins, len(own), len(plan.footholds))
        pinned = np.full((pins, 3), np.nan)
        pinned[:, :2] = plan.footholds[:pins]
        heights = np.asarray(perception.planner.height(pinned[:, :2], default=np.nan), float)
        known = plan.status[:pins] == 0
        pinned[known, 2] = heights[known]  # (unseen: the MPC's ground function, as for its own footholds)
        self.footstep_unsafe += int(not np.all(known))
        moved = np.linalg.norm(pinned[:, :2] - own[:pins, :2], axis=1) > 1e-6
        perception.moved += int(moved[0])
        with np.errstate(invalid="ignore"):
            lifted = np.abs(pinned[:, 2] - own[:pins, 2]) > 0.005
        if not (moved.any() or (cfg.foothold_height_at_target and lifted.any())):
            return  # the MPC's own footholds are the plan
        if cfg.footstep_region > 0:
            # a box of safe foot centres round each planned foothold, inside which the MPC places the foot
            from perception.regions import safe_region

            boxes = np.full((pins, 2, 2), np.nan)
            grounds = pinned.copy()
            for i in np.flatnonzero(known):
                r = safe_region(perception.planner.map, pinned[i, :2], safe, max_move=0.0,
                                max_half_size=cfg.footstep_region)
                if r is not None:
                    boxes[i] = np.stack([r.lo, r.hi])
                    grounds[i] = (np.nan, np.nan, r.centre[2])
            if replan(grounds, boxes).ok:
                return
        if not replan(pinned).ok and pins > 1:
            replan(pinned[:1])

    def _swing_target_of(self, sol) -> np.ndarray:
        """The swing foot's target (3,), m, world: the followed plan's next foothold (its height the map's
        with ``swing_target_from_map``), or in this swing the safe foothold ``swing_to_safe_foothold`` keeps
        when the plan pinned to it was infeasible."""
        safe = self._safe_swing_target
        if safe is not None and safe[0] == self.gait.fsm.swing_start:
            return safe[1].copy()
        target = np.array(sol.swing_target, float)
        if self.config.swing_target_from_map and self.perception.planner is not None:
            # the map's height changes only with a plan or a map update: look it up once for each pair
            key = self._map_height_key
            if key is None or key[0] is not sol or key[1] != self.perception.updates:
                ground = float(self.perception.planner.height(target[:2], default=np.nan))
                self._map_height_key = key = (sol, self.perception.updates, ground)
            ground = key[2]
            if np.isfinite(ground) and abs(ground - target[2]) > 0.01:
                target[2] = ground
                start = self.gait.fsm.swing_start
                self.swing_heights_from_map += int(self._height_corrected_swing != start)
                self._height_corrected_swing = start
        return target

    def _perceive_foothold(self, replan, mode, stance_foot, sol, yaw, x=None, y_bounds=None) -> None:
        """The MPC's own next foothold checked against the map: on a not-steppable cell (or, with
        ``foothold_footprint``, a foot not wholly on level steppable cells) re-plan with it moved to the
        nearest safe one, pinned; on a steppable cell the map only gave its height (at the nominal foothold,
        or with ``foothold_height_at_target`` at the optimized one). With ``foothold_retries`` an infeasible
        pinned re-plan tries the next candidates (``foothold_min_width`` keeps them on the swing foot's side
        of the stance foot); with ``foothold_cost_gate`` a feasible one costing more than the gate times the
        free plan ``sol`` tries the next candidates. ``replan(footholds, regions)`` is one MPC solve of this
        step. ``x`` (12,): the measured state, for ``foothold_capture``; ``y_bounds`` (lo, hi) m: the
        corridor (:meth:`corridor_y`) the candidates keep to (None: any y)."""
        cfg = self.config
        perception = self.perception
        target = np.asarray(sol.swing_target, float)

        def in_corridor(c):  # c (n, 3): the candidates whose centres keep to foothold_corridor
            if y_bounds is None or len(c) == 0:
                return c
            return c[_within_y(c[:, 1], y_bounds, 1e-9)]

        def own_foothold_safe(safe) -> bool:  # safe (3,): the map's foothold for the MPC's target
            return np.linalg.norm(safe[:2] - target[:2]) <= 1e-6 and not (
                cfg.foothold_height_at_target and abs(safe[2] - target[2]) > 0.005)

        if cfg.foothold_region > 0 and cfg.foothold_footprint > 0 and perception.planner.map is not None:
            perception.queries += 1
            side = None
            if cfg.foothold_min_width > 0:
                side = (np.asarray(stance_foot, float)[:2], 1.0 if mode == "right" else -1.0,
                        cfg.foothold_min_width)
            regions = perception.safe_regions(target[:2], yaw, cfg.foothold_footprint, cfg.foothold_region,
                                              side, directions=cfg.foothold_region_choice)
            if regions:
                region = regions[0]
                if not region.moved and own_foothold_safe(region.centre):
                    return  # the MPC's own foothold is safe
                perception.moved += int(region.moved)

                def plan_in(r):
                    return replan(np.array([[np.nan, np.nan, r.centre[2]]]), np.stack([r.lo, r.hi])[None])

                # each candidate box is one QP; the MPC's own cost picks the box (a region choice by
                # enumeration, as mixed-integer footstep planners do with few regions)
                costs = []
                for r in regions:
                    sol_r = plan_in(r)
                    costs.append(sol_r.cost if sol_r.ok else np.inf)
                best = int(np.argmin(costs))
                if np.isfinite(costs[best]):
                    if best != len(regions) - 1:
                        plan_in(regions[best])  # leave the chosen plan as the MPC's current one
                    return
                # every box re-plan is infeasible: pin the nearest seed, as without regions
                replan(region.centre[None, :])
                return
        if cfg.foothold_footprint > 0:
            perception.queries += 1
            cands = in_corridor(perception.footprint_candidates(target[:2], yaw, cfg.foothold_footprint,
                                                                radius=cfg.foothold_search_radius))
            if len(cands) == 0 and self._fallback_swing != self.gait.fsm.swing_start:
                self._fallback_swing = self.gait.fsm.swing_start
                self.fallback_stances += 1
            if len(cands) == 0 and cfg.foothold_fallback_radius > cfg.foothold_search_radius:
                cands = in_corridor(perception.footprint_candidates(target[:2], yaw, cfg.foothold_footprint,
                                                                    radius=cfg.foothold_fallback_radius))
            if len(cands) == 0 and cfg.foothold_fallback_footprint > 0:
                cands = in_corridor(perception.footprint_candidates(
                    target[:2], yaw, cfg.foothold_fallback_footprint,
                    radius=max(cfg.foothold_search_radius, cfg.foothold_fallback_radius), half_width=0.0))
            # across the heading, towards the swing foot's side; and against the heading
            outward = np.array([-np.sin(yaw), np.cos(yaw)]) * (1.0 if mode == "right" else -1.0)
            backward = -np.array([np.cos(yaw), np.sin(yaw)])

            def kept_and_ranked(c):  # the min-width side rule, then the lateral ranking
                if cfg.foothold_min_width > 0 and len(c):
                    lateral = (c[:, :2] - np.asarray(stance_foot, float)[:2]) @ outward
                    c = c[lateral >= cfg.foothold_min_width]
                if max(cfg.foothold_inward_weight, cfg.foothold_outward_weight) > 1 and len(c) > 1:
                    c = self._rank_lateral(c, target, yaw, outward, cfg.foothold_inward_weight,
                                           cfg.foothold_outward_weight)
                return c

            cands = kept_and_ranked(cands)

            def capture_point(direction):  # m along direction (2, unit), predicted at the plan's touchdown
                return self.lateral_capture_point(x, stance_foot, direction, float(sol.touchdown_time),
                                                  float(np.linalg.norm(self.params.gravity)))

            if cfg.foothold_sagittal_capture and len(cands) and x is not None:
                # behind the capture point along the heading first: a foot landing at or beyond it stops the
                # CoM short of the foot, and the next step then has to go backwards
                first = cands[0]
                cands, _ = self._capture_first(cands, target, backward, capture_point(backward),
                                               cfg.foothold_sagittal_margin)
                self.sagittal_reorders += int(np.any(cands[0] != first))
            if cfg.foothold_capture and len(cands) and x is not None:
                xi = capture_point(outward)

                def capture_first(c):
                    return self._capture_first(c, target, outward, xi, cfg.foothold_capture_margin,
                                               cfg.foothold_capture_max_margin,
                                               cfg.foothold_capture_bound_nearest,
                                               cfg.foothold_capture_max_along)

                first = cands[0]
                cands, n_ok = capture_first(cands)
                if n_ok == 0 and cfg.foothold_capture_radius > cfg.foothold_search_radius:
                    wider = kept_and_ranked(in_corridor(perception.footprint_candidates(
                        target[:2], yaw, cfg.foothold_footprint, radius=cfg.foothold_capture_radius)))
                    if cfg.foothold_capture_wider_sagittal and len(wider):
                        # the wider search only among feet behind the capture point along the heading
                        wider, n_behind = self._capture_first(
                            wider, target, backward, capture_point(backward), cfg.foothold_sagittal_margin)
                        wider = wider[:n_behind]
                    wider, n_wider = capture_first(wider)
                    if n_wider:
                        cands = wider
                self.capture_reorders += int(np.any(cands[0] != first))
            if len(cands):
                perception.moved += int(np.linalg.norm(cands[0, :2] - target[:2]) > 1e-9)
            else:
                fh = perception.fallback_foothold(
                    target[:2], yaw, cfg.foothold_footprint, cfg.foothold_fallback,
                    radius=max(cfg.foothold_search_radius, cfg.foothold_fallback_radius),
                    stride_reach=cfg.foothold_stride_reach, stance_foot=stance_foot,
                    level_half_length=cfg.foothold_level_footprint,
                    region_half_length=cfg.foothold_region_footprint)
                # a fallback beyond the corridor is dropped: the MPC's own foothold, inside it, stands
                cands = in_corridor(np.zeros((0, 3)) if fh is None else fh[None, :])
        else:
            fh = perception.query(target[:2])
            cands = in_corridor(np.zeros((0, 3)) if fh is None else fh[None, :])
        tried: list[np.ndarray] = []
        gate = cfg.foothold_cost_gate * max(float(sol.cost), 1e-9) if cfg.foothold_cost_gate > 0 else None
        gated: list[tuple[float, int]] = []  # (cost, index in tried) of the feasible re-plans above the gate
        replanned = None
        for fh in cands:
            if tried and min(np.linalg.norm(fh[:2] - c[:2]) for c in tried) <= 0.05:
                continue
            if own_foothold_safe(fh) and not gated:
                self._safe_swing_target = None
                return  # the MPC's own foothold is safe
            tried.append(fh)
            replanned = replan(fh[None, :])
            if replanned.ok and (cfg.foothold_cost_gate <= 0 or replanned.cost <= gate):
                self._safe_swing_target = None
                self.gated_pins_replaced += int(bool(gated))
                return
            if replanned.ok:
                self.gated_pins += int(not gated)
                gated.append((float(replanned.cost), len(tried) - 1))
            if gated:
                if len(tried) - 1 - gated[0][1] >= cfg.foothold_gate_tries:
                    break
            elif len(tried) > cfg.foothold_retries:
                break
        if gated:  # none within the gate: the cheapest feasible one (re-planned unless it was the last)
            cost, k = min(gated)
            if self.mpc.soft_mpc is not None:  # or the first one, with the soft box, if that is cheaper
                soft = replan(tried[gated[0][1]][None, :], soft_box=True)
                self.gated_pins_soft += 1
                if soft.ok and soft.cost < cost:
                    self._safe_swing_target = None
                    return
            if k != len(tried) - 1 or not replanned.ok or self.mpc.soft_mpc is not None:
                replan(tried[k][None, :])
            self._safe_swing_target = None
            self.gated_pins_replaced += int(k != gated[0][1])
            return
        if tried and cfg.swing_to_safe_foothold:
            swing_start = self.gait.fsm.swing_start
            if self._safe_swing_target is None or self._safe_swing_target[0] != swing_start:
                self.safe_swing_stances += 1
            self._safe_swing_target = (swing_start, np.array(tried[0], float))

    @staticmethod
    def lateral_capture_point(x, stance_foot, outward, dt: float, gravity: float) -> float:
        """The capture point's coordinate (m) along ``outward`` (2, unit) predicted ``dt`` s ahead (clipped at
        0) by the linear inverted pendulum on the stance foot's line: ξ₀ = p + v/ω from the CoM position
        ``x[:2]`` and velocity ``x[6:8]``, ω = √(g / (z − z_s)), ξ = s + (ξ₀ − s) e^{ω dt}."""
        x = np.asarray(x, float)
        s = np.asarray(stance_foot, float)
        omega = np.sqrt(gravity / max(float(x[2] - s[2]), 0.1))
        xi0 = (x[:2] + x[6:8] / omega) @ outward
        s_lat = s[:2] @ outward
        return float(s_lat + (xi0 - s_lat) * np.exp(omega * max(dt, 0.0)))

    @staticmethod
    def _capture_first(cands, target, outward, xi: float, margin: float,
                       max_margin: float = float("inf"),
                       bound_nearest: bool = True,
                       max_along: float = float("inf")) -> tuple[np.ndarray, int]:
        """``cands`` (C, 3) stably partitioned: first those whose margin outward of the capture point ``xi``
        (their coordinate along ``outward`` minus ``xi``) is at least the lesser of ``margin`` and the MPC
        foothold ``target``'s and at most ``max_margin`` (m; with ``bound_nearest`` false the first of
        ``cands`` is not held to the bound), and which lie at most ``max_along`` (m) from ``target`` across
        ``outward`` (along the heading, either way), then the rest, each part in its order; and how many are
        in the first part."""
        target = np.asarray(target, float)[:2]
        need = min(margin, float(target @ outward) - xi)
        # 1e-9 m: the MPC's own foothold among the candidates must not fail its own margin by a rounding
        lateral = cands[:, :2] @ outward - xi
        within = lateral <= max_margin + 1e-9
        if not bound_nearest:
            within[:1] = True
        if np.isfinite(max_along):
            across = np.array([outward[1], -outward[0]], float)  # the heading, up to its sign
            within &= np.abs((cands[:, :2] - target) @ across) <= max_along + 1e-9
        ok = (lateral >= need - 1e-9) & within
        return np.concatenate([cands[ok], cands[~ok]]), int(ok.sum())

    @staticmethod
    def _rank_lateral(cands, target, yaw: float, outward, inward_weight: float,
                      outward_weight: float) -> np.ndarray:
        """``cands`` (C, 3) stably re-sorted by the distance from ``target`` with the part across the
        heading ``yaw`` scaled by ``outward_weight`` along ``outward`` (2, the unit vector towards the swing
        foot's side) and by ``inward_weight`` against it, towards the stance foot."""
        d = cands[:, :2] - np.asarray(target, float)[:2]
        heading = np.array([np.cos(yaw), np.sin(yaw)])
        lateral = d @ outward
        metric = np.hypot(d @ heading, lateral * np.where(lateral < 0, inward_weight, outward_weight))
        return cands[np.argsort(metric, kind="stable")]

    # ------------------------------------------------------------------------------------------------
    def estimator_sample(self, obs: Observation, contacts_after: dict):
        """``(stance, x, r, u)`` of the sample pairing with the tick just stepped, or None in double support.

        ``x``: the state before the step, ``r``: the planned stance foot's centre before the step, ``u``: that
        foot's contact force over the step and its moment about ``r`` (rows y, z of ``(cop − r) × f``)."""
        mode = self.gait.mode
        if mode == "double":
            return None
        r = self.foot_centre[mode]
        c = contacts_after[mode]
        f = np.asarray(c.force, float)
        m = np.cross(np.asarray(c.cop, float) - r, f) if c.in_contact else np.zeros(3)
        return mode, obs.x, r.copy(), np.concatenate([f, m[1:3]])

    def observe(self, t: float, stance: str, x, r, u, xdot, impact: bool = False) -> None:
        """Feed the estimators (after the step, with ẋ over it)."""
        t0 = time.perf_counter()
        self.residual.update(t, stance, x, r, u, xdot, impact=impact)
        self.timers.add("estimator", time.perf_counter() - t0)
