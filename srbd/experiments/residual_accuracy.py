"""Fig. 3: prediction error ‖ẋ − model‖ of the nominal, dense-residual and sparse-residual SRBD models along a
closed-loop walking run, plus a sweep of the window N and the ridge λ replayed offline on the recorded run.

The run is the stack's best stepping (``stack`` overrides, default ``BEST_STACK``: the OSC tracks the MPC's
stance force and planned CoM); residuals are estimated online but, by default, not fed to the MPC
(``--stack residuals=true`` feeds them). Every single-stance tick the sample ``(x, r, u, ẋ)`` (ẋ from the
sim's SRBD readout, u the measured stance-foot force and moment) and the nominal ``(A, B, b)`` of the planned
stance go to a dense and a sparse estimator (N = ``window``, λ = ``ridge``, report: 140 samples at 2 kHz
and 0.2); the errors are one step ahead, out of sample (estimate from the samples before t, predict, then
add). Metrics: median (and p95) error of each model mid-stride vs within ``impact_window`` s (20 ms) of a
foot's touchdown; for every (structure, N, λ) of the sweep, replayed with ``estimation.analysis.replay`` on
the log, the same medians.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from srbd.experiments.common import experiment_main

MODELS = ("nominal", "dense", "sparse")


@dataclass(frozen=True)
class Config:
    duration: float = 8.0
    speed: float = 0.5
    window: int = 140
    ridge: float = 0.2
    impact_window: float = 0.02
    sweep_windows: tuple[int, ...] = (35, 70, 140, 280, 560)
    sweep_ridges: tuple[float, ...] = (0.02, 0.2, 2.0, 20.0)
    stack: str | None = None

    @classmethod
    def quick(cls) -> Config:
        return cls(duration=2.2, sweep_windows=(70, 140), sweep_ridges=(0.2, 2.0))

    def __post_init__(self):
        if not self.duration > 0:
            raise ValueError("duration must be > 0 s")
        if not (isinstance(self.window, int) and self.window >= 1) or not self.ridge >= 0:
            raise ValueError("window must be a positive integer and ridge >= 0")
        if not self.impact_window >= 0:
            raise ValueError("impact_window must be >= 0 s")


def samples(log: dict) -> dict:
    """The estimator samples of a closed-loop log (single-stance ticks): t, x, r, u, xdot, stance, preds."""
    sel = log["sample"] > 0
    return {k: log[k][sel] for k in ("t", "x", "r", "u", "xdot", "mode", "pred_nominal", "pred_dense",
                                      "pred_sparse")}


def nominal_matrices(model, mode: np.ndarray):
    """Per-sample nominal (A, B, b) of the stance (+1 left, −1 right)."""
    mats = {s: model.linearize(s) for s in ("left", "right")}
    names = np.where(mode > 0, "left", "right")
    A = np.stack([mats[s][0] for s in names])
    B = np.stack([mats[s][1] for s in names])
    b = np.stack([mats[s][2] for s in names])
    return A, B, b


def impact_indices(t: np.ndarray, impact_times: np.ndarray) -> np.ndarray:
    """Sample indices of the first sample at or after each impact time."""
    idx = np.searchsorted(t, impact_times, side="left")
    return np.unique(idx[idx < len(t)])


def run(config: Config, out: Path, seed: int, progress: bool = True) -> dict:
    import matplotlib.pyplot as plt
    from tqdm import tqdm

    from estimation.analysis import prediction_error_summary, replay
    from srbd.closed_loop import record_walk, walk_record

    out = Path(out)  # the closed loop is deterministic: the seed is only recorded
    result, stack, overrides = record_walk(config, out, "residual_accuracy", progress=progress)
    scfg = stack.config
    S = samples(result.log)
    t = S["t"]
    impacts = result.impact_times()
    impacts = impacts[impacts >= scfg.start_time]
    err = {m: np.linalg.norm(S["xdot"] - S[f"pred_{m}"], axis=1) for m in MODELS}
    # the first sample of each estimator carries no out-of-sample estimate yet: keep it (zero residual)
    summary = prediction_error_summary(err, t, impacts, window=config.impact_window)

    # offline sweep on the log
    A, B, b = nominal_matrices(stack.model, S["mode"])
    imp_idx = impact_indices(t, impacts)
    sweep = []
    grid = [(s, n, lam) for s in ("dense", "sparse") for n in config.sweep_windows
            for lam in config.sweep_ridges]
    for structure, n, lam in tqdm(grid, disable=not progress, desc="replay sweep"):
        rep = replay(S["x"], S["r"], S["u"], S["xdot"], A, B, b, impacts=imp_idx, structure=structure,
                     window=int(n), ridge=float(lam))
        s = prediction_error_summary({"e": rep["error_prior"]}, t, impacts, window=config.impact_window)["e"]
        sweep.append({"structure": structure, "window": int(n), "ridge": float(lam),
                      "median_mid_stride": s["mid_stride"]["median"],
                      "median_near_impact": s["near_impact"]["median"],
                      "median_all": s["all"]["median"]})

    steps = result.steps
    fig, ax = plt.subplots(1, 2, figsize=(13, 4.5), gridspec_kw={"width_ratios": [2, 1]})
    for m, c in zip(MODELS, ("C2", "C0", "C1")):
        ax[0].semilogy(t, np.maximum(err[m], 1e-6), lw=0.6, color=c,
                       label=f"{m} (median {np.median(err[m]):.3g})")
    for ti in impacts:
        ax[0].axvline(ti, color="grey", lw=0.5, ls=":")
    ax[0].set(title=f"‖ẋ − model‖ one step ahead (N={config.window}, λ={config.ridge}); dotted: touchdowns",
              xlabel="t (s)")
    ax[0].legend(fontsize=8)
    for structure, mk in (("dense", "o-"), ("sparse", "s--")):
        for lam in config.sweep_ridges:
            rows = [r for r in sweep if r["structure"] == structure and r["ridge"] == lam]
            ax[1].plot([r["window"] for r in rows], [r["median_mid_stride"] for r in rows], mk, ms=3,
                       label=f"{structure} λ={lam:g}")
    ax[1].axhline(summary["nominal"]["mid_stride"]["median"], color="C2", lw=0.8, label="nominal")
    ax[1].set(xscale="log", yscale="log", xlabel="window N (samples)",
              title="median error mid-stride (replay)")
    windows = sorted({r["window"] for r in sweep})
    ax[1].set_xticks(windows, [str(w) for w in windows], minor=False)
    ax[1].set_xticks([], minor=True)
    ax[1].legend(fontsize=6, ncol=2)
    fig.suptitle(f"residual_accuracy: {steps} steps, fell={result.fell}")
    fig.tight_layout()
    fig.savefig(out / "residual_accuracy.png", dpi=110)
    plt.close(fig)

    best = min((r for r in sweep if r["median_mid_stride"] is not None), key=lambda r: r["median_mid_stride"])
    metrics = {
        "median_error": {m: {"mid_stride": summary[m]["mid_stride"]["median"],
                             "near_impact": summary[m]["near_impact"]["median"],
                             "all": summary[m]["all"]["median"]} for m in MODELS},
        "p95_error": {m: {"mid_stride": summary[m]["mid_stride"]["p95"],
                          "near_impact": summary[m]["near_impact"]["p95"]} for m in MODELS},
        "improvement_mid_stride": {
            m: summary["nominal"]["mid_stride"]["median"] / summary[m]["mid_stride"]["median"]
            for m in ("dense", "sparse")},
        "impact_window_s": config.impact_window,
        "samples": int(len(t)), "impacts": int(len(impacts)),
        "sweep": sweep, "sweep_best_mid_stride": best,
        "run": {"steps": steps, "fell": result.fell, "time_to_fall_s": result.fall_time,
                "duration_s": result.duration_s, "residuals_fed_to_mpc": scfg.residuals,
                "note": "figures use the steps this run took" + (" before it fell" if result.fell else "")},
        **walk_record(result, stack, overrides),
        "real_time_factor": result.real_time_factor,
    }
    return metrics


def main(argv=None):
    return experiment_main("residual_accuracy", Config, run, argv, doc=__doc__)


if __name__ == "__main__":
    main()
