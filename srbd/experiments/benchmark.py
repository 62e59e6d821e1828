"""Benchmarks of DESIGN.md §6, side by side in one process: MPC, estimator, sim, perception, closed loop.

Every figure comes from the component benchmark functions (``ocp.benchmark.mpc_latency``,
``estimation.benchmark.estimator_benchmark``, ``sim.benchmark.sim_rate``,
``perception.benchmark.update_time``), so this module only schedules and aggregates them. The machine is
shared, so competing methods are interleaved in rounds (each round runs every method once, in a rotated
order, on the same seeded problems) and ratios are taken within a round, then the median over rounds; wall
*and* process-CPU times are reported (CPU time excludes waiting for a core). The closed loop is the composed
stack (``srbd.stack`` + ``srbd.closed_loop``) when it is importable and usable, and always also a standing
loop with every component running (``CassieSim`` + standing OSC + ``SrbdMpc`` at 30 Hz on the measured
state + ``ResidualEstimator`` add/estimate every tick + perception at 10 Hz), labelled as such.

    python -m srbd.experiments.benchmark [--out DIR] [--quick]

Writes ``OUT/benchmark.json`` (every figure, the targets, the machine and load averages),
``OUT/benchmark.md`` (the table, also printed) and ``OUT/benchmark.png`` (MPC latency vs horizon).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from srbd.experiments.common import experiment_main, machine_info

#: The MPC variants timed at every horizon: label -> mpc_latency keyword arguments.
MPC_METHODS: dict[str, dict[str, Any]] = {
    "clarabel_soc_dense": dict(solver="clarabel", cone="soc", residual_structure="dense"),
    "clarabel_soc_sparse": dict(solver="clarabel", cone="soc", residual_structure="sparse"),
    "clarabel_pyramid_dense": dict(solver="clarabel", cone="pyramid", residual_structure="dense"),
    "clarabel_pyramid_sparse": dict(solver="clarabel", cone="pyramid", residual_structure="sparse"),
    "osqp_1e-7_dense": dict(
        solver="osqp", cone="pyramid", residual_structure="dense", osqp_eps=1e-7, osqp_polishing=True
    ),
    "osqp_1e-7_sparse": dict(
        solver="osqp", cone="pyramid", residual_structure="sparse", osqp_eps=1e-7, osqp_polishing=True
    ),
    "osqp_1e-7_cold_dense": dict(
        solver="osqp",
        cone="pyramid",
        residual_structure="dense",
        osqp_eps=1e-7,
        osqp_polishing=True,
        osqp_warm_start=False,
    ),
    "osqp_1e-7_cold_sparse": dict(
        solver="osqp",
        cone="pyramid",
        residual_structure="sparse",
        osqp_eps=1e-7,
        osqp_polishing=True,
        osqp_warm_start=False,
    ),
    "osqp_default_dense": dict(
        solver="osqp", cone="pyramid", residual_structure="dense", osqp_eps=1e-3, osqp_polishing=False
    ),
}
#: Rebuilding instead of updating (timed at the target horizons only): label -> keyword arguments.
MPC_REBUILD: dict[str, dict[str, Any]] = {
    "clarabel_soc_dense_rebuild_solver": dict(
        solver="clarabel", cone="soc", residual_structure="dense", rebuild="solver"
    ),
    "clarabel_soc_dense_rebuild_all": dict(
        solver="clarabel", cone="soc", residual_structure="dense", rebuild="all"
    ),
    # a new OSQP workspace on every solve (setup, factorization, cold start), as a wrapper without a
    # persistent workspace does (Drake's stock OsqpSolver, per dairlib's FastOsqpSolver notes)
    "osqp_1e-7_dense_rebuild_solver": dict(
        solver="osqp", cone="pyramid", residual_structure="dense", osqp_eps=1e-7, osqp_polishing=True,
        rebuild="solver",
    ),
}
#: The updated (not rebuilt) method each rebuild variant is compared with (slowdown = rebuild / update).
MPC_REBUILD_BASE = {
    "clarabel_soc_dense_rebuild_solver": "clarabel_soc_dense",
    "clarabel_soc_dense_rebuild_all": "clarabel_soc_dense",
    "osqp_1e-7_dense_rebuild_solver": "osqp_1e-7_dense",
}
#: Same-QP comparisons (Clarabel vs OSQP at eps 1e-7 + polishing, both on the pyramid QP): key ->
#: (Clarabel method, OSQP method, how OSQP starts). OSQP warm: one workspace, each solve starts from the last
#: solution; cold: same workspace, iterates reset to zero on every solve (``warm_starting=False``); fresh
#: setup: a new workspace per solve (only where the rebuild rows run, the DESIGN target horizons).
SAME_QP_PAIRS = {
    "dense": ("clarabel_pyramid_dense", "osqp_1e-7_dense", "warm"),
    "sparse": ("clarabel_pyramid_sparse", "osqp_1e-7_sparse", "warm"),
    "dense_cold": ("clarabel_pyramid_dense", "osqp_1e-7_cold_dense", "cold"),
    "sparse_cold": ("clarabel_pyramid_sparse", "osqp_1e-7_cold_sparse", "cold"),
    "dense_fresh_setup": ("clarabel_pyramid_dense", "osqp_1e-7_dense_rebuild_solver", "fresh setup"),
}
#: DESIGN §6 MPC latency targets (ms, median, one core) by horizon (modes, knots).
MPC_TARGET_MS = {(2, 5): 2.0, (2, 10): 4.0}
#: "Same solution" threshold used here: max first-knot force difference Clarabel vs OSQP (N).
SAME_SOLUTION_N = 1.0
COMPONENTS = (
    "physics",
    "sim_readout",
    "osc",
    "mpc",
    "estimator",
    "perception_render",
    "perception_update",
    "other",
)


@dataclass(frozen=True)
class Config:
    """Sizes of every benchmark (SI units; times in s of sim time unless noted).

    MPC: horizons ``mpc_modes`` x ``mpc_knots``; ``mpc_repeats`` recorded steps per method and horizon,
    split over ``mpc_rounds`` interleaved rounds (round r replays the scenario of seed ``seed + r``);
    ``mpc_rebuild_repeats`` for the rebuild variants (at the DESIGN target horizons only). Each call first
    solves ``mpc_skip`` steps of its scenario untimed (the start from rest: the first stance is an easy
    stretch for OSQP, ~50 iterations against 150-1000 once walking; 0 times the scenario from its first
    step).
    Estimator: ``est_windows``, ``est_samples`` timed samples of the incremental estimator and
    ``est_baseline_samples`` of each refit, ``est_rounds`` interleaved blocks.
    Sim: ``sim_seconds`` per variant (bare, camera every ``camera_every`` s), ``sim_rounds`` rounds.
    Perception: image sizes ``perception_sizes`` (width, height pairs flattened), ``perception_repeats``.
    Closed loop: ``loop_seconds`` of sim time; ``loop_source`` "auto" (the stack if usable, else the
    standing loop), "stack" or "standing"; MPC at ``loop_mpc_hz``, perception at ``loop_perception_hz``,
    residual structure ``loop_structure`` for the estimator and the MPC; the stack walks at ``loop_speed``
    (m/s) and is reset after a fall, at most ``loop_max_episodes`` times.
    ``blas_threads``: threads of every OpenBLAS in the process during the run (1 = the DESIGN's "one core";
    None leaves them as they are; restored afterwards).
    """

    mpc_modes: tuple[int, ...] = (2, 3, 4)
    mpc_knots: tuple[int, ...] = (5, 10, 20)
    mpc_repeats: int = 60
    mpc_rounds: int = 3
    mpc_rebuild_repeats: int = 15
    mpc_skip: int = 25
    est_windows: tuple[int, ...] = (140, 200, 1000)
    est_samples: int = 2000
    est_baseline_samples: int = 300
    est_rounds: int = 5
    sim_seconds: float = 2.0
    sim_rounds: int = 2
    camera_every: float = 0.01
    perception_sizes: tuple[int, ...] = (64, 48, 128, 96)
    perception_repeats: int = 40
    loop_seconds: float = 4.0
    loop_source: str = "auto"
    loop_mpc_hz: float = 30.0
    loop_perception_hz: float = 10.0
    loop_structure: str = "dense"
    loop_speed: float = 0.5
    loop_max_episodes: int = 10
    blas_threads: int | None = 1

    @classmethod
    def quick(cls) -> Config:
        return cls(
            mpc_modes=(2,),
            mpc_knots=(5,),
            mpc_repeats=4,
            mpc_rounds=2,
            mpc_rebuild_repeats=2,
            est_windows=(140,),
            est_samples=100,
            est_baseline_samples=40,
            est_rounds=2,
            sim_seconds=0.1,
            sim_rounds=1,
            perception_repeats=3,
            loop_seconds=0.4,
        )

    def __post_init__(self):
        if self.blas_threads is not None and (
            int(self.blas_threads) != self.blas_threads or self.blas_threads < 1
        ):
            raise ValueError(
                f"blas_threads must be None (leave as is) or a positive integer, got {self.blas_threads!r}"
            )
        for name in ("mpc_modes", "mpc_knots", "est_windows"):
            values = getattr(self, name)
            if not values or any(int(v) != v or v < 1 for v in values):
                raise ValueError(f"{name} must be a non-empty tuple of positive integers, got {values!r}")
        for name in (
            "mpc_repeats",
            "mpc_rounds",
            "mpc_rebuild_repeats",
            "est_samples",
            "est_baseline_samples",
            "est_rounds",
            "sim_rounds",
            "perception_repeats",
            "loop_max_episodes",
        ):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        if int(self.mpc_skip) != self.mpc_skip or self.mpc_skip < 0:
            raise ValueError(f"mpc_skip must be a non-negative integer, got {self.mpc_skip!r}")
        if self.mpc_repeats < self.mpc_rounds:
            raise ValueError(f"mpc_repeats ({self.mpc_repeats}) must be >= mpc_rounds ({self.mpc_rounds})")
        if self.est_rounds > min(self.est_samples, self.est_baseline_samples):
            raise ValueError("est_rounds must be <= min(est_samples, est_baseline_samples)")
        for name in ("sim_seconds", "camera_every", "loop_seconds", "loop_mpc_hz", "loop_perception_hz"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        sizes = self.perception_sizes
        if not sizes or len(sizes) % 2 or any(int(v) != v or v < 2 for v in sizes):
            raise ValueError(
                f"perception_sizes must be (width, height) pairs of integers >= 2, got {sizes!r}"
            )
        if self.loop_source not in ("auto", "stack", "standing"):
            raise ValueError(
                f"loop_source must be one of ('auto', 'stack', 'standing'), got {self.loop_source!r}"
            )
        if self.loop_structure not in ("dense", "sparse"):
            raise ValueError(f"loop_structure must be 'dense' or 'sparse', got {self.loop_structure!r}")


_BLAS_SYMBOLS = (
    ("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
    ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
    ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
    ("openblas_get_num_threads", "openblas_set_num_threads"),
)


def blas_threads(n: int | dict[str, int] | None = None) -> dict[str, int]:
    """Threads of every OpenBLAS loaded in this process (numpy's and scipy's each bundle one), per library
    file name; with ``n`` (a count, or a count per library name as returned), set them first (what
    ``threadpoolctl`` does; it is not installed here). Linux only (reads ``/proc/self/maps``); returns {}
    where no OpenBLAS is found."""
    import ctypes

    paths = set()
    try:
        with open("/proc/self/maps") as fh:
            for line in fh:
                path = line.split()[-1]
                if "openblas" in path.lower() and ".so" in path:
                    paths.add(path)
    except OSError:
        return {}
    out = {}
    for path in sorted(paths):
        lib = ctypes.CDLL(path)
        for get, put in _BLAS_SYMBOLS:
            if hasattr(lib, get) and hasattr(lib, put):
                want = n.get(Path(path).name) if isinstance(n, dict) else n
                if want is not None:
                    getattr(lib, put)(ctypes.c_int(int(want)))
                out[Path(path).name] = int(getattr(lib, get)())
                break
    return out


def _load() -> list[float]:
    return [float(v) for v in os.getloadavg()]


def _rotated(items: list, k: int) -> list:
    k %= max(len(items), 1)
    return items[k:] + items[:k]


# ---------------------------------------------------------------------------------------------------------
# MPC
# ---------------------------------------------------------------------------------------------------------
def _pool_mpc(calls: list[dict]) -> dict[str, Any]:
    """Pool the per-round results of one (horizon, method): medians of the round medians, p90 over all
    samples of all rounds, worst round's p99."""
    first = calls[0]
    statuses: dict[str, int] = {}
    for c in calls:
        for k, v in c["statuses"].items():
            statuses[k] = statuses.get(k, 0) + int(v)
    med = lambda key: float(np.median([c[key] for c in calls]))  # noqa: E731
    finite = [c["force_err_max_N"] for c in calls if np.isfinite(c["force_err_max_N"])]
    return {
        "modes": first["modes"],
        "knots": first["knots"],
        "solver": first["solver"],
        "cone": first["cone"],
        "residual_structure": first["residual_structure"],
        "rebuild": first["rebuild"],
        "rounds": len(calls),
        "repeats": int(sum(c["repeats"] for c in calls)),
        "median_ms": med("median_ms"),
        "p90_ms": _pooled_percentile(calls, "times_ms", "p90_ms", 90),
        "p99_ms": float(max(c["p99_ms"] for c in calls)),
        "best_round_median_ms": float(min(c["median_ms"] for c in calls)),
        "median_cpu_ms": med("median_cpu_ms"),
        "p90_cpu_ms": _pooled_percentile(calls, "cpu_ms", "p90_cpu_ms", 90),
        "p99_cpu_ms": float(max(c["p99_cpu_ms"] for c in calls)),
        "refresh_ms": med("refresh_ms"),
        "solver_ms": med("solver_ms"),
        "iterations": med("iterations"),
        "max_iterations": int(max(c["max_iterations"] for c in calls)),
        "statuses": statuses,
        "force_err_N": med("force_err_N"),
        "force_err_max_N": float(max(finite)) if finite else float("nan"),
        "objective_rel_err": med("objective_rel_err"),
        "n": first["n"],
        "m": first["m"],
        "nnz_A": first["nnz_A"],
        "build_s": med("build_s"),
        "round_median_ms": [c["median_ms"] for c in calls],
        "round_median_cpu_ms": [c["median_cpu_ms"] for c in calls],
        "osqp_warm_start": bool(first.get("osqp_warm_start", True)),
        "times_ms": [t for c in calls for t in c.get("times_ms", [])],
    }


