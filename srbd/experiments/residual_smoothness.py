"""Figs. 4 and 7: magnitude of the residual estimates ‖B̂‖, ‖Â‖, ‖b̂‖ over four consecutive steps of a
closed-loop run, and the one-tick jumps δ_A, δ_B of the report's Assumption 2 near impacts vs mid-stride.

The run is the stack's best stepping (``stack`` overrides, default ``BEST_STACK``); the estimates are those
of the online estimator (``structure``, N = ``window``, λ = ``ridge``), recomputed tick by tick from the
recorded samples with ``estimation.analysis.replay`` (the same estimator, so the same numbers). Jumps
``δ_B = ‖B̂_{t+1} − B̂_t‖_F``, ``δ_A = ‖Â_{t+1}[x;r]_{t+1} − Â_t[x;r]_t + b̂_{t+1} − b̂_t‖`` within
``impact_window`` s of a touchdown count as "near impact". Metrics: their max/median/p95 in both regions and
the ratio of the maxima, for the dense and the sparse estimator, over the four steps shown; and the jumps
when the impact samples leave the window (``window`` ticks after a touchdown, "mid-stride" by the time
criterion, but where the estimate falls back).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from srbd.experiments.common import experiment_main


@dataclass(frozen=True)
class Config:
    duration: float = 6.0
    speed: float = 0.5
    window: int = 140
    ridge: float = 0.2
    structure: str = "dense"
    steps_shown: int = 4
    first_step: int = 1
    impact_window: float = 0.01
    stack: str | None = None

    @classmethod
    def quick(cls) -> Config:
        return cls(duration=2.3, steps_shown=2, first_step=0)

    def __post_init__(self):
        if self.structure not in ("dense", "sparse"):
            raise ValueError("structure must be 'dense' or 'sparse'")
        if not self.duration > 0 or self.steps_shown < 1 or self.first_step < 0:
            raise ValueError("need duration > 0, steps_shown >= 1, first_step >= 0")


def run(config: Config, out: Path, seed: int, progress: bool = True) -> dict:
    import matplotlib.pyplot as plt

    from estimation.analysis import impact_mask, replay, residual_smoothness
    from srbd.closed_loop import record_walk, walk_record
    from srbd.experiments.residual_accuracy import impact_indices, nominal_matrices, samples

    out = Path(out)  # the closed loop is deterministic: the seed is only recorded
    result, stack, overrides = record_walk(config, out, "residual_smoothness", progress=progress,
                                           residual_structure=config.structure)
    scfg = stack.config
    S = samples(result.log)
    t = S["t"]
    A, B, b = nominal_matrices(stack.model, S["mode"])
    # touchdown switches of the FSM after the take-over delimit the steps
    tds = result.touchdown_times()
    starts = np.concatenate([[scfg.start_time], tds])
    impacts = result.impact_times()
    impacts = impacts[impacts >= scfg.start_time]
    k0 = min(config.first_step, max(len(starts) - 1, 0))
    k1 = min(k0 + config.steps_shown, len(starts))
    # the estimator's warm-up (its first window of samples) is left out
    t_lo = max(starts[k0], t[min(config.window, len(t) - 1)]) if len(t) else starts[k0]
    t_hi = starts[k1] if k1 < len(starts) else t[-1] + 1e-9
    shown = int(k1 - k0) if k1 < len(starts) else int(len(starts) - k0)
    sel = (t >= t_lo) & (t < t_hi)
    per = {}
    reps = {}
    for structure in ("dense", "sparse"):
        rep = replay(S["x"], S["r"], S["u"], S["xdot"], A, B, b, impacts=impact_indices(t, impacts),
                     structure=structure, window=config.window, ridge=config.ridge)
        reps[structure] = rep
        sm = residual_smoothness(rep["A_hat"][sel], rep["B_hat"][sel], rep["b_hat"][sel], S["x"][sel],
                                 S["r"][sel], t[sel], impacts, window=config.impact_window)
        # the impact samples leave the window N ticks later: the estimate jumps back there
        # (every impact of the run: one just before the shown interval leaves the window inside it)
        exit_mask = impact_mask(t[sel], impacts + config.window * scfg.dt, config.impact_window)
        clean = ~(exit_mask | sm["near_impact"])
        sm["summary"]["window_exit"] = {
            key: {"max": float(sm["jumps"][key][exit_mask].max()) if exit_mask.any() else None,
                  "median": float(np.median(sm["jumps"][key][exit_mask])) if exit_mask.any() else None}
            for key in ("A", "B")}
        sm["summary"]["mid_stride_without_window_exit"] = {
            key: {"max": float(sm["jumps"][key][clean].max()) if clean.any() else None,
                  "median": float(np.median(sm["jumps"][key][clean])) if clean.any() else None}
            for key in ("A", "B")}
        per[structure] = sm
    main = per[config.structure]
    ts = t[sel]
    fig, ax = plt.subplots(2, 2, figsize=(13, 7), sharex=True)
    for a, key, name in ((ax[0, 0], "B", "‖B̂‖_F"), (ax[0, 1], "A", "‖Â‖_F"), (ax[1, 0], "b", "‖b̂‖")):
        for structure, c in (("dense", "C0"), ("sparse", "C1")):
            a.plot(ts, per[structure]["norms"][key], lw=0.8, color=c, label=structure)
        a.set(title=name)
        a.legend(fontsize=7)
    ax[1, 1].semilogy(ts[1:], np.maximum(main["jumps"]["A"], 1e-9), lw=0.6, label="δ_A (one tick)")
    ax[1, 1].semilogy(ts[1:], np.maximum(main["jumps"]["B"], 1e-9), lw=0.6, label="δ_B (one tick)")
    ax[1, 1].set(title=f"one-tick jumps ({config.structure})", xlabel="t (s)")
    ax[1, 1].legend(fontsize=7)
    for a in ax.ravel():
        for ti in impacts[(impacts >= t_lo) & (impacts < t_hi)]:
            a.axvline(ti, color="grey", lw=0.5, ls=":")
    ax[1, 0].set(xlabel="t (s)")
    fig.suptitle(f"residual_smoothness: {shown} steps (N={config.window}, λ={config.ridge}); "
                 "dotted: touchdowns")
    fig.tight_layout()
    fig.savefig(out / "residual_smoothness.png", dpi=110)
    plt.close(fig)
    return {
        "steps_shown": shown,
        "window_s": [float(t_lo), float(min(t_hi, t[-1]))],
        "delta_A": {s: per[s]["summary"]["delta_A"] for s in per},
        "delta_B": {s: per[s]["summary"]["delta_B"] for s in per},
        "jumps_when_impacts_leave_window": {s: per[s]["summary"]["window_exit"] for s in per},
        "jumps_mid_stride_excluding_window_exit": {s: per[s]["summary"]["mid_stride_without_window_exit"]
                                                   for s in per},
        "norms": {s: {k: per[s]["summary"][f"norm_{k}"] for k in ("A", "B", "b")} for s in per},
        "impact_window_s": config.impact_window,
        "run": {"steps": result.steps, "fell": result.fell, "time_to_fall_s": result.fall_time,
                "duration_s": result.duration_s,
                "note": "estimates replayed from the recorded samples with the online estimator's settings; "
                        + ("the run fell: the steps shown are those it took" if result.fell else "no fall")},
        **walk_record(result, stack, overrides),
    }


def main(argv=None):
    return experiment_main("residual_smoothness", Config, run, argv, doc=__doc__)


if __name__ == "__main__":
    main()
