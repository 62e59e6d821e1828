"""The closed loop: ``run_closed_loop(stack, sim, duration) -> ClosedLoopResult``, every tick recorded.

Per tick (``sim.logging.TickLogger`` chunks under ``log_dir``, interrupt-safe; also kept in memory):

* ``t`` (s, time of the state ``x`` the tick starts from), ``x`` (12), ``xdot`` (12, the sim's SRBD
  derivative over the tick), ``mode`` (planned stance: +1 left, −1 right, 0 double support), ``contact``
  (2: left, right measured contact after the step), ``r`` (3) and ``u`` (5) the estimator sample (zeros and
  ``sample = 0`` in double support), ``foot`` (2×3 foot centres), ``force``/``cop`` (2×3 per foot);
* ``pred_nominal``, ``pred_dense``, ``pred_sparse`` (12): one-step-ahead ẋ predictions of the nominal affine
  model of the planned stance and of the dense/sparse residual models estimated from the samples *before*
  this one (predict, then add: out of sample);
* ``u_cmd`` (5) the MPC input commanded, ``u_osc`` (5) the wrench sent to the OSC (``u_cmd`` unless
  ``touchdown_force_ramp`` blends it after a switch; zero in double support), ``xdes`` (12) the MPC plan's
  state now, ``xref`` (12) the reference path's state now (the lane offset in y, but
  before the MPC's ``lateral_error_limit`` clip and without the sideways velocities of a lane change and
  of ``lateral_return_speed``, which the MPC gets on top), ``swing_target`` (3),
  ``mpc_solved`` (a solve happened this tick), ``mpc_ok``, ``mpc_solve_time`` (s), ``mpc_cost`` (the followed
  plan's cost at a successful solve, else 0), ``tau`` (10) applied,
  ``clipped`` (torques clipped by the sim).

Also: the sim's contact events, the FSM's switch events, touchdowns with their targets, fall time and
reason, and the wall time per component (sim, OSC, MPC, estimator, perception, logging) with the real-time
factor, for the benchmark.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from srbd.stack import MODE_CODE, ControllerStack, Observation, StackConfig

# The best stepping the stack achieves so far (StackConfig overrides): the OSC tracks the MPC's stance force
# (instead of the report's fixed τ = −Jᵀf) and the MPC's planned CoM along the heading. Used by the
# experiments that need a run with steps (Figs. 3, 4, 6); the report's nominal configuration is StackConfig().
BEST_STACK = "stance_force=track,com_tracking=true"
# Walking (issue 11): BEST_STACK with a 3-mode (1.05 s) horizon and a lateral reach box that lets the feet
# come to 5.5 cm of the CoM line and 25 cm outward. With 2 modes and the report's box the MPC pins one foot at
# the inner edge (8.5 cm) and the lateral sway builds up at 1 m/s until the robot falls.
# A weight of 10 on the CoM's lateral position (about the reference path y) stops the sideways drift: with
# none (the report: q_p = 0), the MPC tracks v_y = 0 only at its knots, an uneven sway builds a mean
# sideways velocity and the robot drifted 2.3 m in 30 s at 1 m/s (0.06 m with the weight).
WALK_STACK = (BEST_STACK + ",mpc__n_modes=3,mpc__reach_lower=-0.4;-0.08;-0.15,mpc__reach_upper=0.4;0.25;0.1,"
              "mpc__q_diag=0;10;200;200;200;100;20;20;10;10;10;10")
# How the online residual enters the MPC when walking: as an offset at the current sample (the report's
# affine (Â, B̂, b̂) extrapolated over the horizon diverges within a few steps), translational rows only
# (the ω rows mostly learn the OSC's own torque on the pelvis and the MPC then fights it); the first solve
# of each stance takes the same foot's first within-stance offset a stride earlier (the estimate at the
# old stance's unloading foot extrapolates: that plan cost 12 times the next one and stepped 0.23 m behind
# the stance foot; with "stride" a 100 N lateral push survives at every phase of the stride, which it did
# not before; 50 N at one phase, t = 5.6 s, falls with the old offset on both machines measured and with
# "stride" on one of them).
WALK_RESIDUALS = "residual_use=offset,mpc__residual_rows=p;pdot,offset_at_switch=stride"
# Terrain (issue 11, steps and potholes with perception): the CoM height reference ramps from the lift-off
# ground over 0.3 s after a switch (MPC and OSC; a 5 cm step in it at the switch set off a vertical bounce
# and the fall), the swing target's ground height from the map at the MPC's optimized foothold (it was
# queried at the nominal one: a foot 10 cm before a step was sent 5 cm too high), the swing foot up before
# over a step and over before down, and the whole foot (±12 cm along the heading) on steppable level cells
# (a centre 4 cm past an edge put the heel on it). The height map keeps 0.8 m behind the body, not 0.4 m: a
# backward step (a recovery after a step up or down, or the first solve of a stance) put its whole foot off
# the map, so the fallback pinned a foot across a riser or the foot landed on the map's unverified border.
# On potholes, moving one foothold at a time round a hole that blocks a foot's line sets off a lateral
# stagger; the lane planner (lane_offsets) moves the whole path sideways to foot lines that stay clear
# ahead, with a stiffer pull to the path (lateral position weight 50) that asks for at most 10 cm of
# sideways correction at once (lateral_error_limit: the CoM lags a lane change, and correcting the whole
# lag at once threw the robot over). The lanes look 1.5 m ahead on a map reaching 1.6 m ahead (it reached
# 1.2 m): a change to the ±0.45 m lanes takes 1.1 m of the walk at 0.5 m/s, more than the old 1 m
# look-ahead, and their outer foot lines ran in the eroded band along the old map's edge, so they looked
# blocked; the feet straddled the holes instead, which is where most falls began (issue 11, sixteenth
# session: potholes falls on 10 of 80 runs, seeds 0-39 and 80-119, against 21 of 80 with the old map and
# look-ahead on the same machine; on held-out seeds 40-79 7 of 40 each, and on 120-159 9 against 14 of 40
# on the seventeenth session's machine; add
# perception_map_extent=2.0;1.2,perception_map_offset=0.2;0,lane_lookahead=1.0 to reproduce the old
# defaults). The map is 1.0 m either side of the body (it was 0.8 m, 0.6 m before that): the map follows
# the body, and with the CoM 0.25-0.45 m off the path the far lanes' foot lines on the other side were in
# its eroded edge or off it, so never clear (potholes seed 130); 10 of 80 fall on seeds 120-199 against 17
# of 80 with 0.8 m (eighteenth session, Fisher p = 0.20; add perception_map_extent=2.4;1.6 to reproduce).
# The OSC weighs the MPC's stance wrench ten times more (w_force 0.01, not 1e-3): on a foot placed 0.25-0.4 m
# beside the CoM round a hole the stance hip-roll motor saturates, and the OSC pushed up to twice the normal
# force the MPC asked, so the robot hopped off its stance foot and lost lateral control (a stance foot below
# 60 N for 40 ms came before 18 of 19 potholes falls); with it the normal force follows the plan's with a
# 90th-percentile error of 44 N, not 72 N, half as many runs have such a stance, and 10 of 120 runs fall on
# seeds 160-279 against 15 (twenty-second session; fewer on each of the three sets, paired McNemar p = 0.40,
# not established; add w_force=0.001 to reproduce the earlier defaults). Flat ground and pushes: no change.
# The OSC's friction pyramid is wider (osc_friction 0.9, not 0.6: |f_x|, |f_y| <= 0.64 f_z per contact
# point, still inside the simulated mu = 1). At 0.6 (0.42 f_z) it was tighter than the MPC's 0.7 cone: at a
# wide step round a hole it was active with the hip-roll motor saturated, and the OSC could give the lateral
# force asked only by pushing more normal force than planned. With 0.9, 4 of 120 fall on seeds 160-279
# against 10 (twenty-third session; paired 3 against 9, McNemar p = 0.15, not established; add
# osc_friction=0.6 to reproduce the earlier defaults). Steps, stairs, potholes seed 4: no fall, every
# foothold steppable.
# The MPC plans at least 100 N of stance force (mpc__fz_min, about a third of the weight; 0 before): at a
# wide step it cut the plan's normal force (308 N falling to 80 N on seed 250), and a foot with little load
# has little lateral force. 4 of 180 fall on seeds 160-339 against the defaults' 7 (twenty-fourth to
# twenty-sixth sessions; paired 3 against 5, McNemar p = 0.73, not established; add mpc__fz_min=0 to
# reproduce the earlier defaults). Steps, stairs, potholes seed 4: no fall, every foothold steppable.
# The swing target's height is the map's at the target (swing_target_from_map): when a pinned re-plan failed,
# the MPC fell back to its own plan, whose foothold perception never checked and whose height is the ground
# at the nominal foothold; frozen at 70 % of the swing, such a foothold inside a hole was aimed at the top's
# height and the foot dropped 4-5 cm onto the floor (6 of 2,253 footholds on potholes seeds 240-279, the
# start of the one fall and of a 2.5 m stagger off the walkway). With it, on those seeds, no fall against 1
# and 2 runs that fell or left the walkway against 4 (twenty-eighth session, the Zen 1 machine type; paired
# 0 against 2, McNemar p = 0.50, not established; add swing_target_from_map=false to reproduce the earlier
# defaults). Steps and stairs: every digit the same (it never fires there).
# A foothold perception moves out of a hole is the whole-foot candidate nearest the MPC's by a distance that
# counts its move across the heading, towards the stance foot or away from it, twice (the inward and
# outward weights; 1 = the nearest): a move along the heading wins more often. An inward move puts the foot
# under the CoM, an outward one makes a wider step; on seed 254 two outward moves began a stagger off the
# walkway. On potholes seeds 240-279, no run fell or left the walkway against the defaults' 2, 14 footholds
# off steppable cells against 20, none beside the walkway against 10, 39 failed MPC solves against 73
# (thirtieth session, the Zen 1 machine type; paired 0 against 2, McNemar p = 0.50, not established; add
# foothold_inward_weight=1,foothold_outward_weight=1 to reproduce the earlier defaults). Fresh seeds
# 370-377: neither fell nor left in either arm; with it every foothold on a steppable cell (2 of 456 off
# without). Steps and stairs: touchdown for touchdown the same.
# When no whole foot fits within the search radius, the fallback takes the nearest steppable cell of a
# steppable region that holds a whole foot somewhere (foothold_fallback="region", not the nearest cell): a
# hole's floor too small for the foot is never pinned, so the foot goes to the top by the rim instead of
# being aimed at a floor it cannot reach (the start of most footholds off the cells). On fresh potholes
# seeds 570-649, judged by a rule set before the runs (off steppable cells at most half, no more runs that
# fell or left): 12 of 4,518 footholds off steppable cells against 25 of 4,459, 4 of 80 runs fell or left
# the walkway against 6 (thirty-sixth session, the Zen 5 machine type; paired 0 against 2, McNemar p =
# 0.50, not established); over 272 paired seeds 7 against 10 and 35 off against 82. Steps and stairs:
# touchdown for touchdown the same (it never fires there). Add foothold_fallback=cell to reproduce the
# earlier defaults.
# A foothold moved out of a hole goes first to the whole-foot candidates landing outward of the lateral
# capture point predicted at touchdown (foothold_capture, searching 0.3 m for one when none within the 0.2 m
# does), at most 0.2 m outward of it unless it is the nearest candidate (the one taken without capture): a
# foot landing inward of the capture point cannot stop the CoM's sideways motion. On fresh potholes seeds
# 1127-1214, judged by a rule set before the runs (fell or left at most half the defaults' and fewer, falls
# no more): 1 of 88 fell or left the walkway (1189, a fall) against 3 (1130 and 1201 left, 1170 fell), 3 of
# 4,976 footholds off steppable cells against 13 of 4,998, 1 run far off its lane against 6 (forty-first
# session, the Zen 5 machine type; paired 1 against 3, McNemar p = 0.63, not established). Steps the same
# to 2 mm; stairs 8.64 m against 8.24 m, every foothold steppable and level. Add foothold_capture=false to
# reproduce the earlier defaults.
WALK_TERRAIN = ("mpc__height_ramp=0.3,foothold_height_at_target=true,swing_step_profile=true,"
                "foothold_footprint=0.12,mpc__q_diag=0;50;200;200;200;100;20;20;10;10;10;10,"
                "lane_offsets=0;0.15;-0.15;0.3;-0.3;0.45;-0.45,lateral_error_limit=0.1,"
                "perception_map_extent=2.4;2.0,perception_map_offset=0.4;0,lane_lookahead=1.5,w_force=0.01,"
                "osc_friction=0.9,mpc__fz_min=100,swing_target_from_map=true,"
                "foothold_inward_weight=2,foothold_outward_weight=2,foothold_fallback=region,"
                "foothold_capture=true,foothold_capture_radius=0.3,foothold_capture_max_margin=0.2,"
                "foothold_capture_bound_nearest=false")
# Lanes judged on the terrain's hazard cells (not on ~steppable, whose eroded map edge made the outer lanes
# look blocked), 12 cm clear (the old 6 cm plus the 6 cm foot disc ~steppable included), switching only for a
# lane 0.2 m clearer (a step edge crosses every lane): the principled variant. Over potholes seeds 0-19 it
# walked 16 of 20 (WALK_TERRAIN: 18 of 20), the same within the spread; steps and stairs unchanged.
LANE_HAZARD = "lane_obstacles=hazard,lane_clearance=0.12,lane_switch_margin=0.2"

FIELDS = ("t", "x", "xdot", "mode", "contact", "sample", "r", "u", "foot", "force", "cop", "pred_nominal",
          "pred_dense", "pred_sparse", "u_cmd", "u_osc", "xdes", "xref", "swing_target", "mpc_solved",
          "mpc_ok", "mpc_solve_time", "mpc_cost", "tau", "clipped")


@dataclass
class ClosedLoopResult:
    """Recorded run: ``log`` (field -> (ticks, ...) array), events, falls, per-component timings."""

    log: dict
    duration_s: float
    fell: bool
    fall_time: float | None
    fall_reason: str
    steps: int
    fsm_events: list
    contact_events: list
    touchdowns: list
    timings: dict
    wall_time_s: float
    mpc_solves: int
    mpc_failures: int
    osc_stats: dict
    log_dir: str | None = None
    extra: dict = field(default_factory=dict)
    cpu_time_s: float = float("nan")

    @property
    def real_time_factor(self) -> float:
        return self.duration_s / self.wall_time_s if self.wall_time_s > 0 else float("nan")

    @property
    def real_time_factor_cpu(self) -> float:
        """Simulated over process CPU time: the real-time factor on an idle core (the wall-clock one
        mostly measures the other jobs on a shared machine)."""
        return self.duration_s / self.cpu_time_s if self.cpu_time_s > 0 else float("nan")

    def touchdown_times(self) -> np.ndarray:
        """Times (s) of the FSM's touchdown switches (contact-detected or scheduled)."""
        return np.array([e[0] for e in self.fsm_events if e[1] != "liftoff"], dtype=float)

    def impact_times(self) -> np.ndarray:
        """Times (s) a foot's measured contact began after the MPC took over (the sim's touchdown events)."""
        return np.array([e.time for e in self.contact_events if e.kind == "touchdown"], dtype=float)

    def summary(self) -> dict:
        """JSON-able scalars: fell, duration, steps, MPC solves/failures, timing shares, real-time factor."""
        total = sum(self.timings.values())
        return {
            "fell": self.fell, "duration_s": self.duration_s, "time_to_fall_s": self.fall_time,
            "fall_reason": self.fall_reason, "steps": self.steps, "mpc_solves": self.mpc_solves,
            "mpc_failures": self.mpc_failures,
            "timing_s": dict(self.timings),
            "timing_share": {k: v / total for k, v in self.timings.items()} if total > 0 else {},
            "wall_time_s": self.wall_time_s, "real_time_factor": self.real_time_factor,
            "cpu_time_s": self.cpu_time_s, "real_time_factor_cpu": self.real_time_factor_cpu,
            "osc": self.osc_stats,
        }