def _pooled_percentile(calls: list[dict], samples: str, fallback: str, q: float) -> float:
    """Percentile ``q`` over every round's samples pooled (key ``samples``); where a round has no samples,
    the worst round's ``fallback`` figure."""
    if all(samples in c for c in calls):
        return float(np.percentile(np.concatenate([c[samples] for c in calls]), q))
    return float(max(c.get(fallback, c["p99_ms"]) for c in calls))


def bench_mpc(config: Config, seed: int, progress: bool) -> dict[str, Any]:
    """MPC step latency for every horizon and method, interleaved in rounds (see the module docstring)."""
    from ocp.benchmark import mpc_latency

    horizons = [(int(m), int(k)) for m in config.mpc_modes for k in config.mpc_knots]
    jobs = [(h, name, kw, config.mpc_repeats) for h in horizons for name, kw in MPC_METHODS.items()]
    jobs += [
        (h, name, kw, config.mpc_rebuild_repeats)
        for h in horizons
        if h in MPC_TARGET_MS
        for name, kw in MPC_REBUILD.items()
    ]
    if not any(h in MPC_TARGET_MS for h in horizons):  # the rebuild comparison at the smallest horizon
        jobs += [(horizons[0], name, kw, config.mpc_rebuild_repeats) for name, kw in MPC_REBUILD.items()]
    rounds = min(config.mpc_rounds, config.mpc_rebuild_repeats, config.mpc_repeats)
    calls: dict[tuple, list[dict]] = {}
    load0 = _load()
    bar = tqdm(total=rounds * len(jobs), disable=not progress, desc="mpc", mininterval=1.0)
    for rnd in range(rounds):
        for h in horizons:
            # every method of this horizon back to back, in an order rotated per round
            mine = _rotated([j for j in jobs if j[0] == h], rnd)
            for _, name, kw, repeats in mine:
                per_round = repeats // rounds + (1 if rnd < repeats % rounds else 0)
                r = mpc_latency(h[0], h[1], repeats=per_round, seed=seed + rnd, skip=config.mpc_skip, **kw)
                calls.setdefault((h, name), []).append(r)
                bar.update(1)
    bar.close()
    rows = {f"{m}x{k}/{name}": _pool_mpc(c) for ((m, k), name), c in calls.items()}

    same_qp = {}
    for m, k in horizons:
        for structure, (cla, osq, start) in SAME_QP_PAIRS.items():
            if ((m, k), osq) not in calls:  # the fresh-setup rows run at the target horizons only
                continue
            a, b = calls[((m, k), cla)], calls[((m, k), osq)]
            ratios = [rb["median_ms"] / ra["median_ms"] for ra, rb in zip(a, b)]
            ratios_cpu = [rb["median_cpu_ms"] / ra["median_cpu_ms"] for ra, rb in zip(a, b)]
            bound = rows[f"{m}x{k}/{cla}"]["force_err_max_N"] + rows[f"{m}x{k}/{osq}"]["force_err_max_N"]
            same_qp[f"{m}x{k}/{structure}"] = {
                "clarabel": cla,
                "osqp": osq,
                "osqp_start": start,
                "speedup_wall": float(np.median(ratios)),
                "speedup_cpu": float(np.median(ratios_cpu)),
                "round_speedups_wall": ratios,
                "force_diff_bound_N": float(bound),
                "osqp_statuses": rows[f"{m}x{k}/{osq}"]["statuses"],
            }
    rebuild = {}
    for m, k in horizons:
        for name in MPC_REBUILD:
            if ((m, k), name) not in calls:
                continue
            base = calls[((m, k), MPC_REBUILD_BASE[name])]
            other = calls[((m, k), name)]
            rebuild[f"{m}x{k}/{name}"] = {
                "base": MPC_REBUILD_BASE[name],
                "slowdown_wall": float(
                    np.median([o["median_ms"] / b["median_ms"] for b, o in zip(base, other)])
                ),
                "slowdown_cpu": float(
                    np.median([o["median_cpu_ms"] / b["median_cpu_ms"] for b, o in zip(base, other)])
                ),
            }
    return {
        "rows": rows,
        "same_qp": same_qp,
        "rebuild": rebuild,
        "horizons": [list(h) for h in horizons],
        "rounds": rounds,
        "skip": config.mpc_skip,
        "methods": {**MPC_METHODS, **MPC_REBUILD},
        "loadavg_start_end": [load0, _load()],
    }


