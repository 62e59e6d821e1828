"""Standing in double support with the OSC (ocp.osc) on the PyBullet Cassie, with a lateral push.

The standing controller tracks pelvis orientation (level), pelvis height (``height``) and the CoM over the
middle of the feet; one OSC QP (KKT fast path, exact active set, Clarabel fallback) every
``control_decimation`` sim ticks (default 1: 2 kHz; 2: 1 kHz with a zero-order hold). At ``push_time`` a
``push_force`` N lateral force is applied to the pelvis for ``push_duration`` s. Metrics: fell,
pelvis-height error, QP path counts, torque-limit use, controller time per tick (median/p99) and the
closed-loop real-time factor (sim + controller, one core).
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
    duration: float = 10.0
    height: float = 0.95
    push_time: float = 5.0
    push_force: float = 50.0
    push_duration: float = 0.1
    push_direction: tuple[float, float, float] = (0.0, 1.0, 0.0)
    dt: float = 0.0005
    control_decimation: int = 1
    cone: str = "pyramid"

    @classmethod
    def quick(cls) -> Config:
        return cls(duration=1.0, push_time=0.4)

    def __post_init__(self):
        if not self.duration > 0 or not self.dt > 0:
            raise ValueError("duration and dt must be > 0")
        if self.control_decimation < 1:
            raise ValueError("control_decimation must be >= 1 (1: OSC every sim tick)")
        if np.linalg.norm(self.push_direction) == 0:
            raise ValueError("push_direction must be non-zero")


def run(config: Config, out: Path, seed: int, progress: bool = True) -> dict:
    import matplotlib.pyplot as plt

    from ocp.osc import LowLevelController, OscConfig, RobotSpec
    from ocp.osc_stance import StandingConfig, StandingController
    from sim.cassie_sim import CassieSim

    # no randomness in this experiment; the seed is recorded
    sim = CassieSim(dt=config.dt)
    sim.reset()
    ctrl = LowLevelController(RobotSpec.from_cassie(sim.cassie), OscConfig(cone=config.cone))
    q, v = sim.state()
    ctrl.set_nominal(q)
    stand = StandingController(ctrl, StandingConfig(base_height=config.height))
    n = int(round(config.duration / config.dt))
    direction = np.asarray(config.push_direction, float)
    push = config.push_force * direction / np.linalg.norm(direction)
    log = {k: [] for k in ("t", "z", "y", "com_y", "fz_l", "fz_r", "tau_ratio", "tick")}
    sim_time = 0.0
    t_start = time.perf_counter()
    pushed = False
    for tick in tqdm(range(n), disable=not progress, desc="stand", mininterval=1.0):
        q, v = sim.state()
        if not pushed and sim.time >= config.push_time - 1e-12:
            sim.apply_push(push, config.push_duration)
            pushed = True
        t0 = time.perf_counter()
        if tick % config.control_decimation == 0:  # zero-order hold between OSC updates
            tau = stand.update(sim.time, q, v)
        t1 = time.perf_counter()
        sim.step(tau)
        sim_time += time.perf_counter() - t1
        c = sim.contact_forces()
        log["t"].append(sim.time)
        log["z"].append(q[2])
        log["y"].append(q[1])
        log["com_y"].append(ctrl.com[1])
        log["fz_l"].append(c["left"].force[2])
        log["fz_r"].append(c["right"].force[2])
        log["tau_ratio"].append(np.max(np.abs(tau) / ctrl.tau_limit))
        log["tick"].append(t1 - t0)
        if sim.fallen:
            break
    wall = time.perf_counter() - t_start
    arr = {k: np.asarray(v) for k, v in log.items()}
    err = np.abs(arr["z"] - config.height)
    after_push = arr["t"] > config.push_time
    stats = ctrl.stats.summary()

    fig, ax = plt.subplots(2, 2, figsize=(11, 7))
    ax[0, 0].plot(arr["t"], arr["z"] - config.height)
    ax[0, 0].set(title="pelvis height error (m)", xlabel="t (s)")
    ax[0, 1].plot(arr["t"], arr["y"], label="pelvis y")
    ax[0, 1].plot(arr["t"], arr["com_y"], label="CoM y")
    ax[0, 1].axvspan(config.push_time, config.push_time + config.push_duration, color="r", alpha=0.2,
                     label=f"{config.push_force:.0f} N push")
    ax[0, 1].set(title="lateral position (m)", xlabel="t (s)")
    ax[0, 1].legend()
    ax[1, 0].plot(arr["t"], arr["fz_l"], label="left")
    ax[1, 0].plot(arr["t"], arr["fz_r"], label="right")
    ax[1, 0].set(title="normal contact force (N)", xlabel="t (s)")
    ax[1, 0].legend()
    ax[1, 1].hist(arr["tick"] * 1e3, bins=100, range=(0, np.percentile(arr["tick"] * 1e3, 99.5)))
    ax[1, 1].set(title="OSC tick time (ms)", xlabel="ms")
    fig.suptitle(f"stand: fell={sim.fallen}, max |z err|={err.max() * 1e3:.3f} mm, "
                 f"median tick {stats['tick_time_median_ms']:.2f} ms")
    fig.tight_layout()
    fig.savefig(Path(out) / "stand.png", dpi=110)
    plt.close(fig)
    return {
        "fell": bool(sim.fallen),
        "fall_reason": sim.fall_reason,
        "duration_s": float(sim.time),
        "control_rate_hz": 1.0 / (config.dt * config.control_decimation),
        "zero_order_hold": config.control_decimation > 1,
        "controller_time_median_ms": float(np.median(arr["tick"][::config.control_decimation]) * 1e3),
        "controller_time_p99_ms": float(np.percentile(arr["tick"][::config.control_decimation], 99) * 1e3),
        "height_error_max_m": float(err.max()),
        "height_error_max_after_push_m": float(err[after_push].max()) if after_push.any() else None,
        "height_within_2cm": bool(err.max() < 0.02),
        "push_survived": bool(pushed and not sim.fallen),
        "push_force_n": config.push_force,
        "push_duration_s": config.push_duration,
        "lateral_excursion_m": float(np.max(np.abs(arr["y"] - arr["y"][0]))),
        "max_torque_ratio": float(arr["tau_ratio"].max()),
        "qp": stats,
        "sim_step_time_median_ms": float(sim_time / max(len(arr["t"]), 1) * 1e3),
        "real_time_factor": float(sim.time / wall),
    }


def main(argv=None):
    return experiment_main("stand", Config, run, argv, doc=__doc__)


if __name__ == "__main__":
    main()