def make_sim(config, terrain=None, cassie=None):
    """A ``sim.CassieSim`` for a stack config (same dt), reset on the terrain."""
    from sim.cassie_sim import CassieSim

    sim = CassieSim(terrain=terrain, dt=config.dt, cassie=cassie)
    sim.reset()
    return sim


def run_closed_loop(stack: ControllerStack, sim, duration: float, log_dir: Path | str | None = None,
                    progress: bool = False, desc: str = "closed loop", stop_on_fall: bool = True,
                    on_tick: Callable | None = None, push: tuple[float, np.ndarray, float] | None = None,
                    ) -> ClosedLoopResult:
    """Run ``stack`` on ``sim`` (already reset) for ``duration`` s of sim time; record every tick.

    ``log_dir``: write the per-tick record there as ``TickLogger`` chunks (interrupt-safe). ``on_tick(sim)``
    is called after every step (e.g. a GIF recorder). ``push``: ``(time s, force (3,) N, duration s)``
    applied to the pelvis once. Stops at a fall when ``stop_on_fall``.
    """
    from sim.logging import TickLogger

    if not duration > 0:
        raise ValueError(f"duration must be > 0 s, got {duration}")
    if abs(sim.dt - stack.config.dt) > 1e-12:
        raise ValueError(f"sim dt {sim.dt} differs from the stack's {stack.config.dt}")
    stack.reset(sim)
    logger = TickLogger(log_dir, chunk_ticks=2000) if log_dir is not None else None
    n = int(round(duration / sim.dt))
    buf: dict[str, list] = {k: [] for k in FIELDS}
    timers = stack.timers
    zeros3, zeros5, zeros12 = np.zeros(3), np.zeros(5), np.zeros(12)
    wall0 = time.perf_counter()
    cpu0 = time.process_time()
    pushed = False
    try:
        for tick in tqdm(range(n), disable=not progress, desc=desc, mininterval=1.0):
            t = sim.time
            q, v = sim.state()
            x = sim.srbd_state()
            obs = Observation(q, v, x, sim.contact_forces())
            tau = stack.update(t, obs, tick, sim)
            if push is not None and not pushed and t >= push[0]:
                sim.apply_push(np.asarray(push[1], float), float(push[2]))
                pushed = True
            ts = time.perf_counter()
            sim.step(tau)
            timers.add("sim", time.perf_counter() - ts)
            xdot = sim.srbd_state_derivative()
            contacts = sim.contact_forces()
            te = time.perf_counter()
            sample = stack.estimator_sample(obs, contacts)
            if sample is not None:
                stance, xs, r, u = sample
                preds = stack.residual.predict(stance, xs, r, u)
                impact = stack.gait.switched and stack.config.use_contact
                timers.add("estimator", time.perf_counter() - te)
                stack.observe(t, stance, xs, r, u, xdot, impact=impact)
            else:
                r, u = zeros3, zeros5
                preds = {"nominal": zeros12, "dense": zeros12, "sparse": zeros12}
            tl = time.perf_counter()
            sol = stack.mpc.solution
            mode = stack.gait.mode
            plan = stack.plan
            rec = {
                "t": t, "x": x, "xdot": xdot, "mode": MODE_CODE[mode],
                "contact": [float(contacts[f].in_contact) for f in ("left", "right")],
                "sample": float(sample is not None), "r": r, "u": u,
                "foot": [stack.foot_centre[f] for f in ("left", "right")],
                "force": [contacts[f].force for f in ("left", "right")],
                "cop": [contacts[f].cop for f in ("left", "right")],
                "pred_nominal": preds["nominal"], "pred_dense": preds["dense"],
                "pred_sparse": preds["sparse"],
                "u_cmd": stack.mpc.input_at(t) if (sol is not None and mode != "double") else zeros5,
                "u_osc": np.concatenate([plan.force, plan.moment[1:]]) if (plan.force is not None
                                                                            and mode != "double") else zeros5,
                "xdes": stack.mpc.state_at(t) if (sol is not None and mode != "double") else zeros12,
                "xref": stack.reference_state(t),
                "swing_target": stack.swing_target if stack.swing_target is not None else zeros3,
                "mpc_solved": float(stack.mpc.solved_now and mode != "double"),
                "mpc_ok": float(sol.ok) if sol is not None else 0.0,
                "mpc_solve_time": sol.solve_time if (sol is not None and stack.mpc.solved_now) else 0.0,
                "mpc_cost": float(sol.cost) if (sol is not None and stack.mpc.solved_now and sol.ok) else 0.0,
                "tau": sim.applied_torques, "clipped": float(sim.last_clipped.any()),
            }
            stack.mpc.solved_now = False
            for k in FIELDS:
                buf[k].append(np.array(rec[k], dtype=float))
            if logger is not None:
                logger.record(**rec)
            timers.add("logging", time.perf_counter() - tl)
            if on_tick is not None:
                on_tick(sim)
            if sim.fallen and stop_on_fall:
                break
    finally:
        if logger is not None:
            logger.close()
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    log = {k: np.stack(v) if v else np.zeros((0,)) for k, v in buf.items()}
    timings = {k: float(v) for k, v in timers.seconds.items()}
    timings["other"] = max(wall - sum(timings.values()), 0.0)
    return ClosedLoopResult(
        log=log, duration_s=float(sim.time), fell=bool(sim.fallen), fall_time=sim.fall_time,
        fall_reason=sim.fall_reason, steps=int(stack.gait.fsm.steps), fsm_events=list(stack.gait.fsm.events),
        contact_events=list(sim.events), touchdowns=list(stack.touchdowns), timings=timings, wall_time_s=wall,
        mpc_solves=stack.mpc.solves, mpc_failures=stack.mpc.failures, osc_stats=stack.osc.stats.summary(),
        log_dir=None if log_dir is None else str(log_dir), cpu_time_s=cpu,
    )