# ---------------------------------------------------------------------------------------------------------
# Estimator, sim, perception
# ---------------------------------------------------------------------------------------------------------
def bench_estimator(config: Config, seed: int) -> dict[str, Any]:
    """``estimation.benchmark.estimator_benchmark`` (already interleaved) at the configured windows."""
    from estimation.benchmark import estimator_benchmark

    load0 = _load()
    res = estimator_benchmark(
        windows=tuple(int(w) for w in config.est_windows),
        structures=("dense", "sparse"),
        samples=config.est_samples,
        baseline_samples=config.est_baseline_samples,
        seed=seed,
        rounds=config.est_rounds,
    )
    res["loadavg_start_end"] = [load0, _load()]
    return res


def bench_sim(config: Config) -> dict[str, Any]:
    """``sim.benchmark.sim_rate`` bare and with the camera every ``camera_every`` s, alternated in rounds."""
    from sim.benchmark import sim_rate

    load0 = _load()
    variants = {"bare": None, "camera": config.camera_every}
    parts: dict[str, list[dict]] = {k: [] for k in variants}
    for rnd in range(config.sim_rounds):
        for name in _rotated(list(variants), rnd):
            parts[name].append(sim_rate(config.sim_seconds / config.sim_rounds, camera_every=variants[name]))
    out = {}
    for name, rs in parts.items():
        steps, wall = sum(r["steps"] for r in rs), sum(r["wall_s"] for r in rs)
        frames = sum(r["frames"] for r in rs)
        out[name] = {
            "steps": steps,
            "frames": frames,
            "wall_s": wall,
            "steps_per_s": steps / wall,
            "real_time_factor": sum(r["steps"] * r["real_time_factor"] / r["steps_per_s"] for r in rs) / wall,
            "step_ms": sum(r["step_ms"] * r["steps"] for r in rs) / steps,
            "physics_ms": sum(r["physics_ms"] * r["steps"] for r in rs) / steps,
            "render_ms": (sum(r["render_ms"] * r["frames"] for r in rs) / frames) if frames else float("nan"),
            "resets": sum(r["resets"] for r in rs),
            "camera_every_s": variants[name],
        }
    out["loadavg_start_end"] = [load0, _load()]
    return out


