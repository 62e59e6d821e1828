"""``python -m srbd.experiments.benchmark --quick``: file shape, every section present and finite, internal
consistency of the aggregates (recomputed here from the per-round numbers). Never a time threshold."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from srbd.experiments import benchmark as bench


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    out = tmp_path_factory.mktemp("benchmark")
    rec = bench.main(["--quick", "--out", str(out), "--no-progress"])
    return out, rec, json.loads((out / "benchmark.json").read_text())


def test_files_written(record):
    out, rec, data = record
    assert data["experiment"] == "benchmark" and data["quick"] is True
    for name in ("benchmark.json", "benchmark.md", "benchmark.png"):
        assert (out / name).stat().st_size > 0
    import matplotlib.image

    img = matplotlib.image.imread(out / "benchmark.png")
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    m = data["metrics"]
    for key in ("cpu", "cores", "versions", "date"):
        assert key in m["machine"] and key in data["machine"]
    assert {"clarabel", "osqp", "numpy"} <= set(m["machine"]["versions"])
    assert len(m["loadavg_start"]) == 3 and all(_finite(v) for v in m["loadavg_start"] + m["loadavg_end"])


def test_mpc_section(record):
    _, _, data = record
    mpc = data["metrics"]["mpc"]
    cfg = bench.Config.quick()
    for m in cfg.mpc_modes:
        for k in cfg.mpc_knots:
            for name in bench.MPC_METHODS:
                r = mpc["rows"][f"{m}x{k}/{name}"]
                for key in (
                    "median_ms",
                    "p99_ms",
                    "median_cpu_ms",
                    "p99_cpu_ms",
                    "refresh_ms",
                    "force_err_N",
                    "force_err_max_N",
                    "iterations",
                ):
                    assert _finite(r[key]), (name, key, r[key])
                assert r["p99_ms"] >= r["best_round_median_ms"] and r["median_ms"] > 0
                assert sum(r["statuses"].values()) == r["repeats"] == cfg.mpc_repeats
                assert mpc["skip"] == cfg.mpc_skip > 0
                # median of the round medians, recomputed
                assert r["median_ms"] == pytest.approx(float(np.median(r["round_median_ms"])))
                assert r["best_round_median_ms"] == pytest.approx(min(r["round_median_ms"]))
            for name in bench.MPC_REBUILD:
                assert _finite(mpc["rows"][f"{m}x{k}/{name}"]["median_ms"])
                assert _finite(mpc["rebuild"][f"{m}x{k}/{name}"]["slowdown_wall"])
            for key, (cla, osq, start) in bench.SAME_QP_PAIRS.items():
                s = mpc["same_qp"][f"{m}x{k}/{key}"]  # quick horizon 2x5 is a target horizon: all pairs
                a, b = mpc["rows"][f"{m}x{k}/{cla}"], mpc["rows"][f"{m}x{k}/{osq}"]
                ratios = np.array(b["round_median_ms"]) / np.array(a["round_median_ms"])
                assert s["speedup_wall"] == pytest.approx(float(np.median(ratios)))
                assert s["force_diff_bound_N"] == pytest.approx(a["force_err_max_N"] + b["force_err_max_N"])
                # same QP: same sizes, and the OSQP path really ran on the pyramid
                assert (a["n"], a["m"], a["nnz_A"]) == (b["n"], b["m"], b["nnz_A"]) and b["cone"] == "pyramid"
                assert s["osqp_start"] == start
                if start != "fresh setup":  # a rebuilt solver starts cold whatever the warm-start flag
                    assert b["osqp_warm_start"] == (start == "warm")
                assert b["rebuild"] == ("solver" if start == "fresh setup" else "none")
                # every OSQP variant at eps 1e-7 + polishing lands on Clarabel's solution: the stated
                # "same solution" tolerance, first-knot force against the tight Clarabel reference
                assert b["statuses"] == {"solved": b["repeats"]}, (osq, b["statuses"])
                assert b["force_err_max_N"] <= bench.SAME_SOLUTION_N and s["force_diff_bound_N"] <= 2.0
            for name in bench.MPC_METHODS:  # pooled p90 recomputed from the pooled samples
                r = mpc["rows"][f"{m}x{k}/{name}"]
                assert len(r["times_ms"]) == r["repeats"]
                assert r["p90_ms"] == pytest.approx(float(np.percentile(r["times_ms"], 90)))
                assert min(r["times_ms"]) <= r["median_ms"] <= r["p90_ms"] <= max(r["times_ms"])
            # the sparse residual pattern has fewer non-zeros than the dense one
            assert (
                mpc["rows"][f"{m}x{k}/clarabel_soc_sparse"]["nnz_A"]
                < mpc["rows"][f"{m}x{k}/clarabel_soc_dense"]["nnz_A"]
            )


def test_estimator_sim_perception_sections(record):
    _, _, data = record
    m = data["metrics"]
    cfg = bench.Config.quick()
    for structure in ("dense", "sparse"):
        for w in cfg.est_windows:
            s = m["estimator"]["summary"][f"{structure}/N={w}"]
            for key in ("incremental_median_us", "lstsq_median_us", "normal_median_us", "speedup_vs_lstsq"):
                assert _finite(s[key]) and s[key] > 0
            assert s["speedup_vs_lstsq"] == pytest.approx(s["lstsq_median_us"] / s["incremental_median_us"])
            assert s["max_rel_diff"] < 1e-6  # the estimates agree (the benchmark's own batch oracle)
    for variant in ("bare", "camera"):
        r = m["sim"][variant]
        assert r["steps"] == round(cfg.sim_seconds / 0.0005)
        assert _finite(r["real_time_factor"]) and _finite(r["physics_ms"])
        assert r["real_time_factor"] == pytest.approx(r["steps"] * 0.0005 / r["wall_s"])
    assert m["sim"]["bare"]["frames"] == 0 and m["sim"]["camera"]["frames"] == round(cfg.sim_seconds / 0.01)
    assert _finite(m["sim"]["camera"]["render_ms"])
    for key in ("64x48", "128x96"):
        p = m["perception"][key]
        for field in ("update_median_ms", "render_median_ms", "render_update_median_ms"):
            assert _finite(p[field]) and p[field] > 0


def test_closed_loop_sections(record):
    _, _, data = record
    loops = data["metrics"]["closed_loop"]
    assert loops["standing"]["source"] == "standing"
    assert loops["primary"]["source"] in ("stack", "standing")
    if loops["primary"]["source"] == "standing":
        assert "not usable" in loops["primary"]["note"]
    for loop in (loops["primary"], loops["standing"]):
        assert (
            loop["sim_time_s"] == pytest.approx(bench.Config.quick().loop_seconds, abs=1e-3) or loop["fell"]
        )
        assert _finite(loop["real_time_factor"]) and _finite(loop["real_time_factor_cpu"])
        assert loop["real_time_factor"] == pytest.approx(loop["sim_time_s"] / loop["wall_s"])
        assert {"physics", "sim_readout", "osc", "mpc", "estimator", "other"} <= set(loop["component_s"])
        assert sum(loop["share"].values()) == pytest.approx(1.0)
        assert all(_finite(v) and v >= 0 for v in loop["component_s"].values())
    st = loops["standing"]
    # every component ran in the standing loop, at its rate
    n = round(st["sim_time_s"] / 0.0005)
    assert st["per_call_ms"]["osc"]["calls"] == n and st["per_call_ms"]["estimator"]["calls"] == n
    assert st["per_call_ms"]["mpc"]["calls"] == math.ceil(n / round(1 / (st["mpc_rate_hz"] * 0.0005)))
    assert st["per_call_ms"]["perception_update"]["calls"] >= 1 and st["mpc_rate_hz"] >= 30


def test_targets_table(record):
    out, _, data = record
    m = data["metrics"]
    rows = m["targets"]
    sections = {r["section"] for r in rows}
    assert sections == {"mpc", "estimator", "sim", "perception", "closed loop"}
    text = (out / "benchmark.md").read_text()
    for r in rows:
        assert r["value"] is None or _finite(r["value"])
        assert r["figure"] in text
        if r["met"] is None:
            continue
        # met is the comparison of the value with the stated threshold
        op, limit = r["target"].split()[:2]
        limit = float(limit)
        assert r["met"] == (r["value"] <= limit if op == "<=" else r["value"] >= limit), r
    assert m["targets_total"] == sum(r["met"] is not None for r in rows)
    for header in ("## Figures vs DESIGN §6 targets", "## MPC step latency", "## Closed loop",
                   "## Clarabel vs OSQP eps 1e-7 + polishing, same pyramid QP"):
        assert header in text


def test_blas_threads_set_and_restored(record):
    _, _, data = record
    m = data["metrics"]
    # the quick run used one BLAS thread in every OpenBLAS (DESIGN: numbers on one core) ...
    assert m["blas_threads"] and set(m["blas_threads"].values()) == {1}
    # ... and gave the process its threads back
    assert bench.blas_threads() == m["blas_threads_before"]
    before = bench.blas_threads()
    try:
        assert set(bench.blas_threads(1).values()) == {1}
    finally:
        assert bench.blas_threads(before) == before


def test_pool_mpc_oracle():
    base = dict(
        modes=2,
        knots=5,
        solver="clarabel",
        cone="soc",
        residual_structure="dense",
        rebuild="none",
        refresh_ms=0.1,
        solver_ms=1.0,
        iterations=9.0,
        max_iterations=10,
        objective_rel_err=0.0,
        n=1,
        m=2,
        nnz_A=3,
        build_s=0.1,
        repeats=4,
    )
    calls = [
        dict(
            base,
            median_ms=a,
            p99_ms=b,
            median_cpu_ms=a,
            p99_cpu_ms=b,
            force_err_N=e,
            force_err_max_N=e,
            statuses={"solved": 3, "max_iter": 1},
        )
        for a, b, e in ((1.0, 2.0, 0.1), (3.0, 9.0, 0.3), (2.0, 4.0, float("nan")))
    ]
    p = bench._pool_mpc(calls)
    assert p["median_ms"] == 2.0 and p["p99_ms"] == 9.0 and p["best_round_median_ms"] == 1.0
    assert (
        p["force_err_max_N"] == 0.3 and p["statuses"] == {"solved": 9, "max_iter": 3} and p["repeats"] == 12
    )


@pytest.mark.parametrize(
    "change",
    [
        dict(mpc_modes=()),
        dict(mpc_repeats=0),
        dict(mpc_repeats=2, mpc_rounds=3),
        dict(perception_sizes=(64, 48, 128)),
        dict(loop_source="x"),
        dict(loop_structure="diagonal"),
        dict(sim_seconds=-1.0),
        dict(est_rounds=500),
        dict(mpc_skip=-1),
    ],
)
def test_config_rejects_bad_values(change):
    with pytest.raises(ValueError):
        bench.Config(**change)