# ----------------------------------------------------------------------------------------------------------
# Helpers shared by the experiments
# ----------------------------------------------------------------------------------------------------------
def stack_config(overrides: str = "", **fields) -> StackConfig:
    """``StackConfig(**fields)`` then the comma-separated ``key=value`` ``overrides`` (a command-line string;
    ``mpc__<field>`` sets an MPC field, values parsed with the field's type, tuples with ``;``), e.g.
    ``"stance_force=track,com_tracking=true,mpc__knots_per_mode=10"``."""
    import dataclasses
    import typing

    from ocp.config import MpcConfig
    from srbd.experiments.common import _parse_value
    from srbd.stack import StackConfig

    config = StackConfig(**fields)
    if not overrides:
        return config
    changes: dict = {}
    for item in (s for s in overrides.split(",") if s.strip()):
        if "=" not in item:
            raise ValueError(f"stack override {item!r} is not key=value")
        key, value = (s.strip() for s in item.split("=", 1))
        cls, name = (MpcConfig, key[len("mpc__"):]) if key.startswith("mpc__") else (StackConfig, key)
        types = typing.get_type_hints(cls)
        if name not in {f.name for f in dataclasses.fields(cls)}:
            raise ValueError(f"{cls.__name__} has no field {name!r}")
        changes[key] = _parse_value(types[name], value.replace(";", ","))
    return config.replace(**changes)