def bench_perception(config: Config) -> dict[str, Any]:
    """Planner ``update`` (``perception.benchmark.update_time``) per image size, and the rendering cost of the
    same image in the sim (``CassieSim.depth_image``); with rendering = render + update on the rendered
    frame."""
    from perception.benchmark import update_time
    from perception.camera import PinholeCamera
    from perception.planner import FootholdPlanner
    from sim.cassie_sim import CassieSim, SimConfig

    load0 = _load()
    sizes = [
        (int(config.perception_sizes[i]), int(config.perception_sizes[i + 1]))
        for i in range(0, len(config.perception_sizes), 2)
    ]
    out = {}
    for w, h in sizes:
        upd = update_time(w, h, repeats=config.perception_repeats)
        camera = PinholeCamera.from_fov(w, h, 60.0, near=0.05, far=5.0)
        render, e2e = [], []
        with CassieSim(config=SimConfig(camera=camera)) as sim:
            sim.reset()
            planner = FootholdPlanner()
            frame = sim.depth_image()  # warm-up
            planner.update(frame.depth, frame.camera, frame.extrinsics, frame.world_from_pelvis)
            for _ in range(config.perception_repeats):
                t0 = time.perf_counter()
                frame = sim.depth_image()
                t1 = time.perf_counter()
                planner.update(frame.depth, frame.camera, frame.extrinsics, frame.world_from_pelvis)
                t2 = time.perf_counter()
                render.append(t1 - t0)
                e2e.append(t2 - t0)
        out[f"{w}x{h}"] = {
            "width": w,
            "height": h,
            "update_median_ms": upd["median_ms"],
            "update_min_ms": upd["min_ms"],
            "update_max_ms": upd["max_ms"],
            "render_median_ms": float(np.median(render) * 1e3),
            "render_max_ms": float(np.max(render) * 1e3),
            "render_update_median_ms": float(np.median(e2e) * 1e3),
            "render_update_max_ms": float(np.max(e2e) * 1e3),
            "repeats": config.perception_repeats,
        }
    out["loadavg_start_end"] = [load0, _load()]
    return out


# ---------------------------------------------------------------------------------------------------------
# Closed loop
# ---------------------------------------------------------------------------------------------------------
def _timing_summary(
    sim_time: float, wall: float, cpu: float, parts: dict[str, float], per_call: dict[str, list[float]]
) -> dict[str, Any]:
    accounted = sum(v for k, v in parts.items() if k != "other")
    parts = dict(parts)
    parts["other"] = max(wall - accounted, 0.0)
    total = sum(parts.values())
    return {
        "sim_time_s": sim_time,
        "wall_s": wall,
        "cpu_s": cpu,
        "real_time_factor": sim_time / wall,
        "real_time_factor_cpu": sim_time / cpu if cpu > 0 else float("nan"),
        "component_s": parts,
        "share": {k: v / total for k, v in parts.items()},
        "per_call_ms": {
            k: {
                "calls": len(v),
                "mean_ms": float(np.mean(v) * 1e3),
                "median_ms": float(np.median(v) * 1e3),
                "p99_ms": float(np.percentile(v, 99) * 1e3),
            }
            for k, v in per_call.items()
            if v
        },
    }


