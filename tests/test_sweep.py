"""Sweeps: spec resolution, local runs (process pool; Ray when installed), resume, failures, aggregation."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.stats
import yaml

from srbd.experiments import sweep

TESTS = Path(__file__).resolve().parent
sys.path.insert(0, str(TESTS))
import sweep_demo_experiment as demo  # noqa: E402


def _spec(tmp_path: Path, name: str = "demo", **fields) -> Path:
    data = {"experiment": "sweep_demo_experiment", "pythonpath": [str(TESTS)], **fields}
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _csv(out: Path) -> list[dict[str, str]]:
    with open(out / "sweep.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def _log(path: Path) -> list[tuple[float, int]]:
    if not path.exists():
        return []
    lines = (ln.split() for ln in path.read_text().splitlines())
    return [(float(x), int(seed)) for x, _label, seed, _pid, _t in lines]


# ------------------------------------------------------------------------------------------ spec / keys


def test_grid_random_seeds_expand_and_keys_are_stable(tmp_path):
    path = _spec(tmp_path, base={"sleep": 0.0}, grid={"label": ["a", "b"]},
                 random={"samples": 3, "seed": 4, "x": {"dist": "loguniform", "low": 0.01, "high": 10.0},
                         "work": {"dist": "randint", "low": 0, "high": 2}},
                 seeds=[5, 9])
    spec = sweep.load_spec(path)
    runs = sweep.expand(spec)
    assert len(runs) == 2 * 3 * 2
    assert spec.swept == ("label", "x", "work")
    # seeds outermost, then grid x random draws; draws reproduce with the spec's sampler seed
    rng = np.random.default_rng(4)
    draws = [(float(np.exp(rng.uniform(np.log(0.01), np.log(10.0)))), int(rng.integers(0, 2, endpoint=True)))
             for _ in range(3)]
    expected = [(seed, label, x, w) for seed in (5, 9) for label in ("a", "b") for x, w in draws]
    got = [(r.seed, dict(r.params)["label"], dict(r.params)["x"], dict(r.params)["work"]) for r in runs]
    assert got == expected
    assert all(0.01 <= x <= 10 for _, _, x, _ in got)
    # the key depends on the resolved config and seed only: a second load gives the same keys, all distinct
    assert [r.key for r in sweep.expand(sweep.load_spec(path))] == [r.key for r in runs]
    assert len({r.key for r in runs}) == len(runs)
    # same resolved config reached through different overrides -> same key (sleep 0.0 is the default)
    bare = sweep.expand(sweep.SweepSpec.from_dict(
        {"experiment": "sweep_demo_experiment", "grid": {"x": [draws[0][0]]}, "seeds": [5],
         "base": {"label": "a", "work": draws[0][1]}}))
    assert bare[0].key == runs[0].key
    assert runs[0].config == {**vars(demo.Config()), "label": "a", "x": draws[0][0], "work": draws[0][1]}


def test_nested_dataclass_fields_by_dotted_name():
    @dataclasses.dataclass(frozen=True)
    class Inner:
        horizon: int = 5
        tol: float = 1e-6

    @dataclasses.dataclass(frozen=True)
    class Outer:
        gain: float = 1.0
        mpc: Inner = Inner()

    got = sweep.apply_overrides(Outer(), {"gain": 2.0, "mpc.horizon": "10", "mpc.tol": 1e-3})
    assert got == Outer(gain=2.0, mpc=Inner(horizon=10, tol=1e-3))
    with pytest.raises(ValueError, match="no parameter 'horizn'"):
        sweep.apply_overrides(Outer(), {"mpc.horizn": 3})
    with pytest.raises(ValueError, match="not a dataclass"):
        sweep.apply_overrides(Outer(), {"gain.x": 3})


def test_spec_errors_are_clear(tmp_path):
    with pytest.raises(ValueError, match="no parameter 'windw'"):
        sweep.expand(sweep.load_spec(_spec(tmp_path, grid={"windw": [1, 2]})))
    with pytest.raises(ValueError, match="unknown distribution 'gauss'"):
        sweep.load_spec(_spec(tmp_path, random={"samples": 2, "x": {"dist": "gauss", "low": 0, "high": 1}}))
    with pytest.raises(ValueError, match="both fixed in 'base' and swept"):
        sweep.load_spec(_spec(tmp_path, base={"x": 1.0}, grid={"x": [1.0, 2.0]}))
    with pytest.raises(ValueError, match="valid sweep_demo_experiment.Config"):
        sweep.expand(sweep.load_spec(_spec(tmp_path, grid={"sleep": [-1.0]})))
    with pytest.raises(ValueError, match="unknown spec keys"):
        sweep.load_spec(_spec(tmp_path, grdi={"x": [1]}))


def test_shipped_specs_parse_and_match_their_experiment(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "stand_push").mkdir()  # e.g. an output directory named like the spec
    counts = {"residual_accuracy_grid": 4 * 3, "walk_terrain_push": 10 * 5, "calibration_noise_mc": 4 * 3,
              "stand_push": 6 * 2, "walk_push": 5 * 7, "walk_potholes": 40}
    assert {p.stem for p in sweep.SPECS_DIR.glob("*.yaml")} == set(counts)
    for name, n_points in counts.items():
        spec = sweep.load_spec(name)
        assert len(spec.points()) == n_points
        try:
            module = sweep.import_experiment(spec.experiment)
        except ModuleNotFoundError:
            continue  # experiment not written yet: the spec is checked once it exists
        runs = sweep.expand(spec)  # raises if a swept name is not a Config field
        assert runs and all(r.module == module.__name__ for r in runs)


# ------------------------------------------------------------------------------------------- running


def test_four_run_sweep_records_errors_and_crashes(tmp_path):
    log = tmp_path / "log.txt"
    path = _spec(tmp_path, base={"fail_at": 3.0, "crash_at": 4.0, "log": str(log)},
                 grid={"x": [1.0, 2.0, 3.0, 4.0]}, seeds=[7])
    out = tmp_path / "out"
    summary = sweep.run_sweep(sweep.load_spec(path), out, workers=2, backend="pool", progress=False)
    assert (summary.total, summary.executed, summary.ok, summary.errors) == (4, 4, 2, 2)
    rows = {float(r["x"]): r for r in _csv(out)}
    assert sorted(rows) == [1.0, 2.0, 3.0, 4.0]
    for x in (1.0, 2.0):
        expected = demo.expected_metrics(demo.Config(x=x), 7)
        assert rows[x]["status"] == "ok"
        assert float(rows[x]["value"]) == pytest.approx(expected["value"], rel=1e-12)
        assert float(rows[x]["nested.half"]) == x / 2
        assert rows[x]["success"] == str(not expected["fell"])
        assert "series" not in rows[x]  # lists are not scalar metrics
        assert rows[x]["omp_threads"] == "1"  # workers are pinned to one BLAS/OpenMP thread
        key = rows[x]["key"]
        assert (out / "runs" / key / "sweep_demo_experiment.txt").read_text() == f"x={x} seed=7\n"
        record = json.loads((out / "runs" / key / "sweep_demo_experiment.json").read_text())
        assert record["config"]["x"] == x and record["seed"] == 7
    raised = json.loads((out / "runs" / rows[3.0]["key"] / "result.json").read_text())
    assert raised["status"] == "error" and raised["error"] == "ValueError: demo failure at x=3.0"
    assert "demo failure" in raised["traceback"] and "sweep_demo_experiment.py" in raised["traceback"]
    crashed = json.loads((out / "runs" / rows[4.0]["key"] / "result.json").read_text())
    assert crashed["status"] == "error" and "exit code 3" in crashed["error"]
    # a run in flight on another worker when one dies is killed with the pool and re-run: at least once each
    assert {1.0, 2.0} == {x for x, _ in _log(log)}
    assert (out / "sweep_x.png").stat().st_size > 0
    n_log = len(_log(log))

    # a re-run skips everything (errors included); --retry-failed re-runs exactly the two errored runs
    again = sweep.run_sweep(sweep.load_spec(path), out, workers=2, backend="pool", progress=False)
    assert (again.skipped, again.executed) == (4, 0)
    retry = sweep.run_sweep(sweep.load_spec(path), out, workers=2, backend="pool", progress=False,
                            retry_failed=True)
    assert (retry.skipped, retry.executed, retry.errors) == (2, 2, 2)
    assert len(_log(log)) == n_log  # the ok runs were not run again
    before = (out / "sweep.csv").read_text()
    (out / "sweep.csv").unlink()
    assert sweep.main(["--aggregate-only", str(out)]) == 0
    assert (out / "sweep.csv").read_text() == before


def test_interrupted_sweep_resumes_without_repeating(tmp_path):
    log = tmp_path / "log.txt"
    path = _spec(tmp_path, base={"sleep": 0.8, "log": str(log)}, grid={"x": [1.0, 2.0, 3.0, 4.0]}, seeds=[0])
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "srbd.experiments.sweep", str(path), "--out", str(out), "--workers", "1",
           "--backend", "pool", "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=tmp_path)
    deadline = time.monotonic() + 120
    while len(list(out.glob("runs/*/result.json"))) < 2:
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.monotonic() < deadline, "sweep did not produce 2 results in time"
        time.sleep(0.02)
    with pytest.raises(RuntimeError, match="another sweep is running"):  # one driver per output directory
        sweep.run_sweep(sweep.load_spec(path), out, workers=1, backend="pool", progress=False)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 130  # the driver caught the signal and stopped its workers
    first = {p.parent.name: json.loads(p.read_text()) for p in out.glob("runs/*/result.json")}
    assert 2 <= len(first) < 4
    summary = sweep.run_sweep(sweep.load_spec(path), out, workers=2, backend="pool", progress=False)
    assert (summary.skipped, summary.executed, summary.ok) == (len(first), 4 - len(first), 4 - len(first))
    rows = _csv(out)
    assert len(rows) == 4 and all(r["status"] == "ok" for r in rows)
    for key, result in first.items():  # runs done before the interruption were not repeated
        assert json.loads((out / "runs" / key / "result.json").read_text())["finished"] == result["finished"]
    counts = {x: sum(1 for lx, _ in _log(log) if lx == x) for x in (1.0, 2.0, 3.0, 4.0)}
    done_first = {result["params"]["x"] for result in first.values()}
    assert all(counts[x] == 1 for x in done_first), counts
    assert all(counts[x] >= 1 for x in counts)


def test_ray_backend(tmp_path):
    pytest.importorskip("ray")
    path = _spec(tmp_path, base={"fail_at": 2.0, "crash_at": 3.0}, grid={"x": [1.0, 2.0, 3.0]}, seeds=[1])
    out = tmp_path / "out"
    summary = sweep.run_sweep(sweep.load_spec(path), out, workers=2, backend="ray", progress=False)
    assert (summary.backend, summary.executed, summary.ok, summary.errors) == ("ray", 3, 1, 2)
    rows = {float(r["x"]): r for r in _csv(out)}
    assert float(rows[1.0]["value"]) == pytest.approx(demo.expected_metrics(demo.Config(x=1.0), 1)["value"])
    assert rows[2.0]["error"] == "ValueError: demo failure at x=2.0" and rows[1.0]["omp_threads"] == "1"
    assert "WorkerCrashedError" in rows[3.0]["error"]
    assert (out / "runs" / rows[1.0]["key"] / "sweep_demo_experiment.txt").exists()


# --------------------------------------------------------------------------------------- aggregation


def test_success_reads_fell_at_any_level():
    ok = {"status": "ok"}
    assert sweep.success({**ok, "metrics": {"steps": 3}})
    assert not sweep.success({**ok, "metrics": {"fell": True}})
    assert not sweep.success({**ok, "metrics": {"run": {"fell": True, "steps": 2}}})
    assert sweep.success({**ok, "metrics": {"run": {"fell": False}}})
    assert not sweep.success({"status": "error", "metrics": {"fell": False}}) and not sweep.success(None)


def test_confidence_intervals_against_scipy():
    for k, n in [(0, 5), (3, 10), (10, 10), (37, 120)]:
        rate, lo, hi = sweep.wilson_ci(k, n)
        ref = scipy.stats.binomtest(k, n).proportion_ci(0.95, method="wilson")
        assert rate == k / n and lo == pytest.approx(ref.low, abs=1e-12) and hi == pytest.approx(ref.high)
    x = np.random.default_rng(3).normal(2.0, 0.5, size=60)
    mean, lo, hi = sweep.bootstrap_ci(x)
    t_lo, t_hi = scipy.stats.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=scipy.stats.sem(x))
    assert mean == pytest.approx(x.mean())
    tol = 0.25 * (t_hi - t_lo)
    assert lo == pytest.approx(t_lo, abs=tol) and hi == pytest.approx(t_hi, abs=tol)
    assert math.isnan(sweep.bootstrap_ci([1.0])[1])


def test_random_sweep_aggregates_in_process(tmp_path, monkeypatch):
    """Runs executed in this process through the worker function; the CSV and plots follow the results."""
    path = _spec(tmp_path, grid={"label": ["a", "b"]},
                 random={"samples": 14, "x": {"dist": "uniform", "low": 0.0, "high": 2.0}}, seeds=2)
    spec = sweep.load_spec(path)
    out = tmp_path / "out"
    runs = sweep.expand(spec)
    for k in sweep.THREAD_ENV:  # execute_run pins threads in this process: restore the environment after
        monkeypatch.delenv(k, raising=False)
    summary = sweep.run_sweep(spec, out, backend="pool", max_runs=0, progress=False)
    assert summary.executed == 0 and all(r["status"] == "pending" for r in _csv(out))
    for r in runs:
        sweep._store(out, sweep.execute_run(r.task()))
    sweep.aggregate(out)
    rows = _csv(out)
    assert len(rows) == 2 * 14 * 2 and all(r["status"] == "ok" for r in rows)
    for row, r in zip(rows, runs):
        assert row["key"] == r.key
        assert float(row["value"]) == pytest.approx(demo.expected_metrics(demo.Config(x=float(row["x"])),
                                                                          r.seed)["value"], rel=1e-12)
    assert (out / "sweep_x.png").exists() and (out / "sweep_label.png").exists()
    levels, idx, log, _ = sweep._group_positions([float(r["x"]) for r in rows])
    assert len(levels) == 7 and not log and sorted(set(idx)) == list(range(7))  # 14 distinct x -> 7 bins
    assert sweep.looks_logarithmic([35, 70, 140, 280]) and sweep.looks_logarithmic([0.02, 0.2, 2.0])
    assert not sweep.looks_logarithmic([1.0, 2.0, 3.0, 4.0]) and not sweep.looks_logarithmic([0, 25, 50, 100])


def test_seed_only_sweep_summary_and_timeout(tmp_path, monkeypatch):
    for k in sweep.THREAD_ENV:
        monkeypatch.delenv(k, raising=False)
    spec = sweep.load_spec(_spec(tmp_path, base={"x": 1.5}, seeds=6, timeout_s=30, exclude_files=["*.txt"]))
    out = tmp_path / "out"
    sweep.run_sweep(spec, out, backend="pool", max_runs=0, progress=False)
    runs = sweep.expand(spec)
    for r in runs:
        sweep._store(out, sweep.execute_run(r.task(spec.timeout_s, spec.exclude_files)))
    run_dir = out / "runs" / runs[0].key
    assert sorted(p.name for p in run_dir.iterdir()) == ["result.json", "sweep_demo_experiment.json"]
    assert json.loads((run_dir / "result.json").read_text())["files_dropped"] == ["sweep_demo_experiment.txt"]
    sweep.aggregate(out)
    rows = _csv(out)
    values = [demo.expected_metrics(demo.Config(x=1.5), s)["value"] for s in range(6)]
    assert [float(r["value"]) for r in rows] == pytest.approx(values, rel=1e-12)
    assert (out / "sweep_summary.png").exists() and not list(out.glob("sweep_x*.png"))
    # constant metrics are not plotted; the spec's `metrics` restricts the plotted ones
    plotted = {}
    monkeypatch.setattr(sweep, "plot_summary", lambda rows, kinds, path: plotted.update(kinds))
    sweep.aggregate(out)
    assert {"value", "fell", "cpu_time_s"} <= set(plotted) and "nested.half" not in plotted
    manifest = json.loads((out / "manifest.json").read_text())
    sweep.write_json(out / "manifest.json", {**manifest, "metrics": ["value"]})
    plotted.clear()
    sweep.aggregate(out)
    assert plotted == {"value": "mean"}
    # a run over its time limit is stopped and recorded as an error
    slow = sweep.expand(sweep.load_spec(_spec(tmp_path, base={"sleep": 20.0})))[0]
    t0 = time.perf_counter()
    result = sweep.execute_run(slow.task(timeout_s=0.3))["result"]
    assert time.perf_counter() - t0 < 10
    assert result["status"] == "error" and result["error"].startswith("TimeoutError")


def test_cli_dry_run(tmp_path, capsys):
    path = _spec(tmp_path, grid={"x": [1.0, 2.0]}, seeds=3)
    assert sweep.main([str(path), "--dry-run"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 6 and lines[0].endswith("seed=0 x=1.0")
    assert os.path.commonprefix([ln.split()[0] for ln in lines]) != lines[0].split()[0]
    bad = _spec(tmp_path, "bad", grid={"windw": [1]})
    with pytest.raises(SystemExit) as exc:
        sweep.main([str(bad), "--dry-run"])
    assert exc.value.code == 2 and "no parameter 'windw'" in capsys.readouterr().err
