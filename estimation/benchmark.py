"""Per-sample cost of the sliding-window residual estimator vs refitting the window every sample.

``estimator_benchmark()`` times ``add`` + ``estimate`` of :class:`estimation.ResidualEstimator` (rank-1
normal-equation updates, lazy Cholesky solve) for each window and structure, side by side with batch refits
of the same window every sample: ``numpy.linalg.lstsq`` on the ridge-augmented data, and the batch normal
equations ``Z^T W Z + ridge I`` solved by ``scipy.linalg.cho_factor/cho_solve``; and, as the strictest batch
baseline, the estimator itself recomputing its normal equations from the buffer at every sample
(``refactor_every=1``: same validation, same LAPACK solve, only the O(N d^2) product added). All validate the
sample and compute its label the same way and return the same estimate (checked: ``max_rel_diff``).
Numbers, not tests.

    python -m estimation.benchmark [--samples 2000] [--windows 140 200 1000] [--json out.json]
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import time

import numpy as np
import scipy
from scipy.linalg import cho_factor, cho_solve, lapack

from estimation.residual import NR, NU, NX, NZ, ResidualEstimator, _chk, _posv, sparsity_pattern

_potrs = lapack.get_lapack_funcs("potrs", dtype=np.float64)

METHODS = ("incremental", "refit_same_solver", "normal", "lstsq")


class _BatchRefit:
    """Circular buffer of (z, y, w) and a full refit of the window on every estimate()."""

    def __init__(self, structure: str, window: int, ridge: float, method: str):
        self.method, self.ridge, self.window = method, ridge, window
        self.Z = np.zeros((window, NZ))
        self.Y = np.zeros((window, NX))
        self.w = np.zeros(window)
        self.n = 0
        pattern = sparsity_pattern(structure)
        groups: dict[tuple[int, ...], list[int]] = {}
        for i in range(NX):
            groups.setdefault(tuple(np.flatnonzero(pattern[i])), []).append(i)
        self.blocks = [(np.array(f), np.array(rows)) for f, rows in groups.items()]
        self.dense = len(self.blocks) == 1
        self.ridge_rows = np.sqrt(ridge) * np.eye(NZ)
        self.zero_rows = np.zeros((NZ, NX))

    def add(self, x, r, u, xdot, A, B, b, weight=1.0):
        z = np.concatenate([_chk("x", x, (NX,)), _chk("r", r, (NR,)), _chk("u", u, (NU,)), [1.0]])
        A, B, b = _chk("A", A, (NX, 15)), _chk("B", B, (NX, NU)), _chk("b", b, (NX,))
        y = _chk("xdot", xdot, (NX,)) - (A @ z[:15] + B @ z[15:20] + b)
        if not (np.isfinite(z).all() and np.isfinite(y).all() and np.isfinite(A).all()
                and np.isfinite(B).all() and np.isfinite(b).all()):
            raise ValueError("non-finite sample")
        slot = self.n % self.window
        self.Z[slot], self.Y[slot], self.w[slot] = z, y, weight
        self.n += 1

    def estimate(self):
        Z, Y, w = self.Z, self.Y, self.w
        W = np.zeros((NX, NZ))
        if self.method == "lstsq":
            sw = np.sqrt(w)[:, None]
            Za = np.vstack([sw * Z, self.ridge_rows])
            Ya = np.vstack([sw * Y, self.zero_rows])
            for f, rows in self.blocks:
                W[np.ix_(rows, f)] = np.linalg.lstsq(Za[:, f], Ya[:, rows], rcond=None)[0].T
        else:
            Zw = Z * w[:, None]
            G = Zw.T @ Z
            G[np.diag_indices(NZ)] += self.ridge
            H = Zw.T @ Y
            for f, rows in self.blocks:
                if self.dense:
                    W[:] = cho_solve(cho_factor(G, check_finite=False), H, check_finite=False).T
                else:
                    c = cho_factor(G[np.ix_(f, f)], check_finite=False)
                    W[np.ix_(rows, f)] = cho_solve(c, H[np.ix_(f, rows)], check_finite=False).T
        return W[:, :15], W[:, 15:20], W[:, 20]


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _cholesky_rank1(L: np.ndarray, x: np.ndarray, sign: float) -> None:
    """In-place rank-1 update (sign=+1) or downdate (-1) of the lower Cholesky factor L (textbook, numpy)."""
    x = x.copy()
    n = len(x)
    for k in range(n):
        r = np.sqrt(L[k, k] ** 2 + sign * x[k] ** 2)
        c, s = r / L[k, k], x[k] / L[k, k]
        L[k, k] = r
        L[k + 1:, k] = (L[k + 1:, k] + sign * s * x[k + 1:]) / c
        x[k + 1:] = c * x[k + 1:] - s * L[k + 1:, k]


def solver_choice(repeats: int = 300, seed: int = 0) -> dict:
    """Why estimate() refactors: microseconds of a rank-1 Cholesky update + downdate of the 21x21 factor
    (numpy loop) + potrs, vs one LAPACK dposv (factor + solve) of the same system; and their agreement."""
    rng = np.random.default_rng(seed)
    Z = rng.standard_normal((200, NZ))
    G = Z.T @ Z + 0.2 * np.eye(NZ)
    H = np.asfortranarray(Z.T @ rng.standard_normal((200, NX)))
    v, w = rng.standard_normal(NZ), Z[0]
    L0 = np.linalg.cholesky(G)
    clock = time.perf_counter_ns
    t_up, t_posv = [], []
    for _ in range(repeats):
        L = L0.copy()
        t0 = clock()
        _cholesky_rank1(L, v, 1.0)
        _cholesky_rank1(L, w, -1.0)
        x_up, _ = _potrs(L, H, lower=1)
        t1 = clock()
        _, x_posv, _ = _posv(G + np.outer(v, v) - np.outer(w, w), H, lower=0)
        t2 = clock()
        t_posv.append(t2 - t1)
        t_up.append(t1 - t0)
    return {"rank1_update_downdate_solve_us": float(np.median(t_up) / 1e3),
            "dposv_factor_solve_us": float(np.median(t_posv) / 1e3),
            "max_abs_diff": float(np.abs(x_up - x_posv).max())}


def _synthetic(rng: np.random.Generator, n: int):
    """Nominal model and n samples at SRBD-like magnitudes (forces ~ m g, 1 % impact spikes x10)."""
    A, B, b = rng.standard_normal((NX, 15)), rng.standard_normal((NX, NU)), rng.standard_normal(NX)
    X = rng.standard_normal((n, NX)) * np.r_[0.1, 0.1, 1.0, 0.1, 0.1, 0.1, 0.5, 0.5, 0.5, 1, 1, 1]
    R = rng.standard_normal((n, NR)) * 0.2
    U = rng.standard_normal((n, NU)) * np.r_[30, 30, 50, 5, 5] + np.r_[0, 0, 320, 0, 0]
    U[rng.random(n) < 0.01] *= 10.0
    W_true = 0.05 * rng.standard_normal((NX, NZ))
    Zf = np.hstack([X, R, U, np.ones((n, 1))])
    Xdot = Zf @ (np.hstack([A, B, b[:, None]]) + W_true).T + 0.1 * rng.standard_normal((n, NX))
    return (A, B, b), X, R, U, Xdot


def _time(est, data, nominal, start: int, count: int):
    """Per-sample ns of add, and of add + estimate, for samples start..start+count (after warm-up)."""
    A, B, b = nominal
    X, R, U, Xdot = data
    t_add = np.empty(count, dtype=np.int64)
    t_all = np.empty(count, dtype=np.int64)
    clock = time.perf_counter_ns
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for i in range(count):
            k = start + i
            t0 = clock()
            est.add(X[k], R[k], U[k], Xdot[k], A, B, b)
            t1 = clock()
            est.estimate()
            t2 = clock()
            t_add[i] = t1 - t0
            t_all[i] = t2 - t0
    finally:
        if gc_was:
            gc.enable()
    return t_add / 1e3, t_all / 1e3


def estimator_benchmark(windows=(140, 200, 1000), structures=("dense", "sparse"), samples: int = 2000,
                        baseline_samples: int = 300, ridge: float = 0.2, seed: int = 0,
                        rounds: int = 5) -> dict:
    """Median / p99 microseconds per sample of add + estimate for the incremental estimator and the refits.

    The methods are timed interleaved, in ``rounds`` blocks each, so machine load affects them alike;
    ``best_block_median_us`` (the lowest block median) approximates a quiet machine. Returns a JSON-able
    dict: ``rows`` (one per structure, window, method), ``summary`` per structure and window (medians,
    speed-ups, agreement of the estimates), ``targets`` (DESIGN §6), ``solver_choice``, settings, platform.
    """
    if not (isinstance(rounds, int) and 1 <= rounds <= min(samples, baseline_samples)):
        raise ValueError(f"rounds must be an integer in [1, min(samples, baseline_samples)], got {rounds!r}")
    rng = np.random.default_rng(seed)
    load_start = os.getloadavg()[0]
    rows, summary = [], {}
    for structure in structures:
        for window in windows:
            window = int(window)
            n_total = window + max(samples, baseline_samples)
            nominal, X, R, U, Xdot = _synthetic(rng, n_total)
            data = (X, R, U, Xdot)
            estimators = {
                "incremental": ResidualEstimator(structure, window=window, ridge=ridge),
                "refit_same_solver": ResidualEstimator(structure, window=window, ridge=ridge,
                                                       refactor_every=1),
                "normal": _BatchRefit(structure, window, ridge, "normal"),
                "lstsq": _BatchRefit(structure, window, ridge, "lstsq"),
            }
            counts = {m: samples if m == "incremental" else baseline_samples for m in estimators}
            for est in estimators.values():
                for k in range(window):  # fill the window (untimed)
                    est.add(X[k], R[k], U[k], Xdot[k], *nominal)
            # interleave the methods in `rounds` blocks so a burst of load hits all of them alike
            times = {m: ([], []) for m in estimators}
            for rnd in range(rounds):
                for method, est in estimators.items():
                    lo, hi = counts[method] * rnd // rounds, counts[method] * (rnd + 1) // rounds
                    t_add, t_all = _time(est, data, nominal, window + lo, hi - lo)
                    times[method][0].append(t_add)
                    times[method][1].append(t_all)
            results = {}
            for method, est in estimators.items():
                # bring every estimator to the same last sample for the agreement check
                for k in range(window + counts[method], n_total):
                    est.add(X[k], R[k], U[k], Xdot[k], *nominal)
                A_hat, B_hat, b_hat = est.estimate()
                results[method] = np.hstack([A_hat, B_hat, b_hat[:, None]])
                t_add, t_all = np.concatenate(times[method][0]), np.concatenate(times[method][1])
                rows.append({
                    "structure": structure, "window": window, "method": method, "samples": counts[method],
                    "median_us": float(np.median(t_all)), "p99_us": float(np.percentile(t_all, 99)),
                    "mean_us": float(np.mean(t_all)), "max_us": float(np.max(t_all)),
                    "best_block_median_us": float(min(np.median(t) for t in times[method][1] if t.size)),
                    "add_median_us": float(np.median(t_add)),
                })
            mine = rows[-len(estimators):]
            med = {r["method"]: r["median_us"] for r in mine}
            ref = results["lstsq"]
            summary[f"{structure}/N={window}"] = {
                "incremental_median_us": med["incremental"],
                "incremental_p99_us": mine[0]["p99_us"],
                "incremental_add_median_us": mine[0]["add_median_us"],
                "refit_same_solver_median_us": med["refit_same_solver"],
                "normal_median_us": med["normal"],
                "lstsq_median_us": med["lstsq"],
                "speedup_vs_lstsq": med["lstsq"] / med["incremental"],
                "speedup_vs_normal": med["normal"] / med["incremental"],
                "speedup_vs_refit_same_solver": med["refit_same_solver"] / med["incremental"],
                "max_rel_diff": float(max(np.linalg.norm(results[m] - ref) / np.linalg.norm(ref)
                                          for m in ("incremental", "refit_same_solver", "normal"))),
            }
    inc = [s["incremental_median_us"] for s in summary.values()]
    big = [s for k, s in summary.items() if k.endswith(f"N={max(windows)}")]
    targets = {
        "median_le_25us": bool(max(inc) <= 25.0),
        "worst_median_us": float(max(inc)),
        "ge_10x_vs_lstsq_at_largest_N": bool(all(s["speedup_vs_lstsq"] >= 10 for s in big)),
        "never_slower_than_normal_refit": bool(all(
            min(s["speedup_vs_normal"], s["speedup_vs_refit_same_solver"]) >= 1 for s in summary.values())),
        "median_spread_over_N": {st: float(np.ptp([summary[f"{st}/N={w}"]["incremental_median_us"]
                                                   for w in windows])) for st in structures},
    }
    return {
        "rows": rows, "summary": summary, "targets": targets, "solver_choice": solver_choice(seed=seed),
        "settings": {"windows": [int(w) for w in windows], "structures": list(structures), "samples": samples,
                     "baseline_samples": baseline_samples, "ridge": ridge, "seed": seed,
                     "rounds": rounds},
        "platform": {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
                     "cpu": _cpu_model(), "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                     "OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE"),
                     "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS"),
                     "cpu_count": os.cpu_count(),
                     "loadavg_1min_start_end": [load_start, os.getloadavg()[0]]},
    }


def format_table(result: dict) -> str:
    lines = [f"{'structure':9} {'N':>5} {'method':17} {'median us':>10} {'p99 us':>9} {'best block':>10} "
             f"{'add-only us':>12}"]
    for r in result["rows"]:
        add = f"{r['add_median_us']:12.1f}" if r["method"] == "incremental" else " " * 12
        lines.append(f"{r['structure']:9} {r['window']:5d} {r['method']:17} {r['median_us']:10.1f} "
                     f"{r['p99_us']:9.1f} {r['best_block_median_us']:10.1f} {add}")
    lines.append("")
    for key, s in result["summary"].items():
        lines.append(f"{key:14} x{s['speedup_vs_lstsq']:6.1f} vs lstsq, "
                     f"x{s['speedup_vs_normal']:5.2f} vs normal eq "
                     f"(x{s['speedup_vs_refit_same_solver']:5.2f} vs same-solver refit), "
                     f"estimates agree to {s['max_rel_diff']:.1e}")
    sc = result["solver_choice"]
    lines.append(f"solve: rank-1 Cholesky update+downdate+potrs "
                 f"{sc['rank1_update_downdate_solve_us']:.1f} us vs "
                 f"dposv factor+solve {sc['dposv_factor_solve_us']:.1f} us (same answer to "
                 f"{sc['max_abs_diff']:.1e})")
    lines.append(f"targets: {json.dumps(result['targets'])}")
    lines.append(f"platform: {json.dumps(result['platform'])}")
    return "\n".join(lines)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--windows", type=int, nargs="+", default=[140, 200, 1000])
    parser.add_argument("--structures", nargs="+", default=["dense", "sparse"])
    parser.add_argument("--samples", type=int, default=2000)
    parser.add_argument("--baseline-samples", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--json", type=str, default=None, help="also write the result dict here")
    args = parser.parse_args(argv)
    result = estimator_benchmark(tuple(args.windows), tuple(args.structures), args.samples,
                                 args.baseline_samples, seed=args.seed, rounds=args.rounds)
    print(format_table(result))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(result, fh, indent=2)
    return result


if __name__ == "__main__":
    main()