def standing_loop(config: Config, seed: int, progress: bool) -> dict[str, Any]:
    """Standing loop with all components running: PyBullet Cassie at 2 kHz, the standing OSC every tick,
    ``SrbdMpc`` (Clarabel) at ``loop_mpc_hz`` on the measured SRBD state with the estimator's residuals,
    ``ResidualEstimator`` add + estimate every tick, depth render + ``FootholdPlanner.update`` at
    ``loop_perception_hz``. The MPC plan and footholds are computed but not applied (the robot stands)."""
    from estimation import ResidualEstimator
    from ocp.config import MpcConfig
    from ocp.mpc import SrbdMpc
    from ocp.osc import LowLevelController, OscConfig, RobotSpec
    from ocp.osc_stance import StandingConfig, StandingController
    from perception.planner import FootholdPlanner
    from sim.cassie_sim import CassieSim
    from srbd.model import SrbdModel
    from srbd.params import SrbdParams

    # deterministic; the seed is recorded
    sim = CassieSim(dt=0.0005)
    try:
        sim.reset()
        ctrl = LowLevelController(RobotSpec.from_cassie(sim.cassie), OscConfig(cone="pyramid"))
        q, v = sim.state()
        ctrl.set_nominal(q)
        stand = StandingController(ctrl, StandingConfig(base_height=0.95))
        model = SrbdModel(SrbdParams.from_cassie(sim.cassie))
        mpc_config = MpcConfig(residual_structure=config.loop_structure)
        mpc = SrbdMpc(model, mpc_config, solver="clarabel")
        estimator = ResidualEstimator(config.loop_structure, window=140, ridge=0.2)
        planner = FootholdPlanner()
        A, B, b = model.linearize("left")
        dt = sim.dt
        n = int(round(config.loop_seconds / dt))
        mpc_every = max(int(np.floor(1.0 / (config.loop_mpc_hz * dt))), 1)
        cam_every = max(int(np.floor(1.0 / (config.loop_perception_hz * dt))), 1)
        parts = {k: 0.0 for k in COMPONENTS if k != "other"}
        per_call = {"osc": [], "mpc": [], "estimator": [], "perception_render": [], "perception_update": []}
        statuses: dict[str, int] = {}
        clock = time.perf_counter
        residuals = None
        x_prev = u_prev = r_prev = None
        c_start, t_start = time.process_time(), clock()
        phys0 = sim.physics_wall_time
        for tick in tqdm(range(n), disable=not progress, desc="closed loop", mininterval=1.0):
            t0 = clock()
            q, v = sim.state()
            x = sim.srbd_state()
            contacts = sim.contact_forces()
            foot = sim.stance_foot_position("left")
            xdot = sim.srbd_state_derivative() if x_prev is not None else None
            t1 = clock()
            parts["sim_readout"] += t1 - t0
            if x_prev is not None:  # the sample of the last tick: (x, r, u) before it, xdot over it
                estimator.add(x_prev, r_prev, u_prev, xdot, A, B, b)
                residuals = estimator.estimate()
            t2 = clock()
            parts["estimator"] += t2 - t1
            per_call["estimator"].append(t2 - t1)
            if tick % mpc_every == 0:
                phase = sim.time % mpc_config.mode_duration
                sol = mpc.solve(x, phase=phase, stance="left", stance_foot=foot, residuals=residuals)
                statuses[sol.status] = statuses.get(sol.status, 0) + 1
                t3 = clock()
                parts["mpc"] += t3 - t2
                per_call["mpc"].append(t3 - t2)
                t2 = t3
            if tick % cam_every == 0:
                frame = sim.depth_image()
                t3 = clock()
                planner.update(
                    frame.depth,
                    frame.camera,
                    frame.extrinsics,
                    frame.world_from_pelvis,
                    stance_foot_height=float(foot[2]),
                )
                t4 = clock()
                parts["perception_render"] += t3 - t2
                parts["perception_update"] += t4 - t3
                per_call["perception_render"].append(t3 - t2)
                per_call["perception_update"].append(t4 - t3)
                t2 = t4
            tau = stand.update(sim.time, q, v)
            t3 = clock()
            parts["osc"] += t3 - t2
            per_call["osc"].append(t3 - t2)
            x_prev, r_prev = x, foot
            u_prev = np.concatenate([contacts["left"].force, [0.0, 0.0]])
            sim.step(tau)
            parts["sim_readout"] += clock() - t3  # step() minus physics is moved below
            if sim.fallen:
                break
        wall, cpu = clock() - t_start, time.process_time() - c_start
        physics = sim.physics_wall_time - phys0
        parts["physics"] = physics
        parts["sim_readout"] -= physics
        out = _timing_summary(float(sim.time), wall, cpu, parts, per_call)
        out.update(
            {
                "source": "standing",
                "label": "standing loop with all components running "
                "(MPC plan and footholds computed, not applied)",
                "fell": bool(sim.fallen),
                "mpc_rate_hz": 1.0 / (mpc_every * dt),
                "perception_rate_hz": 1.0 / (cam_every * dt),
                "estimator_rate_hz": 1.0 / dt,
                "osc_rate_hz": 1.0 / dt,
                "mpc_statuses": statuses,
                "mpc_config": mpc_config.to_dict(),
                "structure": config.loop_structure,
                "camera": [sim.config.camera.width, sim.config.camera.height],
            }
        )
        return out
    finally:
        sim.close()


def stack_loop(config: Config, seed: int, progress: bool) -> dict[str, Any]:
    """The composed stack (``srbd.stack.ControllerStack`` walking at ``loop_speed`` with residuals and
    perception on, MPC at ``loop_mpc_hz``) through its run loop ``srbd.closed_loop.run_closed_loop``, which
    times every component. A fall ends an episode; the sim is reset and the next episode starts, until
    ``loop_seconds`` of sim time are pooled (at most ``loop_max_episodes``)."""
    from srbd.closed_loop import make_sim, run_closed_loop
    from srbd.stack import ControllerStack, StackConfig

    # deterministic; the seed is recorded
    cfg = StackConfig(
        speed=config.loop_speed,
        mpc_rate=config.loop_mpc_hz,
        residuals=True,
        residual_structure=config.loop_structure,
        perception=True,
        perception_rate=config.loop_perception_hz,
    )
    stack = ControllerStack(cfg)
    sim = make_sim(cfg)
    timings: dict[str, float] = {}
    calls: dict[str, int] = {}
    episodes, sim_time, wall, physics, single, mpc_times, falls = [], 0.0, 0.0, 0.0, 0, [], 0
    ticks = 0
    c_start = time.process_time()
    try:
        while sim_time < config.loop_seconds - 1e-9 and len(episodes) < config.loop_max_episodes:
            if episodes:
                sim.reset()
            phys0 = sim.physics_wall_time
            res = run_closed_loop(
                stack,
                sim,
                config.loop_seconds - sim_time,
                progress=progress,
                desc=f"stack episode {len(episodes) + 1}",
            )
            physics += sim.physics_wall_time - phys0
            sim_time += res.duration_s
            wall += res.wall_time_s
            for k, v in res.timings.items():
                timings[k] = timings.get(k, 0.0) + v
            for k, v in stack.timers.calls.items():
                calls[k] = calls.get(k, 0) + int(v)
            mode = res.log["mode"]
            ticks += len(mode)
            single += int(np.count_nonzero(mode))
            solved = res.log["mpc_solved"] > 0
            mpc_times.extend(res.log["mpc_solve_time"][solved].tolist())
            falls += int(res.fell)
            episodes.append(
                {
                    "duration_s": res.duration_s,
                    "fell": res.fell,
                    "fall_reason": res.fall_reason,
                    "steps": res.steps,
                    "mpc_solves": res.mpc_solves,
                    "mpc_failures": res.mpc_failures,
                    "real_time_factor": res.real_time_factor,
                }
            )
    finally:
        sim.close()
    cpu = time.process_time() - c_start
    parts = {"physics": physics, "sim_readout": max(timings.pop("sim", 0.0) - physics, 0.0)}
    other = timings.pop("other", 0.0)
    parts.update(timings)
    for k in ("gait", "osc", "mpc", "estimator", "perception", "logging"):
        parts.setdefault(k, 0.0)  # a component that never ran (e.g. MPC during start-up standing)
    parts["other"] = other
    total = sum(parts.values())
    per_call = {
        k: {"calls": calls[k], "mean_ms": 1e3 * timings[k] / calls[k]} for k in timings if calls.get(k)
    }
    if mpc_times:
        per_call["mpc"].update(
            {
                "median_ms": float(np.median(mpc_times) * 1e3),
                "p99_ms": float(np.percentile(mpc_times, 99) * 1e3),
            }
        )
    return {
        "source": "stack",
        "label": f"full stack (srbd.stack + srbd.closed_loop): walking command {config.loop_speed} m/s, "
        f"residuals ({config.loop_structure}) and perception on",
        "sim_time_s": sim_time,
        "wall_s": wall,
        "cpu_s": cpu,
        "real_time_factor": sim_time / wall,
        "real_time_factor_cpu": sim_time / cpu,
        "component_s": parts,
        "share": {k: v / total for k, v in parts.items()},
        "per_call_ms": per_call,
        "episodes": episodes,
        "falls": falls,
        "fell": falls > 0,
        "single_stance_fraction": single / max(ticks, 1),
        "mpc_rate_hz": 1.0 / (cfg.mpc_period_ticks * cfg.dt),
        "perception_rate_hz": cfg.perception_rate,
        "note_rates": "the stack runs MPC, perception and the estimator in single stance only (start-up is "
        "double-support standing), so their shares scale with single_stance_fraction",
        "stack_config": cfg.to_dict(),
    }