def simulate(config, duration: float, terrain=None, log_dir=None, progress: bool = False,
             desc: str = "closed loop", on_tick=None, push=None, cassie=None):
    """Build the stack and a sim for ``config``, run the closed loop; returns ``(result, stack, sim)`` (the
    sim still open: close it when done)."""
    stack = ControllerStack(config, cassie=cassie)
    sim = make_sim(config, terrain=terrain, cassie=stack.cassie)
    result = run_closed_loop(stack, sim, duration, log_dir=log_dir, progress=progress, desc=desc,
                             on_tick=on_tick, push=push)
    return result, stack, sim


def record_walk(config, out: Path, desc: str, progress: bool = False, **fields):
    """The closed-loop walk the residual figures (3, 4/7, 6) are computed from.

    ``config`` is an experiment config with ``stack`` (overrides string, ``None``: :data:`BEST_STACK`),
    ``speed``, ``window``, ``ridge`` and ``duration``; ``fields`` are further :class:`StackConfig` fields.
    The per-tick log goes to ``out/log``. Returns ``(result, stack, overrides)`` (``stack.config`` is the
    resolved :class:`StackConfig`); the sim is closed.
    """
    overrides = BEST_STACK if config.stack is None else config.stack
    scfg = stack_config(overrides, speed=config.speed, window=config.window, ridge=config.ridge, **fields)
    result, stack, sim = simulate(scfg, config.duration, log_dir=Path(out) / "log", progress=progress,
                                  desc=desc)
    sim.close()
    return result, stack, overrides


