"""Walking with the stack (MPC + OSC + perception, residual learning optional) on a terrain: the main job.

``--terrain`` flat / steps (5 then 10 cm up, then down, 0.6 m treads) / stairs (the same three times) /
potholes / random_blocks (``blocks``), ``--terrain-seed`` for the random ones,
``--speed`` (m/s along +x), ``--duration`` (s), ``--residuals`` (feed the online residual estimate to the
MPC, on by default), ``--perception`` (depth camera -> foothold planner -> MPC footholds and ground
heights, on by default), an optional lateral push (``--push-force`` N for ``--push-duration`` s at
``--push-time`` s), ``--stack "key=value,..."`` for any other ``StackConfig`` field (default
``WALK_STACK + WALK_RESIDUALS`` of :mod:`srbd.closed_loop`: 3-mode horizon, wide lateral reach box, a weight
on the CoM's lateral position, residual
as a translational offset; ``--terrain-adapt true`` appends ``WALK_TERRAIN``: CoM height reference ramped
across terrain steps, foothold heights at the optimized footholds, step-aware swing, whole-foot
steppability, a height map that keeps 0.8 m behind the body and reaches 1.6 m ahead and 1.0 m either side,
lanes round the holes chosen 1.5 m ahead, the OSC weighing the MPC's stance wrench by 0.01 with a friction
pyramid of 0.9, the MPC planning at least 100 N of stance force, and the swing aimed at the map's height
at its target). ``--residual-use affine`` feeds the
residual the report's way, the full affine ``(Â, B̂, b̂)`` in every row, instead of ``WALK_RESIDUALS``
(it makes the MPC diverge within a few steps);
``--impact-handling downweight|skip``: the estimator's treatment of the samples right after a touchdown.
Writes ``walk.png`` (path, footholds, speed, height), ``walk.gif`` (chase camera) and the per-tick log.
Metrics: ``fell``, ``duration_s``, ``steps``, ``distance_m``, ``mean_speed`` (after the take-over),
``commanded_speed``, ``lateral_drift_m`` (CoM y from the take-over to the end), ``lateral_excursion_m`` (its
largest |change| on the way), foothold errors,
footholds on steppable cells (perception's map when the foot landed)
and on flat ground (terrain truth), ``footholds_ground`` (how many landed on each of :data:`GROUND_KINDS`,
:func:`ground_under_foot`: level on the top, across a rim, on a hole's floor, beside the walkway),
``left_walkway`` (a foothold beside a potholes walkway: the run did not fall but left the course),
``foothold_fallback_stances`` (swings in which no whole foot fitted within ``foothold_search_radius``, so
the fallbacks began: a wider radius, the centre line, ``foothold_fallback``),
``foothold_capture_reorders`` (perception checks in which ``foothold_capture`` put another candidate first),
``foothold_sagittal_reorders`` (the same for ``foothold_sagittal_capture``),
``corridor_solves`` (MPC steps whose free plan stepped beyond ``foothold_corridor``, solved again inside it)
and ``corridor_infeasible`` (of those, the steps with no plan inside it, where the free plan was kept),
``touchdown_log`` (per touchdown: t, foot, landed x y z, target x y z,
steppable, flat), the tracking and plan metrics of ``srbd.closed_loop.tracking_metrics`` (``plan_error_*``,
``mpc_switch_cost_ratio_*``), timing shares, real-time factor (wall clock; ``real_time_factor_cpu`` in CPU
time).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from srbd.experiments.common import experiment_main

TERRAINS = ("flat", "steps", "stairs", "potholes", "random_blocks", "blocks")


@dataclass(frozen=True)
class Config:
    terrain: str = "flat"
    terrain_seed: int = 0
    speed: float = 0.5
    duration: float = 30.0
    residuals: bool = True
    perception: bool = True
    push_force: float = 0.0
    push_time: float = 5.0
    push_duration: float = 0.1
    gif: bool = True
    gif_fps: float = 10.0
    stack: str | None = None
    terrain_adapt: bool = False
    residual_use: str = "offset"
    impact_handling: str = "none"

    @classmethod
    def quick(cls) -> Config:
        return cls(duration=2.5, gif_fps=4.0)

    def __post_init__(self):
        if self.terrain not in TERRAINS:
            raise ValueError(f"terrain must be one of {TERRAINS}, got {self.terrain!r}")
        if self.residual_use not in ("offset", "affine"):
            raise ValueError(f"residual_use must be 'offset' or 'affine', got {self.residual_use!r}")
        if self.impact_handling not in ("none", "downweight", "skip"):
            raise ValueError(f"impact_handling must be none/downweight/skip, got {self.impact_handling!r}")
        if not self.duration > 0 or not self.gif_fps > 0 or self.push_duration < 0:
            raise ValueError("need duration > 0, gif_fps > 0, push_duration >= 0")
        if self.stack is not None and self.terrain_adapt:
            _check_stack_not_overridden(self.stack)


def _check_stack_not_overridden(stack: str) -> None:
    """With ``terrain_adapt`` the terrain options are appended after ``stack``, so an option of ``stack``
    that ``WALK_TERRAIN`` sets otherwise would be silently replaced: raise instead (options equal to
    ``WALK_STACK``'s or ``WALK_RESIDUALS``' are the base the terrain options are meant to replace).
    Values are compared as ``stack_config`` parses them."""
    from srbd.closed_loop import WALK_RESIDUALS, WALK_STACK, WALK_TERRAIN, stack_config

    def field(config, key):
        return getattr(config.mpc, key[len("mpc__"):]) if key.startswith("mpc__") else getattr(config, key)

    def same(a, b) -> bool:
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and bool(np.all(a == b))

    def keys(overrides: str) -> set:
        return {item.partition("=")[0].strip() for item in overrides.split(",") if item.strip()}

    base_string = WALK_STACK + "," + WALK_RESIDUALS
    # stack's own values, parsed after the terrain options so that an option needing one of them (lane_sweep
    # needs the lanes) is valid here as it is in the run
    own, base = stack_config(WALK_TERRAIN + "," + stack), stack_config(base_string)
    kept = stack_config(stack + "," + WALK_TERRAIN)
    for key in keys(stack):
        value = field(own, key)
        in_base = key in keys(base_string) and same(value, field(base, key))
        if not in_base and not same(value, field(kept, key)):
            raise ValueError(f"--stack sets {key}, which --terrain-adapt true then sets back to its "
                             f"WALK_TERRAIN value; use --terrain-adapt false with --stack "
                             f"\"<WALK_STACK>,<WALK_RESIDUALS>,<WALK_TERRAIN>,{key}=...\"")


def make_terrain(name: str, seed: int):
    from sim.terrain import Terrain

    if name == "flat":
        return Terrain.flat()
    if name == "steps":
        return Terrain.steps()
    if name == "stairs":  # the steps three times over: 12 edges of 5 cm, up and down, from x = 1 to 8.2 m
        return Terrain.steps(heights=(0.05, 0.10, 0.05, 0.0) * 3)
    if name == "potholes":
        return Terrain.potholes(seed=seed)
    return Terrain.random_blocks(seed=seed)


def flat_under_foot(terrain, xy, half_length: float = 0.09, half_width: float = 0.02) -> bool:
    """The terrain is level (within 5 mm) under a foot centred at ``xy`` (ground truth)."""
    xs = np.array([-half_length, 0.0, half_length])
    ys = np.array([-half_width, 0.0, half_width])
    X, Y = np.meshgrid(xy[0] + xs, xy[1] + ys)
    h = terrain.height(X, Y)
    return bool(np.ptp(h) < 0.005)


GROUND_KINDS = ("level", "rim", "hole_floor", "off_walkway")


def ground_under_foot(terrain, xy, flat: bool) -> str:
    """What the terrain (ground truth) has under a foot centred at ``xy`` (m) that is level under it or
    not (``flat``, :func:`flat_under_foot`): ``"rim"`` (not level: across an edge), ``"hole_floor"`` (level,
    its centre in a hole of ``terrain.holes``), ``"off_walkway"`` (level, more than half the plane's depth
    below the top elsewhere: beside a potholes walkway) or ``"level"`` (level on the top)."""
    if not flat:
        return "rim"
    x, y = float(xy[0]), float(xy[1])
    if terrain.in_hole(x, y):
        return "hole_floor"
    depth = -float(terrain.plane_height)
    if depth > 0 and terrain.height_at(x, y) < -0.5 * depth:
        return "off_walkway"
    return "level"


def run(config: Config, out: Path, seed: int, progress: bool = True) -> dict:
    import matplotlib.pyplot as plt

    from sim.video import GifRecorder
    from srbd.closed_loop import (
        WALK_RESIDUALS,
        WALK_STACK,
        WALK_TERRAIN,
        simulate,
        stack_config,
        tracking_metrics,
    )

    residuals = WALK_RESIDUALS if config.residual_use == "offset" else "residual_use=affine"
    overrides = WALK_STACK + "," + residuals if config.stack is None else config.stack
    if config.impact_handling != "none":
        overrides = overrides + f",impact_handling={config.impact_handling}"
    if config.terrain_adapt:
        overrides = overrides + "," + WALK_TERRAIN
    out = Path(out)  # the closed loop is deterministic: the seed is only recorded
    scfg = stack_config(overrides, speed=config.speed, residuals=config.residuals,
                        perception=config.perception)
    terrain = make_terrain(config.terrain, config.terrain_seed)
    recorder = {}

    def on_tick(sim):
        if config.gif:
            if "rec" not in recorder:
                recorder["rec"] = GifRecorder(sim, fps=config.gif_fps, width=240, height=180)
            recorder["rec"].capture()

    push = None
    if config.push_force > 0 and config.push_duration > 0:
        push = (config.push_time, np.array([0.0, config.push_force, 0.0]), config.push_duration)
    result, stack, sim = simulate(scfg, config.duration, terrain=terrain, log_dir=out / "log",
                                  progress=progress, desc=f"walk {config.terrain}", on_tick=on_tick,
                                  push=push)
    if config.gif and "rec" in recorder and recorder["rec"].frames:
        recorder["rec"].save(out / "walk.gif")
    sim.close()
    L = result.log
    t = L["t"]
    t_start = scfg.start_time
    after = t >= t_start
    end_t = result.fall_time if result.fell else result.duration_s
    walked = max(end_t - t_start, 0.0)
    x_start = L["x"][np.argmax(after), 0] if after.any() else L["x"][0, 0]
    distance = float(L["x"][-1, 0] - x_start) if after.any() else 0.0
    tds = result.touchdowns
    fh_err = [float(np.linalg.norm((pos - tgt)[:2])) for _, _, pos, tgt in tds]
    flat_ok = [flat_under_foot(terrain, pos[:2]) for _, _, pos, _ in tds]
    ground = [ground_under_foot(terrain, pos[:2], ok) for (_, _, pos, _), ok in zip(tds, flat_ok)]
    steppable = float(np.mean(stack.touchdown_steppable)) if stack.touchdown_steppable else None
    summary = result.summary()
    mean_speed = distance / walked if walked > 0 else 0.0

    fig, ax = plt.subplots(2, 2, figsize=(12, 7))
    ax[0, 0].plot(L["x"][:, 0], L["x"][:, 1], lw=0.8, label="CoM")
    for _, foot, pos, tgt in tds:
        ax[0, 0].plot(pos[0], pos[1], "o", color="C1" if foot == "left" else "C2", ms=3)
        ax[0, 0].plot(tgt[0], tgt[1], "x", color="k", ms=3)
    if len(terrain.boxes):
        for b in terrain.boxes:
            if b[4] != 0.0 and abs(b[0]) < 30:
                ax[0, 0].add_patch(plt.Rectangle((b[0], b[2]), b[1] - b[0], b[3] - b[2], alpha=0.15,
                                                 color="brown"))
    ax[0, 0].set(title="CoM path, touchdowns (o), targets (x)", xlabel="x (m)", ylabel="y (m)")
    ax[0, 0].set_aspect("equal", adjustable="datalim")
    ax[0, 1].plot(t, L["x"][:, 6], lw=0.6, label="v_x")
    ax[0, 1].axhline(config.speed, color="k", ls="--", lw=0.8, label="command")
    ax[0, 1].plot(t, L["x"][:, 7], lw=0.6, label="v_y")
    ax[0, 1].set(title="CoM velocity (m/s)", xlabel="t (s)")
    ax[0, 1].legend(fontsize=7)
    ax[1, 0].plot(t, L["x"][:, 2], label="CoM z")
    ax[1, 0].plot(t, L["xref"][:, 2], "--", lw=0.8, label="desired")
    ax[1, 0].set(title="CoM height (m)", xlabel="t (s)")
    ax[1, 0].legend(fontsize=7)
    for k, name in enumerate(("roll", "pitch", "yaw")):
        ax[1, 1].plot(t, L["x"][:, 3 + k], lw=0.6, label=name)
    ax[1, 1].set(title="pelvis orientation (rad)", xlabel="t (s)")
    ax[1, 1].legend(fontsize=7)
    fig.suptitle(f"walk on {terrain.name}: v_cmd={config.speed}, residuals={config.residuals}, "
                 f"perception={config.perception}: {result.steps} steps, {distance:.2f} m, "
                 f"fell={result.fell}")
    fig.tight_layout()
    fig.savefig(out / "walk.png", dpi=110)
    plt.close(fig)
    return {
        "fell": result.fell, "fall_reason": result.fall_reason, "time_to_fall_s": result.fall_time,
        "duration_s": result.duration_s, "time_walked_s": walked, "steps": result.steps,
        "distance_m": distance, "mean_speed": mean_speed, "commanded_speed": config.speed,
        "speed_error": mean_speed - config.speed,
        "lateral_drift_m": float(L["x"][-1, 1] - L["x"][np.argmax(after), 1]) if after.any() else 0.0,
        "lateral_excursion_m": float(np.abs(L["x"][after, 1] - L["x"][np.argmax(after), 1]).max())
        if after.any() else 0.0,
        "touchdown_kinds": {k: sum(1 for e in result.fsm_events if e[1] == k)
                            for k in ("touchdown", "early", "late", "forced", "scheduled")},
        "foothold_error_median_m": float(np.median(fh_err)) if fh_err else None,
        "foothold_error_max_m": float(np.max(fh_err)) if fh_err else None,
        "footholds_on_flat_fraction": float(np.mean(flat_ok)) if flat_ok else None,
        "footholds_steppable_fraction": steppable,
        "footholds_ground": {k: ground.count(k) for k in GROUND_KINDS},
        "left_walkway": "off_walkway" in ground,
        "touchdown_log": [[float(t_), foot, *np.round(pos, 4).tolist(), *np.round(tgt, 4).tolist(),
                           bool(stack.touchdown_steppable[k]) if k < len(stack.touchdown_steppable) else None,
                           flat_ok[k]] for k, (t_, foot, pos, tgt) in enumerate(tds)],
        "perception_updates": stack.perception.updates, "footholds_moved": stack.perception.moved,
        "lane_changes": stack.lane_changes, "footstep_plans_unsafe": stack.footstep_unsafe,
        "mpc_soft_reach_solves": stack.mpc.soft_solves,
        "touchdowns_advanced": stack.touchdowns_advanced,
        "touchdown_advance_s": round(stack.touchdown_advance_s, 4),
        "safe_swing_stances": stack.safe_swing_stances,
        "foothold_fallback_stances": stack.fallback_stances,
        "foothold_capture_reorders": stack.capture_reorders,
        "foothold_sagittal_reorders": stack.sagittal_reorders,
        "corridor_solves": stack.corridor_solves,
        "corridor_infeasible": stack.corridor_infeasible,
        "swing_heights_from_map": stack.swing_heights_from_map,
        "gated_pins": stack.gated_pins, "gated_pins_replaced": stack.gated_pins_replaced,
        "gated_pins_soft": stack.gated_pins_soft,
        **tracking_metrics(result, t_start),
        "mpc_solves": result.mpc_solves, "mpc_failures": result.mpc_failures,
        "timing_share": summary["timing_share"], "timing_s": summary["timing_s"],
        "real_time_factor": summary["real_time_factor"],
        "real_time_factor_cpu": summary["real_time_factor_cpu"], "terrain": terrain.name,
        "push": None if push is None else {"time": push[0], "force": push[1].tolist(), "duration": push[2]},
        "stack_overrides": overrides, "stack_config": scfg.to_dict(),
    }


def main(argv=None):
    return experiment_main("walk", Config, run, argv, doc=__doc__)


if __name__ == "__main__":
    main()