def bench_closed_loop(config: Config, seed: int, progress: bool) -> dict[str, Any]:
    """``{"primary": stack loop (or the standing loop if the stack is not usable), "standing": ...}``."""
    load0 = _load()
    out: dict[str, Any] = {}
    if config.loop_source in ("auto", "stack"):
        try:
            out["primary"] = stack_loop(config, seed, progress)
        except Exception as exc:  # noqa: BLE001 - the stack is optional here; the fallback is labelled
            if config.loop_source == "stack":
                raise
            out["stack_error"] = f"{type(exc).__name__}: {exc}"
    standing = standing_loop(config, seed, progress)
    if "primary" not in out:
        standing = {
            **standing,
            "note": "stack loop not usable ("
            + out.get("stack_error", "not requested")
            + "); this is the standing loop with all components running",
        }
        out["primary"] = standing
    out["standing"] = standing
    out["loadavg_start_end"] = [load0, _load()]
    return out


# ---------------------------------------------------------------------------------------------------------
# Targets, table, plot
# ---------------------------------------------------------------------------------------------------------
def _row(section: str, figure: str, value: float | None, unit: str, target: str, met: bool | None) -> dict:
    value = None if value is None or not np.isfinite(value) else float(value)
    return {
        "section": section,
        "figure": figure,
        "value": value,
        "unit": unit,
        "target": target,
        "met": None if met is None or value is None else bool(met),
    }


def targets(mpc: dict, est: dict, sim: dict, perc: dict, loop: dict) -> list[dict]:
    """One row per figure with its DESIGN §6 target (``target`` "—" and ``met`` None where there is none)."""
    rows = []
    for (m, k), limit in MPC_TARGET_MS.items():
        for name in (
            "clarabel_soc_dense",
            "clarabel_soc_sparse",
            "clarabel_pyramid_dense",
            "clarabel_pyramid_sparse",
        ):
            r = mpc["rows"].get(f"{m}x{k}/{name}")
            if r is None:
                continue
            rows.append(
                _row(
                    "mpc",
                    f"{m}x{k} {name} wall median",
                    r["median_ms"],
                    "ms",
                    f"<= {limit:g}",
                    r["median_ms"] <= limit,
                )
            )
            rows.append(
                _row(
                    "mpc",
                    f"{m}x{k} {name} CPU median",
                    r["median_cpu_ms"],
                    "ms",
                    f"<= {limit:g}",
                    r["median_cpu_ms"] <= limit,
                )
            )
            rows.append(_row("mpc", f"{m}x{k} {name} wall p99", r["p99_ms"], "ms", "—", None))
        for key in SAME_QP_PAIRS:
            s = mpc["same_qp"].get(f"{m}x{k}/{key}")
            if s is None:
                continue
            structure = "sparse" if "sparse" in s["clarabel"] else "dense"
            start = s["osqp_start"]
            rows.append(
                _row(
                    "mpc",
                    f"{m}x{k} {structure} speed-up vs OSQP 1e-7 {start} (same pyramid QP, wall)",
                    s["speedup_wall"],
                    "x",
                    ">= 2",
                    s["speedup_wall"] >= 2,
                )
            )
            rows.append(
                _row(
                    "mpc",
                    f"{m}x{k} {structure} speed-up vs OSQP 1e-7 {start} (CPU)",
                    s["speedup_cpu"],
                    "x",
                    ">= 2",
                    s["speedup_cpu"] >= 2,
                )
            )
            rows.append(
                _row(
                    "mpc",
                    f"{m}x{k} {structure} |f0 Clarabel - f0 OSQP 1e-7 {start}| bound (max)",
                    s["force_diff_bound_N"],
                    "N",
                    f"<= {SAME_SOLUTION_N:g} (same solution)",
                    s["force_diff_bound_N"] <= SAME_SOLUTION_N,
                )
            )
        r = mpc["rows"].get(f"{m}x{k}/osqp_default_dense")
        if r is not None:
            rows.append(
                _row(
                    "mpc",
                    f"{m}x{k} OSQP default tol: first-knot force error (max)",
                    r["force_err_max_N"],
                    "N",
                    "— (reference: not usable if >> 1 N)",
                    None,
                )
            )
        for name in MPC_REBUILD:
            s = mpc["rebuild"].get(f"{m}x{k}/{name}")
            if s is not None:
                rows.append(
                    _row("mpc", f"{m}x{k} {name} / update (wall)", s["slowdown_wall"], "x", "—", None)
                )
    t = est["targets"]
    rows.append(
        _row(
            "estimator",
            "add+estimate worst median over N, structures",
            t["worst_median_us"],
            "us",
            "<= 25",
            t["median_le_25us"],
        )
    )
    for key, s in est["summary"].items():
        n = int(key.split("N=")[1])
        big = n == max(est["settings"]["windows"])
        rows.append(
            _row(
                "estimator",
                f"{key} add+estimate median",
                s["incremental_median_us"],
                "us",
                "<= 25",
                s["incremental_median_us"] <= 25,
            )
        )
        rows.append(
            _row(
                "estimator",
                f"{key} speed-up vs lstsq refit",
                s["speedup_vs_lstsq"],
                "x",
                ">= 10 at N=1000" if big else "—",
                (s["speedup_vs_lstsq"] >= 10) if big and n >= 1000 else None,
            )
        )
        worst = min(s["speedup_vs_normal"], s["speedup_vs_refit_same_solver"])
        rows.append(
            _row(
                "estimator",
                f"{key} speed-up vs batch normal-eq refit (worst of 2)",
                worst,
                "x",
                ">= 1",
                worst >= 1,
            )
        )
        rows.append(
            _row(
                "estimator",
                f"{key} rel. diff to batch ridge",
                s["max_rel_diff"],
                "",
                "<= 1e-9",
                s["max_rel_diff"] <= 1e-9,
            )
        )
    rows.append(_row("sim", "bare real-time factor", sim["bare"]["real_time_factor"], "x", "—", None))
    rows.append(_row("sim", "bare steps/s", sim["bare"]["steps_per_s"], "1/s", "—", None))
    rows.append(
        _row(
            "sim",
            f"camera every {sim['camera']['camera_every_s'] * 1e3:g} ms real-time factor",
            sim["camera"]["real_time_factor"],
            "x",
            "—",
            None,
        )
    )
    rows.append(_row("sim", "render per frame (64x48)", sim["camera"]["render_ms"], "ms", "—", None))
    for key, p in perc.items():
        if key == "loadavg_start_end":
            continue
        is64 = key == "64x48"
        rows.append(
            _row(
                "perception",
                f"{key} update (depth -> foothold map)",
                p["update_median_ms"],
                "ms",
                "<= 10 at 64x48" if is64 else "—",
                (p["update_median_ms"] <= 10) if is64 else None,
            )
        )
        rows.append(_row("perception", f"{key} render (sim)", p["render_median_ms"], "ms", "—", None))
        rows.append(
            _row(
                "perception",
                f"{key} render + update",
                p["render_update_median_ms"],
                "ms",
                "— (10 ms is for update)",
                None,
            )
        )
    for which, lp in (("primary", loop["primary"]), ("standing", loop["standing"])):
        if which == "standing" and lp is loop["primary"]:
            continue
        rows += _loop_rows(lp)
    return rows