def walk_record(result: ClosedLoopResult, stack, overrides: str) -> dict:
    """Metrics every closed-loop experiment carries: ``fell`` (top level, the sweep's success rule), the
    ``StackConfig`` overrides and the resolved ``stack_config``."""
    return {"fell": result.fell, "stack_overrides": overrides, "stack_config": stack.config.to_dict()}


def tracking_metrics(result: ClosedLoopResult, start_time: float) -> dict:
    """RMS / max tracking errors after the MPC took over against the reference (desired) state of the MPC
    cost: CoM position (reference path, height), pelvis roll/pitch/yaw (level), CoM velocity (the command);
    the departure from the followed plan one MPC period after each solve in single stance (``plan_error_*``:
    measured minus planned CoM velocity (m/s) and angular velocity (rad/s), RMS over the solves, split by
    stance; a plan the robot does not follow shows here); ``mpc_switch_cost_ratio_median`` / ``_over_5``:
    the first solve's cost after each stance switch over the next solve's, median and share above 5 (needs
    ``mpc_cost`` in the log); plus MPC solve-time statistics (ms)."""
    L = result.log
    if len(L["t"]) == 0:
        return {}
    sel = (L["t"] >= start_time) & (L["mode"] != 0)
    out: dict = {}
    if sel.any():
        e = L["x"][sel] - L["xref"][sel]
        for name, cols in (("com_position", slice(0, 3)), ("orientation", slice(3, 6)),
                           ("com_velocity", slice(6, 9))):
            err = e[:, cols]
            out[f"{name}_rms"] = [float(v) for v in np.sqrt(np.mean(err ** 2, axis=0))]
            out[f"{name}_max_abs"] = [float(v) for v in np.max(np.abs(err), axis=0)]
    solved = L["mpc_solved"] > 0
    ticks = np.flatnonzero(solved & (L["t"] >= start_time))
    if len(ticks) > 1:
        a, b = ticks[:-1], ticks[1:] - 1  # the last tick each plan was followed
        same = (L["mode"][a] == L["mode"][b]) & (L["mode"][a] != 0)
        for stance in ("left", "right"):
            keep = same & (L["mode"][a] == MODE_CODE[stance])
            if keep.any():
                rms = np.sqrt(np.mean((L["x"][b[keep]] - L["xdes"][b[keep]]) ** 2, axis=0))
                out[f"plan_error_velocity_rms_{stance}"] = [float(v) for v in rms[6:9]]
                out[f"plan_error_omega_rms_{stance}"] = [float(v) for v in rms[9:12]]
        if "mpc_cost" in L:
            # the first solve of each stance against the next one: a first plan far costlier than the
            # stance's own (e.g. fed an extrapolated residual, ``offset_at_switch``) is followed for a period
            ok = L["mpc_ok"][ticks] > 0
            first = (L["mode"][ticks[1:-1]] != L["mode"][ticks[:-2]]) & (L["mode"][ticks[1:-1]] != 0)
            cost = L["mpc_cost"][ticks]
            first &= (L["mode"][ticks[2:]] == L["mode"][ticks[1:-1]]) & ok[1:-1] & ok[2:] & (cost[2:] > 0)
            if first.any():
                ratio = cost[1:-1][first] / cost[2:][first]
                out["mpc_switch_cost_ratio_median"] = float(np.median(ratio))
                out["mpc_switch_cost_ratio_over_5"] = float(np.mean(ratio > 5.0))
    if solved.any():
        st = L["mpc_solve_time"][solved] * 1e3
        out["mpc_solve_ms_median"] = float(np.median(st))
        out["mpc_solve_ms_p99"] = float(np.percentile(st, 99))
        out["mpc_ok_fraction"] = float(np.mean(L["mpc_ok"][solved]))
    return out
