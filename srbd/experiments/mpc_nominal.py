"""Fig. 2: the SRBD MPC with the nominal linear model (no residuals) in closed loop on the PyBullet Cassie.

The stack (``srbd.stack``) stands, shifts its weight towards the first stance foot, then hands over to the
MPC (``ocp.SrbdMpc``, linearized about the static standing pose, report eq 5) at ``mpc_rate``; the OSC maps
the MPC's stance force to the stance leg by ``τ = −Jᵀf`` (the report's low level) and tracks pelvis
orientation, CoM height and the swing foot. Plotted: CoM position and pelvis orientation against the MPC's
plan (desired), commanded vs measured stance force, the stance modes. Metrics: ``steps``,
``time_to_fall_s`` (null if it never fell), tracking RMS errors, MPC solve times, timing shares and the
real-time factor. ``--stack "key=value,..."`` sets any other ``StackConfig`` field.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from srbd.experiments.common import experiment_main


@dataclass(frozen=True)
class Config:
    duration: float = 10.0
    speed: float = 0.5
    mpc_rate: float = 50.0
    stack: str = ""

    @classmethod
    def quick(cls) -> Config:
        return cls(duration=2.5)

    def __post_init__(self):
        if not self.duration > 0:
            raise ValueError("duration must be > 0 s")


def plot_tracking(result, start_time: float, path: Path, title: str) -> None:
    import matplotlib.pyplot as plt

    L = result.log
    t = L["t"]
    single = L["mode"] != 0
    fig, ax = plt.subplots(2, 2, figsize=(12, 7), sharex=True)
    for k, name in enumerate(("x", "y", "z")):
        ax[0, 0].plot(t, L["x"][:, k], color=f"C{k}", label=f"CoM {name}")
        ax[0, 0].plot(t[single], L["xref"][single, k], "--", color=f"C{k}", lw=0.8)
    ax[0, 0].set(title="CoM position (m): actual (solid), desired (dashed)")
    ax[0, 0].legend(fontsize=7)
    for k, name in enumerate(("roll", "pitch", "yaw")):
        ax[0, 1].plot(t, L["x"][:, 3 + k], color=f"C{k}", label=name)
    ax[0, 1].axhline(0.0, color="k", ls="--", lw=0.8)
    ax[0, 1].set(title="pelvis orientation (rad): actual, desired 0 (dashed)")
    ax[0, 1].legend(fontsize=7)
    ax[1, 0].plot(t, L["u_cmd"][:, 2], label="MPC f_z", lw=0.8)
    ax[1, 0].plot(t, L["u"][:, 2], label="measured stance f_z", lw=0.8)
    ax[1, 0].plot(t, L["u_cmd"][:, 1], label="MPC f_y", lw=0.8)
    ax[1, 0].plot(t, L["u"][:, 1], label="measured f_y", lw=0.8)
    top = max(float(np.max(L["u_cmd"][:, 2], initial=0.0)), 400.0) * 1.3
    ax[1, 0].set(title="stance force (N; impact spikes clipped)", xlabel="t (s)", ylim=(-0.6 * top, top))
    ax[1, 0].legend(fontsize=7)
    ax[1, 1].plot(t, L["x"][:, 6], label="v_x")
    ax[1, 1].plot(t, L["x"][:, 7], label="v_y")
    ax[1, 1].plot(t[single], L["xref"][single, 6], "--", lw=0.8, color="C0", label="desired v_x")
    ax[1, 1].plot(t, 0.3 * L["mode"], "k", lw=0.6, label="stance (+L/-R)")
    ax[1, 1].set(title="CoM velocity (m/s), stance", xlabel="t (s)")
    ax[1, 1].legend(fontsize=7)
    for a in ax.ravel():
        a.axvline(start_time, color="grey", ls=":", lw=0.8)
        if result.fell:
            a.axvline(result.fall_time, color="r", ls="--", lw=0.8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(config: Config, out: Path, seed: int, progress: bool = True) -> dict:
    from srbd.closed_loop import simulate, stack_config, tracking_metrics

    # the closed loop is deterministic; the seed is recorded
    out = Path(out)
    stack_cfg = stack_config(config.stack, speed=config.speed, mpc_rate=config.mpc_rate)
    result, stack, sim = simulate(stack_cfg, config.duration, log_dir=out / "log", progress=progress,
                                  desc="mpc_nominal")
    sim.close()
    summary = result.summary()
    metrics = {
        "steps": result.steps,
        "time_to_fall_s": result.fall_time,
        "time_walked_s": (result.fall_time if result.fell else result.duration_s) - stack_cfg.start_time,
        "fell": result.fell,
        "fall_reason": result.fall_reason,
        "duration_s": result.duration_s,
        "mpc_start_s": stack_cfg.start_time,
        "touchdown_kinds": [e[1] for e in result.fsm_events if e[1] != "liftoff"],
        **tracking_metrics(result, stack_cfg.start_time),
        "mpc_solves": result.mpc_solves,
        "mpc_failures": result.mpc_failures,
        "timing_share": summary["timing_share"],
        "real_time_factor": summary["real_time_factor"],
        "osc": summary["osc"],
        "stack_config": stack_cfg.to_dict(),
    }
    plot_tracking(result, stack_cfg.start_time, out / "mpc_nominal.png",
                  f"mpc_nominal: nominal linear SRBD MPC, v = {config.speed} m/s: steps = {result.steps}, "
                  f"fell = {result.fell}" + (f" at {result.fall_time:.2f} s" if result.fell else ""))
    return metrics


def main(argv=None):
    return experiment_main("mpc_nominal", Config, run, argv, doc=__doc__)


if __name__ == "__main__":
    main()