def _loop_rows(loop: dict) -> list[dict]:
    label = "full stack" if loop["source"] == "stack" else "standing loop, all components"
    rows = [
        _row(
            "closed loop",
            f"{label}: real-time factor (wall)",
            loop["real_time_factor"],
            "x",
            ">= 1",
            loop["real_time_factor"] >= 1,
        ),
        _row(
            "closed loop",
            f"{label}: real-time factor (CPU)",
            loop["real_time_factor_cpu"],
            "x",
            ">= 1",
            loop["real_time_factor_cpu"] >= 1,
        ),
    ]
    for k, v in loop["share"].items():
        rows.append(_row("closed loop", f"{label}: share of wall time, {k}", 100 * v, "%", "—", None))
    return rows


def _fmt(v: float | None) -> str:
    if v is None:
        return "n/a"
    a = abs(v)
    if a != 0 and (a < 1e-3 or a >= 1e5):
        return f"{v:.2e}"
    return f"{v:.3g}" if a < 100 else f"{v:.0f}"


def markdown(metrics: dict) -> str:
    """The readable report: the target table, the MPC table, the closed-loop breakdown, the machine."""
    mach = metrics["machine"]
    lines = [
        "# Benchmark",
        "",
        f"{mach['cpu']}, {mach['cores']} cores, {mach['date']}; load average (1/5/15 min) at start "
        f"{metrics['loadavg_start']}, end {metrics['loadavg_end']}; versions {mach['versions']}",
        "",
        "## Figures vs DESIGN §6 targets",
        "",
        "| section | figure | value | unit | target | met |",
        "|---|---|---:|---|---|---|",
    ]
    for r in metrics["targets"]:
        met = "—" if r["met"] is None else ("yes" if r["met"] else "**no**")
        lines.append(
            f"| {r['section']} | {r['figure']} | {_fmt(r['value'])} | {r['unit']} | {r['target']} | {met} |"
        )
    lines += [
        "",
        f"## MPC step latency (refresh + solve), {metrics['mpc']['rounds']} interleaved rounds",
        "",
        f"each call replays a recorded walk (0.5 m/s) after {metrics['mpc'].get('skip', 0)} untimed steps "
        "from rest;",
        "median = median of round medians; p90 = over all samples; p99 = worst round's p99; force err = "
        "first-knot |f - f_ref| vs "
        "Clarabel tol 1e-9 on the same QP (median / max)",
        "",
        "| horizon | method | n | m | nnz(A) | wall med ms | wall p90 ms | wall p99 ms | CPU med ms "
        "| CPU p99 ms | refresh ms "
        "| iters | force err N (med/max) | statuses |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|",
    ]
    for key, r in metrics["mpc"]["rows"].items():
        h, name = key.split("/", 1)
        lines.append(
            f"| {h} | {name} | {r['n']} | {r['m']} | {r['nnz_A']} | {_fmt(r['median_ms'])} | "
            f"{_fmt(r.get('p90_ms'))} | {_fmt(r['p99_ms'])} | {_fmt(r['median_cpu_ms'])} | "
            f"{_fmt(r['p99_cpu_ms'])} | "
            f"{_fmt(r['refresh_ms'])} | {r['iterations']:.0f} | {_fmt(r['force_err_N'])} / "
            f"{_fmt(r['force_err_max_N'])} | {r['statuses']} |"
        )
    lines += _same_qp_md(metrics["mpc"])
    loops = metrics["closed_loop"]
    lines += _loop_md(loops["primary"])
    if (
        loops["standing"] is not loops["primary"]
        and loops["standing"]["source"] != loops["primary"]["source"]
    ):
        lines += _loop_md(loops["standing"])
    return "\n".join(lines) + "\n"


def _same_qp_md(mpc: dict) -> list[str]:
    """Clarabel vs OSQP (eps 1e-7, polishing) on the same pyramid QP at every horizon: OSQP warm-started,
    cold-started, and (target horizons) set up afresh on every solve."""
    lines = [
        "",
        "## Clarabel vs OSQP eps 1e-7 + polishing, same pyramid QP",
        "",
        "OSQP warm: one workspace, each solve starts from the previous solution; cold: same workspace, "
        "iterates reset to zero before every solve (`warm_starting=False`); fresh setup: a new workspace "
        "per solve (setup + factorization + cold start, as a wrapper without a persistent workspace does; "
        "target horizons only). speed-up = OSQP median / Clarabel median within each interleaved round, "
        "median over rounds (wall); force err = max first-knot |f - f_ref| vs Clarabel tol 1e-9.",
        "",
        "| horizon | residuals | OSQP start | Clarabel med / p90 ms | iters | force err N (max) "
        "| OSQP med / p90 ms | iters | force err N (max) | statuses | speed-up wall | speed-up CPU |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---|---:|---:|",
    ]
    for key, s in mpc["same_qp"].items():
        h = key.split("/", 1)[0]
        a, b = mpc["rows"][f"{h}/{s['clarabel']}"], mpc["rows"][f"{h}/{s['osqp']}"]
        structure = "sparse" if "sparse" in s["clarabel"] else "dense"
        lines.append(
            f"| {h} | {structure} | {s['osqp_start']} | {_fmt(a['median_ms'])} / {_fmt(a.get('p90_ms'))} | "
            f"{a['iterations']:.0f} | {_fmt(a['force_err_max_N'])} | {_fmt(b['median_ms'])} / "
            f"{_fmt(b.get('p90_ms'))} | {b['iterations']:.0f} | {_fmt(b['force_err_max_N'])} | "
            f"{b['statuses']} | {_fmt(s['speedup_wall'])} | {_fmt(s['speedup_cpu'])} |"
        )
    return lines


