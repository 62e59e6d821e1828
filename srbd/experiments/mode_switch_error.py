"""Fig. 6: prediction error when the planner switches stance 50 ms before the foot lands (ground thought
higher than it is): nominal and residual models with the wrong switch, the residual model with the correct
switch; metric: how long the residual model takes to recover.

A closed-loop run of the stack's best stepping (``stack`` overrides, default ``BEST_STACK``) is recorded;
for the ``step``-th touchdown after the take-over, the estimator data are labelled twice from the raw log
(feet, contact forces, centres of pressure): with the switch at the actual footfall (first measured contact
of the swing foot) and with a switch ``lead`` s earlier, when the swing foot is still in the air (from
then on the sample uses the new stance's nominal model, its foot position and its — zero — contact force,
which is what an early planner switch feeds the estimator). Both are replayed with the online estimator
(``structure``, N = ``window``, λ = ``ridge``, out of sample). The time axis puts the footfall at
``0.35 s`` and the wrong switch at ``0.35 − lead`` (the report: 0.30 s). The controller itself switched at
the detected touchdown; only the estimator sees the wrong switch (a replay of the recorded data).

Recovery time: from the wrong switch until the residual model's error (wrong switch) falls below
``recovery_factor`` times the median error of the correctly switched residual model over the same interval
(switch to footfall) and stays there for 5 ms; None if that does not happen before the footfall.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from srbd.experiments.common import experiment_main

LAND = 0.35


@dataclass(frozen=True)
class Config:
    duration: float = 3.0
    speed: float = 0.5
    step: int = 2
    lead: float = 0.05
    window: int = 140
    ridge: float = 0.2
    structure: str = "dense"
    recovery_factor: float = 2.0
    stack: str | None = None

    @classmethod
    def quick(cls) -> Config:
        return cls(duration=1.9, step=1)

    def __post_init__(self):
        if not (0 < self.lead < 0.3):
            raise ValueError("lead must be in (0, 0.3) s")
        if self.step < 1 or not self.duration > 0:
            raise ValueError("step must be >= 1 and duration > 0")
        if self.structure not in ("dense", "sparse"):
            raise ValueError("structure must be 'dense' or 'sparse'")
        if not self.recovery_factor > 1:
            raise ValueError("recovery_factor must be > 1")


def relabel(log: dict, switch_time: float, old: str, new: str, t0: float, t1: float) -> dict:
    """Estimator samples on ``[t0, t1)`` with the stance ``old`` before ``switch_time`` and ``new`` after:
    ``r`` the stance foot centre, ``u`` its measured force and moment about ``r`` (rows y, z)."""
    sel = (log["t"] >= t0) & (log["t"] < t1)
    t = log["t"][sel]
    feet = {"left": 0, "right": 1}
    stance = np.where(t < switch_time, feet[old], feet[new])
    idx = np.arange(len(t))
    r = log["foot"][sel][idx, stance]
    f = log["force"][sel][idx, stance]
    cop = log["cop"][sel][idx, stance]
    contact = log["contact"][sel][idx, stance] > 0
    m = np.cross(cop - r, f) * contact[:, None]
    u = np.hstack([f, m[:, 1:3]])
    return {"t": t, "x": log["x"][sel], "xdot": log["xdot"][sel], "r": r, "u": u,
            "mode": np.where(stance == 0, 1, -1)}


def recovery_time(t_rel: np.ndarray, err: np.ndarray, switch: float, level: float, hold: float = 0.005):
    """s from ``switch`` until ``err`` stays below ``level`` for ``hold`` s (after rising above it); None if
    never."""
    after = t_rel >= switch
    above = after & (err > level)
    if not above.any():
        return 0.0
    first_above = np.flatnonzero(above)[0]
    dt = float(np.median(np.diff(t_rel)))
    need = max(int(round(hold / dt)), 1)
    below = err <= level
    for i in range(first_above, len(err) - need + 1):
        if below[i:i + need].all():
            return float(t_rel[i] - switch)
    return None


def run(config: Config, out: Path, seed: int, progress: bool = True) -> dict:
    import matplotlib.pyplot as plt

    from estimation.analysis import replay
    from srbd.closed_loop import record_walk, walk_record
    from srbd.experiments.residual_accuracy import nominal_matrices

    out = Path(out)  # the closed loop is deterministic: the seed is only recorded
    result, stack, overrides = record_walk(config, out, "mode_switch_error", progress=progress,
                                           residual_structure=config.structure)
    L = result.log
    lifts = [(e[0], e[2]) for e in result.fsm_events if e[1] == "liftoff"]
    if len(lifts) < config.step:
        raise RuntimeError(f"the run took {len(lifts)} steps; step {config.step} was asked for "
                           f"(fell={result.fell} at {result.fall_time})")
    t_lift, swing = lifts[config.step - 1]
    old = "left" if swing == "right" else "right"
    lands = [e.time for e in result.contact_events
             if e.kind == "touchdown" and e.foot == swing and e.time > t_lift + 0.1]
    if not lands:
        raise RuntimeError(f"the swing foot of step {config.step} never landed (fell={result.fell})")
    t_land = lands[0]
    t0 = max(t_lift, t_land - LAND)  # samples from the lift-off of this step
    t1 = min(t_land + 0.15, L["t"][-1] + 1e-9)
    runs = {}
    for name, switch in (("correct", t_land), ("wrong", t_land - config.lead)):
        S = relabel(L, switch, old, swing, t0, t1)
        A, B, b = nominal_matrices(stack.model, S["mode"])
        rep = replay(S["x"], S["r"], S["u"], S["xdot"], A, B, b, structure=config.structure,
                     window=config.window, ridge=config.ridge)
        runs[name] = {"t_rel": S["t"] - t_land + LAND, "nominal": rep["error_nominal"],
                      "residual": rep["error_prior"]}
    t_rel = runs["correct"]["t_rel"]
    switch_rel = LAND - config.lead
    gap = (t_rel >= switch_rel) & (t_rel < LAND)
    level = config.recovery_factor * float(np.nanmedian(runs["correct"]["residual"][gap]))
    upto = t_rel < LAND
    rec = recovery_time(t_rel[upto], runs["wrong"]["residual"][upto], switch_rel, level)
    post = (t_rel >= LAND) & (t_rel < LAND + 0.05)

    def med(series, mask):
        vals = series[mask]
        vals = vals[np.isfinite(vals)]
        return float(np.median(vals)) if vals.size else None

    fig, ax = plt.subplots(figsize=(9, 4.5))
    ax.semilogy(t_rel, runs["wrong"]["residual"], color="C0", lw=0.8, label="residual, wrong switch")
    ax.semilogy(t_rel, runs["wrong"]["nominal"], color="C2", lw=0.8, label="nominal, wrong switch")
    ax.semilogy(t_rel, runs["correct"]["residual"], color="C1", lw=0.8, label="residual, correct switch")
    ax.axvline(switch_rel, color="k", ls="--", lw=0.8)
    ax.axvline(LAND, color="k", ls=":", lw=0.8)
    ax.axhline(level, color="grey", lw=0.6, label="recovery level")
    ax.set(xlabel="t (s; footfall at 0.35)", ylabel="‖ẋ − model‖",
           title=f"mode_switch_error: planner switch at {switch_rel:.2f} s, footfall at {LAND} s; "
                 f"recovery {rec if rec is None else round(rec * 1e3, 1)} ms")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "mode_switch_error.png", dpi=110)
    plt.close(fig)
    return {
        "residual_recovery_time_s": rec,
        "recovery_level": level,
        "median_error_between_switch_and_footfall": {
            "nominal_wrong": med(runs["wrong"]["nominal"], gap),
            "residual_wrong": med(runs["wrong"]["residual"], gap),
            "nominal_correct": med(runs["correct"]["nominal"], gap),
            "residual_correct": med(runs["correct"]["residual"], gap)},
        "median_error_50ms_after_footfall": {
            "nominal_wrong": med(runs["wrong"]["nominal"], post),
            "residual_wrong": med(runs["wrong"]["residual"], post),
            "residual_correct": med(runs["correct"]["residual"], post)},
        "step": config.step, "liftoff_time_s": float(t_lift), "footfall_time_s": float(t_land),
        "wrong_switch_time_s": float(t_land - config.lead), "swing_foot": swing,
        "run": {"steps": result.steps, "fell": result.fell, "time_to_fall_s": result.fall_time,
                "note": "closed loop switched at the detected touchdown; the wrong switch is applied to the "
                        "estimator's data (replay of the recorded log)"},
        **walk_record(result, stack, overrides),
    }


def main(argv=None):
    return experiment_main("mode_switch_error", Config, run, argv, doc=__doc__)


if __name__ == "__main__":
    main()
