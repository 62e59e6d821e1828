"""Stepping in place with the OSC (ocp.osc) on the PyBullet Cassie, no MPC.

A periodic schedule (``single_support`` s on one foot, ``double_support`` s on both) drives the stance FSM
(touchdown from the measured normal force, early/late handling); the swing foot goes to a capture-point
foothold (``p_com + (v_com - v_des) sqrt(z/g)`` plus half the step width sideways, ``v_des`` pulling the CoM
back home), with a swing apex of ``swing_height``. In single stance the OSC tracks pelvis orientation, CoM
height, the CoM along the heading (the foot's pitch moment makes it controllable) and the swing foot. The
planned stance force (LIP: along foot -> CoM, vertical part ``m (g + PD(height))``) enters through
``stance_force``: "jacobian" (the report's ``τ = -Jᵀf`` on the stance leg), "track" (force objective in
the QP) or "none" (ignored). The OSC runs every ``control_decimation`` sim ticks (default 1: 2 kHz; 2:
1 kHz with a zero-order hold).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from srbd.experiments.common import experiment_main


@dataclass(frozen=True)
class Config:
    duration: float = 8.0
    single_support: float = 0.35
    double_support: float = 0.10
    start_time: float = 0.5
    swing_height: float = 0.08
    step_width: float = 0.27
    stance_force: str = "track"
    w_force: float = 1e-3
    use_contact: bool = True
    swing_duration: float | None = None
    velocity: tuple[float, float] = (0.0, 0.0)
    home_gain: float = 1.0
    impact_invariant: bool = False
    dt: float = 0.0005
    control_decimation: int = 1

    @classmethod
    def quick(cls) -> Config:
        return cls(duration=1.3, start_time=0.3)

    def __post_init__(self):
        if not self.duration > 0 or not self.dt > 0:
            raise ValueError("duration and dt must be > 0")
        if self.control_decimation < 1:
            raise ValueError("control_decimation must be >= 1 (1: OSC every sim tick)")


def run(config: Config, out: Path, seed: int, progress: bool = True) -> dict:
    import matplotlib.pyplot as plt

    from ocp.osc import LowLevelController, OscConfig, RobotSpec
    from ocp.osc_stance import FsmConfig, SteppingConfig, SteppingController, StepSchedule
    from sim.cassie_sim import CassieSim

    # deterministic run; the seed is recorded
    sim = CassieSim(dt=config.dt)
    sim.reset()
    ctrl = LowLevelController(RobotSpec.from_cassie(sim.cassie),
                              OscConfig(stance_force=config.stance_force, w_force=config.w_force,
                                        impact_invariant=config.impact_invariant))
    q, v = sim.state()
    ctrl.set_nominal(q)
    ctrl.compute_terms(q, v)
    schedule = StepSchedule(single_support=config.single_support, double_support=config.double_support,
                            start_time=config.start_time)
    stepper = SteppingController(
        ctrl, schedule,
        SteppingConfig(com_height=float(ctrl.com[2]), step_width=config.step_width,
                       swing_height=config.swing_height, swing_duration=config.swing_duration,
                       velocity=tuple(config.velocity), home_gain=config.home_gain),
        FsmConfig(use_contact=config.use_contact))
    n = int(round(config.duration / config.dt))
    log = {k: [] for k in ("t", "com_x", "com_y", "com_z", "z", "fz_l", "fz_r", "mode", "tau_ratio", "tick")}
    touchdowns = []
    force_err_qp, force_err_sim = [], []
    prev_mode = "double"
    t_start = time.perf_counter()
    for tick in tqdm(range(n), disable=not progress, desc="step_in_place", mininterval=1.0):
        q, v = sim.state()
        c = sim.contact_forces()
        t0 = time.perf_counter()
        if tick % config.control_decimation == 0:  # zero-order hold between OSC updates
            tau = stepper.update(sim.time, q, v, {f: float(c[f].force[2]) for f in c})
        t1 = time.perf_counter()
        mode = stepper.fsm.mode
        plan = stepper.last_plan
        if mode != "double" and plan is not None and plan.force is not None:
            sim_f = c[mode].force  # measured at the previous tick (the plan is recomputed every tick)
            force_err_qp.append(float(np.linalg.norm(ctrl.last.contact_forces.sum(axis=0) - plan.force)))
            force_err_sim.append(float(np.linalg.norm(sim_f - plan.force)))
        if prev_mode != "double" and mode == "double" and stepper.last_target is not None:
            foot = "right" if prev_mode == "left" else "left"
            touchdowns.append((sim.time, foot, ctrl.foot_position(foot), stepper.last_target.copy()))
        prev_mode = mode
        sim.step(tau)
        log["t"].append(sim.time)
        log["com_x"].append(ctrl.com[0])
        log["com_y"].append(ctrl.com[1])
        log["com_z"].append(ctrl.com[2])
        log["z"].append(q[2])
        log["fz_l"].append(c["left"].force[2])
        log["fz_r"].append(c["right"].force[2])
        log["mode"].append({"double": 0, "left": 1, "right": -1}[mode])
        log["tau_ratio"].append(np.max(np.abs(tau) / ctrl.tau_limit))
        log["tick"].append(t1 - t0)
        if sim.fallen:
            break
    wall = time.perf_counter() - t_start
    arr = {k: np.asarray(v) for k, v in log.items()}
    stats = ctrl.stats.summary()
    kinds = [e[1] for e in stepper.fsm.events]
    fh_err = [float(np.linalg.norm((pos - tgt)[:2])) for _, _, pos, tgt in touchdowns]

    fig, ax = plt.subplots(2, 2, figsize=(11, 7))
    ax[0, 0].plot(arr["com_x"], arr["com_y"], lw=0.8, label="CoM")
    for _, foot, pos, tgt in touchdowns:
        ax[0, 0].plot(pos[0], pos[1], "o", color="C1" if foot == "left" else "C2", ms=4)
        ax[0, 0].plot(tgt[0], tgt[1], "x", color="k", ms=4)
    ax[0, 0].set(title="CoM path, touchdowns (o) and targets (x), m")
    ax[0, 0].set_aspect("equal", adjustable="datalim")
    ax[0, 1].plot(arr["t"], arr["com_z"], label="CoM z")
    ax[0, 1].plot(arr["t"], arr["z"], label="pelvis z")
    ax[0, 1].set(title="heights (m)", xlabel="t (s)")
    ax[0, 1].legend()
    ax[1, 0].plot(arr["t"], arr["fz_l"], label="left")
    ax[1, 0].plot(arr["t"], arr["fz_r"], label="right")
    ax[1, 0].plot(arr["t"], 200 * arr["mode"], "k", lw=0.6, label="FSM (+left/-right)")
    ax[1, 0].set(title="normal forces (N)", xlabel="t (s)")
    ax[1, 0].legend(fontsize=7)
    ax[1, 1].hist(arr["tick"] * 1e3, bins=100, range=(0, np.percentile(arr["tick"] * 1e3, 99.5)))
    ax[1, 1].set(title="OSC tick time (ms)", xlabel="ms")
    fig.suptitle(f"step_in_place ({config.stance_force}): fell={sim.fallen}, steps={stepper.fsm.steps}")
    fig.tight_layout()
    fig.savefig(Path(out) / "step_in_place.png", dpi=110)
    plt.close(fig)
    return {
        "fell": bool(sim.fallen),
        "fall_reason": sim.fall_reason,
        "duration_s": float(sim.time),
        "steps": int(stepper.fsm.steps),
        "touchdowns": {k: kinds.count(k) for k in ("touchdown", "early", "late", "forced", "scheduled")},
        "control_rate_hz": 1.0 / (config.dt * config.control_decimation),
        "zero_order_hold": config.control_decimation > 1,
        "controller_time_median_ms": float(np.median(arr["tick"][::config.control_decimation]) * 1e3),
        "controller_time_p99_ms": float(np.percentile(arr["tick"][::config.control_decimation], 99) * 1e3),
        "foothold_error_median_m": float(np.median(fh_err)) if fh_err else None,
        "foothold_error_max_m": float(np.max(fh_err)) if fh_err else None,
        "com_drift_max_m": float(np.max(np.hypot(arr["com_x"] - arr["com_x"][0],
                                                 arr["com_y"] - arr["com_y"][0]))),
        "com_height_error_max_m": float(np.max(np.abs(arr["com_z"] - arr["com_z"][0]))),
        "max_torque_ratio": float(arr["tau_ratio"].max()),
        "stance_force_error_qp_median_n": float(np.median(force_err_qp)) if force_err_qp else None,
        "stance_force_error_sim_median_n": float(np.median(force_err_sim)) if force_err_sim else None,
        "qp": stats,
        "real_time_factor": float(sim.time / wall),
    }


def main(argv=None):
    return experiment_main("step_in_place", Config, run, argv, doc=__doc__)


if __name__ == "__main__":
    main()