def _loop_md(loop: dict) -> list[str]:
    extra = ""
    if loop["source"] == "stack":
        extra = (
            f"; episodes {len(loop['episodes'])}, falls {loop['falls']}, single stance "
            f"{100 * loop['single_stance_fraction']:.0f} % of ticks ({loop['note_rates']})"
        )
    lines = [
        "",
        f"## Closed loop: {loop['label']}",
        "",
        f"{loop['sim_time_s']:.2f} s of sim time in {loop['wall_s']:.2f} s wall, {loop['cpu_s']:.2f} s CPU "
        f"(real-time factor {loop['real_time_factor']:.2f} wall, {loop['real_time_factor_cpu']:.2f} CPU); "
        f"fell: {loop.get('fell')}; MPC {loop['mpc_rate_hz']:.1f} Hz, perception "
        f"{loop['perception_rate_hz']:.1f} Hz" + extra + (f"; {loop['note']}" if loop.get("note") else ""),
        "",
        "| component | wall s | share % | per call mean ms | per call median ms | p99 ms | calls |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for k, v in loop["component_s"].items():
        pc = loop["per_call_ms"].get(k, {})
        lines.append(
            f"| {k} | {v:.3f} | {100 * loop['share'][k]:.1f} | {_fmt(pc.get('mean_ms'))} | "
            f"{_fmt(pc.get('median_ms'))} | {_fmt(pc.get('p99_ms'))} | {pc.get('calls', '')} |"
        )
    return lines


def plot(mpc: dict, path: Path) -> None:
    """Per method vs horizon: wall median (p99 dashed), CPU median, first-knot force error (log scales)."""
    import matplotlib.pyplot as plt

    horizons = sorted((tuple(h) for h in mpc["horizons"]), key=lambda h: (h[0] * h[1], h[0]))
    labels = [f"{m}x{k}\nT={m * k}" for m, k in horizons]
    x = np.arange(len(horizons))
    fig, ax = plt.subplots(1, 3, figsize=(18, 5.5))
    for name in MPC_METHODS:
        rows = [mpc["rows"].get(f"{m}x{k}/{name}") for m, k in horizons]
        if any(r is None for r in rows):
            continue
        ls = "-" if name.startswith("clarabel") else ":"
        (line,) = ax[0].plot(x, [r["median_ms"] for r in rows], marker="o", ls=ls, label=name)
        color = line.get_color()
        ax[0].plot(x, [r["p99_ms"] for r in rows], ls="--", color=color, alpha=0.4, lw=1)
        ax[1].plot(x, [r["median_cpu_ms"] for r in rows], marker="o", ls=ls, color=color, label=name)
        err = [
            r["force_err_N"] if np.isfinite(r["force_err_N"]) and r["force_err_N"] > 0 else np.nan
            for r in rows
        ]
        ax[2].plot(x, err, marker="o", ls=ls, color=color, label=name)
    for (m, k), limit in MPC_TARGET_MS.items():
        if (m, k) in horizons:
            for a in ax[:2]:
                a.plot([horizons.index((m, k))], [limit], "k_", ms=20, mew=2)
    for a in ax:
        a.set_xticks(x, labels)
        a.set_yscale("log")
        a.grid(True, which="both", alpha=0.3)
        a.set_xlabel("horizon: stance modes x knots per mode (T knots), by size")
    ax[0].set(ylabel="ms", title="MPC step (refresh + solve), wall: median, p99 dashed")
    ax[1].set(ylabel="ms", title="same, process CPU time: median (black bar = DESIGN target)")
    ax[2].set(ylabel="N", title="first-knot force error vs Clarabel 1e-9, same QP (median)")
    ax[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(config: Config, out: Path, seed: int, progress: bool = True) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    load_start = _load()
    # load every library now (scipy, pinocchio/OpenCV each bring their own OpenBLAS), so that the thread
    # setting reaches all of them and the restore below covers the same set
    import scipy.linalg  # noqa: F401

    import estimation.benchmark  # noqa: F401
    import ocp.benchmark  # noqa: F401
    import perception.benchmark  # noqa: F401
    import sim.benchmark  # noqa: F401

    blas_before = blas_threads()
    if config.blas_threads is not None:
        blas_threads(config.blas_threads)
    try:
        return _run(config, out, seed, progress, load_start, blas_before)
    finally:
        blas_threads(blas_before)  # restore the process's BLAS threads


def _run(config: Config, out: Path, seed: int, progress: bool, load_start, blas_before) -> dict:
    t0 = time.perf_counter()
    blas_used = blas_threads()
    sections, seconds = {}, {}
    for name, fn in (
        ("mpc", lambda: bench_mpc(config, seed, progress)),
        ("estimator", lambda: bench_estimator(config, seed)),
        ("sim", lambda: bench_sim(config)),
        ("perception", lambda: bench_perception(config)),
        ("closed_loop", lambda: bench_closed_loop(config, seed, progress)),
    ):
        t = time.perf_counter()
        sections[name] = fn()
        seconds[name] = time.perf_counter() - t
        if progress:
            print(f"[benchmark] {name} done in {seconds[name]:.1f} s, load {_load()}", flush=True)
    metrics = {
        **sections,
        "targets": targets(
            sections["mpc"],
            sections["estimator"],
            sections["sim"],
            sections["perception"],
            sections["closed_loop"],
        ),
        "machine": machine_info(),
        "loadavg_start": load_start,
        "loadavg_end": _load(),
        "section_seconds": seconds,
        "total_seconds": time.perf_counter() - t0,
        "blas_threads": blas_used,
        "blas_threads_before": blas_before,
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        "openblas_num_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
    }
    met = [r["met"] for r in metrics["targets"] if r["met"] is not None]
    metrics["targets_met"] = int(sum(met))
    metrics["targets_total"] = len(met)
    text = markdown(metrics)
    (out / "benchmark.md").write_text(text)
    print(text, flush=True)
    plot(sections["mpc"], out / "benchmark.png")
    return metrics


def main(argv=None):
    return experiment_main("benchmark", Config, run, argv, doc=__doc__)


if __name__ == "__main__":
    main()
