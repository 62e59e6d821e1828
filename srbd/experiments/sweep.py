"""Sweeps: many runs of one experiment over a parameter grid or random sample and seeds, in parallel.

    python -m srbd.experiments.sweep SPEC [--out DIR] [--address ADDR] [--workers K]
    python -m srbd.experiments.sweep --aggregate-only OUT

SPEC (YAML or JSON) names an experiment that follows the convention of ``srbd.experiments.common``
(``Config``, ``Config.quick()``, ``run(config, out, seed, progress)``) and the runs to make::

    experiment: residual_accuracy     # srbd.experiments.<name>, or any dotted module path
    quick: false                      # base config: Config.quick() (true) or Config() (false)
    base: {horizon: 10}               # fixed overrides of Config fields ("mpc.horizon": a nested one)
    grid: {window: [35, 70, 140, 280], ridge: [0.02, 0.2, 2.0]}      # Cartesian product
    random:                           # and/or a random sample (crossed with the grid)
      samples: 20                     #   number of draws
      seed: 0                         #   seed of the sampler
      noise: {dist: loguniform, low: 1.0e-4, high: 1.0e-1}   # uniform | loguniform | randint | choice
    seeds: 5                          # or a list [0, 3, 7]
    pythonpath: [.]                   # optional, relative to the SPEC file: for modules outside the package
    timeout_s: 600                    # optional per-run time limit (SIGALRM in the worker; not in the key)
    metrics: [fell, speed]            # optional: the metrics to plot (default: every scalar that varies)
    exclude_files: ["log/*"]          # optional: glob patterns of run outputs not to keep (big logs)

Every run resolves to a concrete (experiment module, Config, seed) and is keyed by a stable hash of the
three, so a re-run of the same SPEC skips runs already done. A run is a task (a Ray task when Ray is
installed, else a process of a spawn-context process pool) that runs the experiment into a private
temporary directory and returns its metrics and the files it wrote; the driver stores them under
``OUT/runs/<key>/`` (``result.json`` last, written atomically), as each run finishes. An exception or a dead
worker process is recorded as ``status: error`` with its message and does not stop the sweep. At the end
(or with ``--aggregate-only``) it writes ``OUT/sweep.csv`` (one row per run) and ``OUT/sweep_<param>.png``
(each scalar metric and the success rate against each swept parameter, with 95 % confidence intervals).

On a Ray cluster: ``ray start --head`` on one machine, ``ray start --address HEAD:6379`` on the others (each
with this package installed: ``pip install -e .[cluster]``, or use ``--ship-code``), then run the sweep
anywhere with ``--address HEAD:6379`` (``--address auto`` on a cluster node). Nothing else changes: the
tasks return their files, so the nodes need no shared filesystem.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import datetime as _dt
import fnmatch
import hashlib
import importlib
import importlib.util
import itertools
import json
import math
import multiprocessing
import os
import shutil
import signal
import socket
import sys
import tempfile
import threading
import time
import traceback
import uuid
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from srbd.experiments.common import (
    RESULTS_ROOT,
    config_from_overrides,
    run_experiment,
    to_jsonable,
    write_json,
)

SPECS_DIR = Path(__file__).resolve().parent / "specs"
RESULT_FILE = "result.json"
MANIFEST_FILE = "manifest.json"
CSV_FILE = "sweep.csv"
DISTRIBUTIONS = ("uniform", "loguniform", "randint", "choice")
BACKENDS = ("auto", "ray", "pool")
#: This repository's top-level packages, uploaded to Ray workers with ``--ship-code``.
SHIPPED_PACKAGES = ("srbd", "ocp", "estimation", "perception", "sim")
#: Environment of every worker: one BLAS/OpenMP thread each, so K workers use K cores, not K x cores.
THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "BLIS_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
    "MPLBACKEND": "Agg",
}
_SPEC_KEYS = ("experiment", "name", "quick", "base", "grid", "random", "seeds", "pythonpath", "timeout_s",
              "metrics", "exclude_files")


# ----------------------------------------------------------------------------------------------- spec


@dataclasses.dataclass(frozen=True)
class Distribution:
    """One randomly sampled parameter: ``uniform``/``loguniform`` on [low, high], ``randint`` on
    [low, high] (inclusive), or ``choice`` among ``values``."""

    dist: str
    low: float | None = None
    high: float | None = None
    values: tuple[Any, ...] = ()

    def __post_init__(self):
        if self.dist not in DISTRIBUTIONS:
            raise ValueError(f"unknown distribution {self.dist!r}; allowed: {DISTRIBUTIONS}")
        if self.dist == "choice":
            if not self.values:
                raise ValueError("dist 'choice' needs a non-empty list 'values'")
            return
        if self.low is None or self.high is None:
            raise ValueError(f"dist {self.dist!r} needs 'low' and 'high'")
        if not self.low <= self.high:
            raise ValueError(f"dist {self.dist!r} needs low <= high, got {self.low} > {self.high}")
        if self.dist == "loguniform" and self.low <= 0:
            raise ValueError(f"dist 'loguniform' needs low > 0, got {self.low}")

    @classmethod
    def from_dict(cls, name: str, d: Any) -> Distribution:
        if not isinstance(d, dict) or "dist" not in d:
            raise ValueError(f"random parameter {name!r} must be a mapping with 'dist' ({DISTRIBUTIONS}), "
                             f"got {d!r}")
        unknown = set(d) - {"dist", "low", "high", "values"}
        if unknown:
            raise ValueError(f"random parameter {name!r}: unknown keys {sorted(unknown)}")
        low = None if d.get("low") is None else float(d["low"])
        high = None if d.get("high") is None else float(d["high"])
        return cls(str(d["dist"]), low, high, tuple(d.get("values") or ()))

    def sample(self, rng: np.random.Generator) -> Any:
        if self.dist == "uniform":
            return float(rng.uniform(self.low, self.high))
        if self.dist == "loguniform":
            return float(np.exp(rng.uniform(np.log(self.low), np.log(self.high))))
        if self.dist == "randint":
            return int(rng.integers(int(self.low), int(self.high), endpoint=True))
        return self.values[int(rng.integers(len(self.values)))]


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A parsed SPEC: which experiment, its base config, the swept parameters and the seeds."""

    experiment: str
    quick: bool = False
    base: tuple[tuple[str, Any], ...] = ()
    grid: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    random: tuple[tuple[str, Distribution], ...] = ()
    samples: int = 0
    sample_seed: int = 0
    seeds: tuple[int, ...] = (0,)
    pythonpath: tuple[str, ...] = ()
    name: str = ""
    timeout_s: float | None = None
    metrics: tuple[str, ...] = ()
    exclude_files: tuple[str, ...] = ()

    def __post_init__(self):
        if self.timeout_s is not None and not self.timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0 (seconds per run), got {self.timeout_s}")
        if not self.experiment or not isinstance(self.experiment, str):
            raise ValueError("spec needs 'experiment': a name in srbd.experiments or a dotted module path")
        if not self.seeds:
            raise ValueError("spec needs at least one seed")
        for name, values in self.grid:
            if not values:
                raise ValueError(f"grid parameter {name!r} has no values")
        if self.random and self.samples < 1:
            raise ValueError("'random' needs 'samples' >= 1")
        swept = [n for n, _ in self.grid] + [n for n, _ in self.random]
        dup = {n for n in swept if swept.count(n) > 1}
        if dup:
            raise ValueError(f"parameters swept twice (grid and random): {sorted(dup)}")
        fixed = {n for n, _ in self.base} & set(swept)
        if fixed:
            raise ValueError(f"parameters both fixed in 'base' and swept: {sorted(fixed)}")

    @property
    def swept(self) -> tuple[str, ...]:
        """Names of the swept parameters, grid first."""
        return tuple(n for n, _ in self.grid) + tuple(n for n, _ in self.random)

    @classmethod
    def from_dict(cls, d: dict[str, Any], root: Path | None = None) -> SweepSpec:
        """Build from the SPEC mapping; ``root`` is the directory ``pythonpath`` entries are relative to."""
        if not isinstance(d, dict):
            raise ValueError(f"a sweep spec is a mapping, got {type(d).__name__}")
        unknown = set(d) - set(_SPEC_KEYS)
        if unknown:
            raise ValueError(f"unknown spec keys {sorted(unknown)}; allowed: {list(_SPEC_KEYS)}")
        grid = d.get("grid") or {}
        if not isinstance(grid, dict):
            raise ValueError("'grid' must map parameter names to lists of values")
        grid_t = []
        for name, values in grid.items():
            values = values if isinstance(values, list) else [values]
            grid_t.append((str(name), tuple(_freeze(v) for v in values)))
        random_d = dict(d.get("random") or {})
        samples = int(random_d.pop("samples", 0))
        sample_seed = int(random_d.pop("seed", 0))
        random_t = tuple((str(n), Distribution.from_dict(str(n), v)) for n, v in random_d.items())
        seeds = d.get("seeds", [0])
        if isinstance(seeds, bool) or not isinstance(seeds, (int, list)):
            raise ValueError(f"'seeds' is a count or a list of integers, got {seeds!r}")
        seeds_t = tuple(range(seeds)) if isinstance(seeds, int) else tuple(int(s) for s in seeds)
        if len(set(seeds_t)) != len(seeds_t):
            raise ValueError(f"repeated seeds in {list(seeds_t)}")
        root = Path(root) if root is not None else Path.cwd()
        paths = d.get("pythonpath") or []
        paths = [paths] if isinstance(paths, str) else paths
        base = d.get("base") or {}
        if not isinstance(base, dict):
            raise ValueError("'base' must map parameter names to values")
        return cls(
            experiment=str(d.get("experiment", "")),
            quick=bool(d.get("quick", False)),
            base=tuple((str(k), _freeze(v)) for k, v in base.items()),
            grid=tuple(grid_t),
            random=random_t,
            samples=samples,
            sample_seed=sample_seed,
            seeds=seeds_t,
            pythonpath=tuple(str((root / p).resolve()) for p in paths),
            name=str(d.get("name", "")),
            timeout_s=None if d.get("timeout_s") is None else float(d["timeout_s"]),
            metrics=tuple(str(m) for m in (d.get("metrics") or ())),
            exclude_files=tuple(str(m) for m in (d.get("exclude_files") or ())),
        )

    def points(self) -> list[dict[str, Any]]:
        """The swept parameter values of every point: grid product, crossed with the random draws."""
        names = [n for n, _ in self.grid]
        grid_points = [dict(zip(names, combo)) for combo in itertools.product(*(v for _, v in self.grid))]
        if not self.random:
            return grid_points
        rng = np.random.default_rng(self.sample_seed)
        draws = [{n: dist.sample(rng) for n, dist in self.random} for _ in range(self.samples)]
        return [{**g, **r} for g in grid_points for r in draws]


def _freeze(value: Any) -> Any:
    return tuple(_freeze(v) for v in value) if isinstance(value, list) else value


def load_spec(path: str | Path) -> SweepSpec:
    """Read a SPEC file (``.yaml``/``.yml`` or ``.json``; a bare name is looked up in ``specs/``)."""
    path = Path(path)
    if not path.is_file() and not path.is_absolute():
        for candidate in (SPECS_DIR / path, SPECS_DIR / f"{path}.yaml", SPECS_DIR / f"{path}.json"):
            if candidate.exists():
                path = candidate
                break
    text = path.read_text()
    if path.suffix == ".json":
        data = json.loads(text)
    else:
        import yaml

        data = yaml.safe_load(text)
    spec = SweepSpec.from_dict(data, root=path.resolve().parent)
    return spec if spec.name else dataclasses.replace(spec, name=path.stem)


# ---------------------------------------------------------------------------------------- resolution


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One concrete run: the module, the Config overrides (base + swept), the seed and its key."""

    key: str
    module: str
    name: str
    seed: int
    quick: bool
    params: tuple[tuple[str, Any], ...]
    overrides: tuple[tuple[str, Any], ...]
    config: dict[str, Any]
    pythonpath: tuple[str, ...] = ()

    def task(self, timeout_s: float | None = None, exclude_files: Sequence[str] = ()) -> dict[str, Any]:
        """Plain-dict form sent to a worker (``timeout_s``: per-run time limit; ``exclude_files``: glob
        patterns of output files not to keep; neither is part of the key)."""
        return {
            "timeout_s": timeout_s, "exclude_files": list(exclude_files),
            "key": self.key, "module": self.module, "name": self.name, "seed": self.seed,
            "quick": self.quick, "params": dict(self.params), "overrides": dict(self.overrides),
            "pythonpath": list(self.pythonpath),
        }


def run_key(module: str, config: dict[str, Any], seed: int) -> str:
    """Stable key of a run: SHA-256 of the module path, the resolved config (JSON, sorted keys) and seed."""
    blob = json.dumps({"experiment": module, "config": to_jsonable(config), "seed": int(seed)},
                      sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


@contextlib.contextmanager
def _sys_path(paths: Sequence[str]) -> Iterator[None]:
    added = [p for p in paths if p not in sys.path]
    sys.path[:0] = added
    try:
        yield
    finally:
        for p in added:
            with contextlib.suppress(ValueError):
                sys.path.remove(p)


def import_experiment(experiment: str, pythonpath: Sequence[str] = ()) -> ModuleType:
    """Import ``srbd.experiments.<experiment>`` (for a bare name) or the dotted module path ``experiment``."""
    candidates = [experiment] if "." in experiment else [f"srbd.experiments.{experiment}", experiment]
    with _sys_path(pythonpath):
        for i, name in enumerate(candidates):
            try:
                module = importlib.import_module(name)
            except ModuleNotFoundError as exc:
                if exc.name not in (name, name.rsplit(".", 1)[0]) or i == len(candidates) - 1:
                    raise
                continue
            for attr in ("Config", "run"):
                if not hasattr(module, attr):
                    raise ValueError(f"experiment module {name!r} has no {attr!r} "
                                     "(see srbd.experiments.common)")
            return module
    raise AssertionError("unreachable")


def apply_overrides(config: Any, overrides: dict[str, Any]) -> Any:
    """``config`` with ``overrides`` applied by ``common.config_from_overrides``; a dotted name
    ``"mpc.horizon"`` sets a field of a nested dataclass field."""
    flat = {k: v for k, v in overrides.items() if "." not in k}
    nested: dict[str, dict[str, Any]] = {}
    for k, v in overrides.items():
        if "." in k:
            head, rest = k.split(".", 1)
            nested.setdefault(head, {})[rest] = v
    config = config_from_overrides(type(config), config, flat)
    for head, sub in nested.items():
        if head not in {f.name for f in dataclasses.fields(config)}:
            raise ValueError(f"{type(config).__qualname__} has no parameter {head!r}")
        inner = getattr(config, head)
        if not dataclasses.is_dataclass(inner):
            raise ValueError(f"{type(config).__qualname__}.{head} is not a dataclass; cannot set "
                             f"{sorted(sub)} inside it")
        config = dataclasses.replace(config, **{head: apply_overrides(inner, sub)})
    return config


def build_config(module: ModuleType, quick: bool, overrides: dict[str, Any]) -> Any:
    """``Config.quick()`` or ``Config()`` with ``overrides`` applied (see :func:`apply_overrides`)."""
    base = module.Config.quick() if quick else module.Config()
    return apply_overrides(base, overrides)


def _lookup(cfg: dict[str, Any], name: str) -> Any:
    for part in name.split("."):
        cfg = cfg[part]
    return cfg


def expand(spec: SweepSpec, quick: bool | None = None) -> list[RunSpec]:
    """Resolve every run of ``spec`` (imports the experiment, validates every config); seeds outermost,
    so a partly done sweep covers every point. Duplicate runs (same key) are kept once."""
    quick = spec.quick if quick is None else quick
    module = import_experiment(spec.experiment, spec.pythonpath)
    name = module.__name__.rsplit(".", 1)[-1]
    runs: list[RunSpec] = []
    seen = set()
    points = spec.points()
    resolved = []
    for point in points:
        overrides = {**dict(spec.base), **point}
        try:
            config = build_config(module, quick, overrides)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"spec point {point} does not give a valid {module.__name__}.Config: "
                             f"{exc}") from exc
        cfg = to_jsonable(config)
        params = tuple((p, _lookup(cfg, p)) for p in spec.swept)
        resolved.append((overrides, cfg, params))
    for seed in spec.seeds:
        for overrides, cfg, params in resolved:
            key = run_key(module.__name__, cfg, seed)
            if key in seen:
                continue
            seen.add(key)
            runs.append(RunSpec(key, module.__name__, name, int(seed), quick, params,
                                tuple(overrides.items()), cfg, spec.pythonpath))
    return runs


# -------------------------------------------------------------------------------------------- worker


def _pin_threads() -> None:
    for k, v in THREAD_ENV.items():
        os.environ.setdefault(k, v)
    with contextlib.suppress(ImportError):
        import threadpoolctl

        threadpoolctl.threadpool_limits(1)


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds")


def _command(task: dict[str, Any]) -> str:
    module = task["module"]
    parts = ["python", "-m", module, "--quick"] if task["quick"] else ["python", "-m", module]
    parts += ["--seed", str(task["seed"])]
    for k, v in task["overrides"].items():
        text = ",".join(str(x) for x in v) if isinstance(v, (list, tuple)) else str(v)
        parts += ["--" + k.replace("_", "-"), text]
    return " ".join(parts)


def _base_result(task: dict[str, Any]) -> dict[str, Any]:
    return {
        "key": task["key"], "experiment": task["name"], "module": task["module"], "seed": task["seed"],
        "quick": task["quick"], "params": task["params"], "overrides": task["overrides"],
        "command": _command(task), "status": "error", "error": None, "traceback": None,
    }


def execute_run(task: dict[str, Any], marker_dir: str | None = None, store_dir: str | None = None
                ) -> dict[str, Any]:
    """Run one task (a ``RunSpec.task()`` dict) in a temporary directory.

    Returns ``{"result": <result.json content>, "files": {relative path: bytes}}``; never raises for an
    error in the experiment (it is returned as ``status: error`` with message and traceback). With
    ``store_dir`` (a sweep's OUT on a filesystem the worker shares) the worker stores the run itself and
    returns no files, so a result is not lost if the pool breaks before the driver receives it.
    """
    _pin_threads()
    marker = Path(marker_dir) / task["key"] if marker_dir else None
    if marker is not None:
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.write_text(str(os.getpid()))
    result = _base_result(task)
    result.update(started=_now(), host=socket.gethostname(), pid=os.getpid(), attempt=task.get("attempt"))
    t0 = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix=f"srbd-sweep-{task['key']}-"))
    timeout = task.get("timeout_s")
    on_main = threading.current_thread() is threading.main_thread()
    alarm = bool(timeout) and hasattr(signal, "SIGALRM") and on_main
    if alarm:
        def _on_alarm(signum, frame):
            raise TimeoutError(f"run exceeded its time limit of {timeout} s")

        previous = signal.signal(signal.SIGALRM, _on_alarm)
        signal.setitimer(signal.ITIMER_REAL, float(timeout))
    elif timeout:
        result["timeout_note"] = "time limit not enforced (not on the main thread of the worker)"
    try:
        module = import_experiment(task["module"], task["pythonpath"])
        config = build_config(module, task["quick"], task["overrides"])
        key = run_key(module.__name__, to_jsonable(config), task["seed"])
        if key != task["key"]:
            raise RuntimeError(f"the config resolves to key {key} on this worker, not {task['key']} as on "
                               "the driver: different code or defaults here (version skew between machines?)")
        record = run_experiment(task["name"], module.run, config, out=tmp, seed=task["seed"],
                                quick=task["quick"], progress=False)
        record["command"] = result["command"]
        write_json(tmp / f"{task['name']}.json", record)
        result.update(status="ok", config=record["config"], metrics=record["metrics"],
                      machine=record["machine"])
    except (Exception, SystemExit) as exc:  # noqa: BLE001 - any failure of the run is its result
        result.update(error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc())
    finally:
        if alarm:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            signal.signal(signal.SIGALRM, previous)
    result["wall_time_s"] = time.perf_counter() - t0
    result["finished"] = _now()
    files, dropped = {}, []
    for path in sorted(tmp.rglob("*")):
        if path.is_file():
            rel = str(path.relative_to(tmp))
            if any(fnmatch.fnmatch(rel, pattern) for pattern in task.get("exclude_files") or ()):
                dropped.append(rel)
            else:
                files[rel] = path.read_bytes()
    if dropped:
        result["files_dropped"] = dropped
    shutil.rmtree(tmp, ignore_errors=True)
    payload = {"result": to_jsonable(result), "files": files}
    if store_dir is not None:
        _store(Path(store_dir), payload)
        payload = {"result": payload["result"], "files": {}, "stored": True}
    if marker is not None:
        with contextlib.suppress(OSError):
            marker.unlink()
    return payload


def _isolated_entry(task: dict[str, Any], conn: Any) -> None:
    conn.send(execute_run(task))
    conn.close()


def _run_isolated(task: dict[str, Any]) -> dict[str, Any]:
    """Run one task alone in a fresh spawn process; a dead process is reported with its exit code."""
    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe(duplex=False)
    started = _now()
    proc = ctx.Process(target=_isolated_entry, args=(task, child), daemon=True)
    with _thread_env():
        proc.start()
    child.close()
    try:
        out = parent.recv()
    except EOFError:
        out = None
    proc.join()
    if out is not None:
        return out
    return _crashed(task, f"worker process died (exit code {proc.exitcode}) while running this task", started)


def _crashed(task: dict[str, Any], message: str, started: str | None = None) -> dict[str, Any]:
    result = _base_result(task)
    result.update(error=message, started=started, finished=_now(), crashed=True)
    return {"result": to_jsonable(result), "files": {}}


@contextlib.contextmanager
def _thread_env() -> Iterator[None]:
    """Set the one-thread environment in this process while workers are spawned (they inherit it)."""
    old = {k: os.environ.get(k) for k in THREAD_ENV}
    os.environ.update(THREAD_ENV)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


# -------------------------------------------------------------------------------------------- driver


def _store(out: Path, payload: dict[str, Any]) -> dict[str, Any]:
    """Write a finished run's files and then (atomically, last) its result.json."""
    result = payload["result"]
    run_dir = out / "runs" / result["key"]
    run_dir.mkdir(parents=True, exist_ok=True)
    for rel, data in payload["files"].items():
        target = run_dir / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, target)
    write_json(run_dir / RESULT_FILE, result)
    return result


def read_result(out: Path, key: str) -> dict[str, Any] | None:
    path = Path(out) / "runs" / key / RESULT_FILE
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _run_pool(tasks: list[dict[str, Any]], workers: int, out: Path,
              on_result: Callable[[dict[str, Any]], None]) -> None:
    """Process-pool backend; the workers store their runs in ``out`` themselves. When a worker dies the
    pool breaks: runs stored by this attempt count as done, those that had started are re-run alone (so the
    one that kills its process is identified and recorded), the others are resubmitted."""
    ctx = multiprocessing.get_context("spawn")
    marker_dir = out / ".running"
    marker_dir.mkdir(parents=True, exist_ok=True)
    queue = [{**t, "attempt": uuid.uuid4().hex} for t in tasks]
    while queue:
        for path in marker_dir.glob("*"):
            path.unlink()
        broken: list[dict[str, Any]] = []
        pool = None
        try:
            with _thread_env():
                pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
                futures = {pool.submit(execute_run, t, str(marker_dir), str(out)): t for t in queue}
            queue = []
            pending = set(futures)
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    try:
                        payload = fut.result()
                    except BrokenProcessPool:
                        broken.append(futures[fut])
                        continue
                    except Exception as exc:  # noqa: BLE001 - e.g. the worker could not store the run
                        payload = _crashed(futures[fut], f"task failed outside the experiment: "
                                                         f"{type(exc).__name__}: {exc}")
                    on_result(payload)
        except BaseException:
            _terminate_pool(pool)
            raise
        pool.shutdown(wait=True)
        lost = []
        for task in broken:  # finished and stored by its worker, but the pool broke before it reported
            stored = read_result(out, task["key"])
            if stored is not None and stored.get("attempt") == task["attempt"]:
                on_result({"result": stored, "files": {}, "stored": True})
            else:
                lost.append(task)
        broken = lost
        started = {p.name for p in marker_dir.glob("*")}
        suspects = [t for t in broken if t["key"] in started] or broken
        for task in suspects:
            on_result(_run_isolated(task))
        queue = [t for t in broken if t not in suspects]
    with contextlib.suppress(OSError):
        marker_dir.rmdir()


def _terminate_pool(pool: ProcessPoolExecutor | None) -> None:
    if pool is None:
        return
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        with contextlib.suppress(Exception):
            proc.terminate()
    for proc in procs:
        with contextlib.suppress(Exception):
            proc.join(timeout=5)


def ray_available() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def _run_ray(tasks: list[dict[str, Any]], workers: int, address: str | None, ship_code: bool,
             on_result: Callable[[dict[str, Any]], None]) -> None:
    """Ray backend: one task per run (1 CPU, no automatic retry, so a crash is recorded, not repeated)."""
    import ray

    runtime_env: dict[str, Any] = {"env_vars": dict(THREAD_ENV)}
    if ship_code:
        packages = [importlib.util.find_spec(name) for name in SHIPPED_PACKAGES]
        runtime_env["py_modules"] = [str(Path(p.origin).parent) for p in packages if p and p.origin]
    kwargs: dict[str, Any] = {"runtime_env": runtime_env, "log_to_driver": False, "logging_level": "warning"}
    if address is None:
        kwargs.update(num_cpus=workers, include_dashboard=False)
    else:
        kwargs["address"] = address
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(**kwargs)
    remote = ray.remote(num_cpus=1, max_retries=0)(execute_run)
    refs = {remote.remote(t): t for t in tasks}
    try:
        while refs:
            done, _ = ray.wait(list(refs), num_returns=min(len(refs), 64), timeout=0.5)
            for ref in done:
                task = refs.pop(ref)
                try:
                    payload = ray.get(ref)
                except ray.exceptions.RayError as exc:
                    payload = _crashed(task, f"Ray task failed: {type(exc).__name__}: {exc}")
                on_result(payload)
    except BaseException:
        for ref in refs:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        raise
    finally:
        if started_here:
            ray.shutdown()


@dataclasses.dataclass
class SweepSummary:
    """What a sweep did: runs in the spec, skipped (already ok), executed, ok and errored among them."""

    total: int
    skipped: int
    executed: int
    ok: int
    errors: int
    backend: str
    wall_time_s: float
    csv: Path | None


def run_sweep(
    spec: SweepSpec,
    out: Path,
    workers: int | None = None,
    address: str | None = None,
    backend: str = "auto",
    retry_failed: bool = False,
    max_runs: int | None = None,
    quick: bool | None = None,
    ship_code: bool = False,
    progress: bool = True,
    aggregate_after: bool = True,
    timeout_s: float | None = None,
) -> SweepSummary:
    """Run every not-yet-done run of ``spec`` into ``out`` and aggregate; see the module docstring."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "auto":
        backend = "ray" if (address is not None or ray_available()) else "pool"
    if backend == "pool" and address is not None:
        raise ValueError("--address needs the Ray backend (pip install -e .[cluster])")
    workers = int(workers or os.cpu_count() or 1)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with _exclusive(out / ".lock"):
        return _run_sweep_locked(spec, out, workers, address, backend, retry_failed, max_runs, quick,
                                 ship_code, progress, aggregate_after, timeout_s)


@contextlib.contextmanager
def _exclusive(path: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``path`` (released when the process ends, however it ends)."""
    import fcntl

    with open(path, "w") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RuntimeError(f"another sweep is running into {path.parent} (lock {path})") from None
        fh.write(str(os.getpid()))
        fh.flush()
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _run_sweep_locked(spec, out, workers, address, backend, retry_failed, max_runs, quick, ship_code,
                      progress, aggregate_after, timeout_s) -> SweepSummary:
    runs = expand(spec, quick=quick)
    write_json(out / MANIFEST_FILE, {
        "spec": dataclasses.asdict(spec) | {"quick_used": runs[0].quick if runs else spec.quick},
        "swept": list(spec.swept),
        "log_scale": {n: d.dist == "loguniform" for n, d in spec.random},
        "metrics": list(spec.metrics),
        "runs": [{"key": r.key, "seed": r.seed, "params": dict(r.params), "module": r.module} for r in runs],
        "written": _now(),
    })
    todo = []
    for r in runs:
        prev = read_result(out, r.key)
        if prev is None or (prev.get("status") != "ok" and retry_failed):
            todo.append(r)
    skipped = len(runs) - len(todo)
    if max_runs is not None:
        todo = todo[: max(0, int(max_runs))]
    counts = {"ok": 0, "error": 0}
    t0 = time.perf_counter()
    from tqdm.auto import tqdm

    bar = tqdm(total=len(runs), initial=skipped, desc=f"sweep {spec.name or spec.experiment}", unit="run",
               disable=not progress, dynamic_ncols=True)

    def on_result(payload: dict[str, Any]) -> None:
        result = payload["result"] if payload.get("stored") else _store(out, payload)
        counts["ok" if result["status"] == "ok" else "error"] += 1
        if result["status"] != "ok":
            bar.write(f"run {result['key']} {result['params']} seed {result['seed']}: {result['error']}")
        bar.set_postfix(ok=counts["ok"], err=counts["error"], refresh=False)
        bar.update(1)

    tasks = [r.task(spec.timeout_s if timeout_s is None else timeout_s, spec.exclude_files) for r in todo]
    try:
        if tasks and backend == "ray":
            _run_ray(tasks, workers, address, ship_code, on_result)
        elif tasks:
            _run_pool(tasks, workers, out, on_result)
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    with open(out / "sweep_log.jsonl", "a") as fh:  # one line per invocation: what ran where
        fh.write(json.dumps(to_jsonable({
            "date": _now(), "backend": backend, "workers": workers, "address": address, "total": len(runs),
            "skipped": skipped, "executed": counts["ok"] + counts["error"], "ok": counts["ok"],
            "errors": counts["error"], "wall_time_s": wall, "argv": sys.argv, "host": socket.gethostname(),
        })) + "\n")
    csv_path = aggregate(out) if aggregate_after else None
    return SweepSummary(len(runs), skipped, counts["ok"] + counts["error"], counts["ok"], counts["error"],
                        backend, time.perf_counter() - t0, csv_path)


# --------------------------------------------------------------------------------------- aggregation


def flatten_metrics(metrics: Any, prefix: str = "") -> dict[str, Any]:
    """Scalar leaves of a nested metrics dict as ``{"a.b": value}``; lists are skipped."""
    flat: dict[str, Any] = {}
    if not isinstance(metrics, dict):
        return flat
    for k, v in metrics.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            flat.update(flatten_metrics(v, name + "."))
        elif v is None or isinstance(v, (bool, int, float, str)):
            flat[name] = v
    return flat


def fell_metric(metrics: Any) -> str | None:
    """Name of the metric that says the robot fell: ``fell``, else the first nested ``<...>.fell``."""
    flat = flatten_metrics(metrics)
    if "fell" in flat:
        return "fell"
    return next((k for k in flat if k.rsplit(".", 1)[-1] == "fell"), None)


def success(result: dict[str, Any] | None) -> bool:
    """A run succeeded when it finished (status ok) and, if it reports ``fell`` (at any nesting level, e.g.
    ``run.fell``), did not fall."""
    if not result or result.get("status") != "ok":
        return False
    name = fell_metric(result.get("metrics"))
    return name is None or not bool(flatten_metrics(result.get("metrics"))[name])


def _hashable(value: Any) -> Any:
    return tuple(_hashable(v) for v in value) if isinstance(value, list) else value


def load_rows(out: Path) -> tuple[list[str], list[dict[str, Any]]]:
    """The swept parameter names and one row per run of the manifest (``status: pending`` if not run)."""
    out = Path(out)
    manifest = json.loads((out / MANIFEST_FILE).read_text())
    swept = list(manifest["swept"])
    rows = []
    for run in manifest["runs"]:
        result = read_result(out, run["key"])
        params = {k: _hashable(v) for k, v in run["params"].items()}
        row: dict[str, Any] = {"key": run["key"], "seed": run["seed"], **params}
        row["status"] = result.get("status", "error") if result else "pending"
        row["success"] = success(result) if result else None
        row["wall_time_s"] = result.get("wall_time_s") if result else None
        error = (result or {}).get("error") or ""
        row["error"] = error.splitlines()[0][:200] if error else ""
        for name, value in flatten_metrics((result or {}).get("metrics")).items():
            row[name if name not in row else f"metric.{name}"] = value
        rows.append(row)
    return swept, rows


def write_csv(path: Path, rows: list[dict[str, Any]]) -> Path:
    columns: list[str] = []
    for row in rows:
        columns += [c for c in row if c not in columns]
    fd, tmp = tempfile.mkstemp(dir=Path(path).parent, prefix=".sweep.", suffix=".tmp")
    with os.fdopen(fd, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns, restval="")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if v is None else v) for k, v in row.items()})
    os.replace(tmp, path)
    return Path(path)


def bootstrap_ci(values: Sequence[float], level: float = 0.95, resamples: int = 2000,
                 seed: int = 0) -> tuple[float, float, float]:
    """Mean and percentile-bootstrap confidence interval of the mean (NaN interval for < 2 values)."""
    x = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=float)
    if x.size == 0:
        return math.nan, math.nan, math.nan
    if x.size == 1:
        return float(x[0]), math.nan, math.nan
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(resamples, x.size))].mean(axis=1)
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(means, [alpha, 1.0 - alpha])
    return float(x.mean()), float(lo), float(hi)


def wilson_ci(successes: int, n: int, level: float = 0.95) -> tuple[float, float, float]:
    """Rate and Wilson score interval for ``successes`` out of ``n`` (NaN for n = 0)."""
    if n == 0:
        return math.nan, math.nan, math.nan
    from scipy.stats import norm

    z = float(norm.ppf(0.5 + level / 2.0))
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return p, max(0.0, centre - half), min(1.0, centre + half)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _metric_kinds(rows: list[dict[str, Any]], exclude: set[str]) -> dict[str, str]:
    """Plottable metric columns: ``"rate"`` for booleans, ``"mean"`` for numbers; metrics with the same value
    in every finished run are left out of the plots (they stay in the CSV)."""
    kinds: dict[str, str] = {}
    seen: dict[str, set] = {}
    for row in rows:
        if row["status"] != "ok":
            continue
        for k, v in row.items():
            if k in exclude or v is None:
                continue
            kind = "rate" if isinstance(v, bool) else "mean" if _is_number(v) else "other"
            if kinds.get(k, kind) != kind:
                kind = "other"
            kinds[k] = kind
            if len(seen.setdefault(k, set())) < 2:
                seen[k].add(v)
    return {k: v for k, v in kinds.items() if v != "other" and len(seen[k]) > 1}


def looks_logarithmic(values: Sequence[float]) -> bool:
    """Whether grid values are spaced more evenly in log than in linear scale (e.g. 0.02, 0.2, 2)."""
    v = np.unique(np.asarray(values, dtype=float))
    if v.size < 3 or v[0] <= 0 or v[-1] / v[0] < 4:
        return False
    lin, log = np.diff(v), np.diff(np.log(v))
    return bool(np.std(log) / np.mean(log) < np.std(lin) / np.mean(lin))


def _group_positions(values: list[Any], max_levels: int = 12, log: bool | None = None
                     ) -> tuple[list[Any], list[int], bool, list[str]]:
    """Levels of a parameter (binned into quantiles when continuous with many values), each row's level index,
    whether the axis is logarithmic (``None``: guessed from the values), and tick labels."""
    numeric = all(_is_number(v) for v in values)
    uniq = sorted(set(values), key=lambda v: (str(type(v)), v) if not numeric else v)
    if not numeric:
        labels = [str(u) for u in uniq]
        return list(range(len(uniq))), [uniq.index(v) for v in values], False, labels
    arr = np.asarray(values, dtype=float)
    log = looks_logarithmic(uniq) if log is None else bool(log and arr.min() > 0)
    if len(uniq) <= max_levels:
        return [float(u) for u in uniq], [uniq.index(v) for v in values], log, [f"{u:g}" for u in uniq]
    nbins = min(8, len(uniq) // 2)
    t = np.log(arr) if log else arr
    edges = np.quantile(t, np.linspace(0, 1, nbins + 1))
    idx = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, nbins - 1)
    centres = []
    for b in range(nbins):
        sel = t[idx == b]
        c = float(np.median(sel)) if sel.size else float("nan")
        centres.append(float(np.exp(c)) if log else c)
    return centres, [int(i) for i in idx], log, [f"{c:.3g}" for c in centres]


def plot_parameter(param: str, swept: list[str], rows: list[dict[str, Any]], kinds: dict[str, str],
                   path: Path, log: bool | None = None) -> Path:
    """Success rate and every scalar metric against ``param`` (mean over the other parameters and seeds, or
    one line per value of another swept parameter with few values), with 95 % confidence intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    done = [r for r in rows if r["status"] != "pending"]
    xs, level_of, log, labels = _group_positions([r[param] for r in done], log=log)
    hue = next((p for p in swept if p != param and 1 < len({r[p] for r in done}) <= 5), None)
    hue_values = sorted({r[hue] for r in done}, key=str) if hue else [None]
    panels = [("success rate", "rate")] + sorted(kinds.items())
    ncols = min(3, len(panels))
    nrows = math.ceil(len(panels) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.6 * ncols, 3.4 * nrows), squeeze=False,
                             layout="constrained")
    categorical = not all(_is_number(x) for x in xs) or labels and not _is_number(done[0][param])
    for ax, (metric, kind) in zip(axes.flat, panels):
        for j, hv in enumerate(hue_values):
            centre, lo, hi, pos = [], [], [], []
            for li, x in enumerate(xs):
                sel = [r for r, lv in zip(done, level_of) if lv == li and (hue is None or r[hue] == hv)]
                if metric == "success rate":
                    est = wilson_ci(sum(bool(r["success"]) for r in sel), len(sel))
                else:
                    vals = [r.get(metric) for r in sel if r["status"] == "ok" and r.get(metric) is not None]
                    if kind == "rate":
                        est = wilson_ci(sum(bool(v) for v in vals), len(vals))
                    else:
                        est = bootstrap_ci([float(v) for v in vals])
                if np.isfinite(est[0]):
                    shift = 0.0
                    if len(hue_values) > 1:
                        shift = (j - (len(hue_values) - 1) / 2) * 0.04
                    px = li + shift * 2 if categorical else (x * (1 + shift) if log else x)
                    pos.append(px)
                    centre.append(est[0])
                    lo.append(max(0.0, est[0] - est[1]) if np.isfinite(est[1]) else 0.0)
                    hi.append(max(0.0, est[2] - est[0]) if np.isfinite(est[2]) else 0.0)
            label = f"{hue}={hv}" if hue else None
            ax.errorbar(pos, centre, yerr=[lo, hi], marker="o", capsize=3, label=label)
        ax.set_title(metric + (" (Wilson 95 %)" if kind == "rate" else " (mean, bootstrap 95 %)"), fontsize=9)
        ax.set_xlabel(param)
        if categorical:
            ax.set_xticks(range(len(xs)), labels)
        elif log:
            ax.set_xscale("log")
            ax.set_xticks(xs, labels)
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        if kind == "rate":
            ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
        if hue and ax is axes.flat[0]:
            ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    others = [p for p in swept if p not in (param, hue)]
    fig.suptitle(f"{len(done)} runs; averaged over seeds" + (f" and {', '.join(others)}" if others else ""),
                 fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_summary(rows: list[dict[str, Any]], kinds: dict[str, str], path: Path) -> Path:
    """For a sweep over seeds only: the distribution of every numeric metric over the finished runs, with the
    mean and its bootstrap 95 % interval; success and boolean rates with Wilson intervals in the titles."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    done = [r for r in rows if r["status"] != "pending"]
    ok = [r for r in done if r["status"] == "ok"]
    rate, lo, hi = wilson_ci(sum(bool(r["success"]) for r in done), len(done))
    panels = sorted(kinds.items())
    ncols = max(1, min(3, len(panels)))
    nrows = max(1, math.ceil(len(panels) / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.6 * ncols, 3.4 * nrows), squeeze=False,
                             layout="constrained")
    for ax, (metric, kind) in zip(axes.flat, panels):
        vals = [r[metric] for r in ok if r.get(metric) is not None]
        if kind == "rate":
            p, plo, phi = wilson_ci(sum(bool(v) for v in vals), len(vals))
            ax.bar([0, 1], [len(vals) - sum(bool(v) for v in vals), sum(bool(v) for v in vals)])
            ax.set_xticks([0, 1], ["false", "true"])
            ax.set_title(f"{metric}: rate {p:.2f} [{plo:.2f}, {phi:.2f}]", fontsize=9)
        else:
            mean, mlo, mhi = bootstrap_ci([float(v) for v in vals])
            ax.hist(vals, bins=min(20, max(3, len(vals) // 2)), color="0.7")
            ax.axvline(mean, color="C0")
            if np.isfinite(mlo):
                ax.axvspan(mlo, mhi, color="C0", alpha=0.25)
            ax.set_title(f"{metric}: mean {mean:.4g} [{mlo:.4g}, {mhi:.4g}]", fontsize=9)
        ax.set_ylabel("runs")
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    fig.suptitle(f"{len(done)} runs, success rate {rate:.2f} (Wilson 95 % [{lo:.2f}, {hi:.2f}])", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def aggregate(out: Path) -> Path:
    """Write ``OUT/sweep.csv`` and ``OUT/sweep_<param>.png`` (``OUT/sweep_summary.png`` when only seeds vary)
    from the manifest and the stored results."""
    out = Path(out)
    swept, rows = load_rows(out)
    manifest = json.loads((out / MANIFEST_FILE).read_text())
    scales = manifest.get("log_scale", {})
    csv_path = write_csv(out / CSV_FILE, rows)
    exclude = {"key", "seed", "status", "success", "error", "wall_time_s", *swept}
    kinds = _metric_kinds(rows, exclude)
    if manifest.get("metrics"):
        kinds = {k: v for k, v in kinds.items() if k in manifest["metrics"]}
    if any(r["status"] != "pending" for r in rows):
        varied = [p for p in swept if len({r[p] for r in rows}) > 1]
        for param in varied:
            target = out / f"sweep_{_safe(param)}.png"
            plot_parameter(param, swept, rows, kinds, target, log=scales.get(param))
        if not varied:
            plot_summary(rows, kinds, out / "sweep_summary.png")
    return csv_path


# ---------------------------------------------------------------------------------------------- CLI


def _raise_interrupt(signum, frame):  # pragma: no cover - exercised through a subprocess in the tests
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m srbd.experiments.sweep",
                                     description=__doc__.strip().split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=__doc__.split("\n\n", 1)[1])
    parser.add_argument("spec", nargs="?", help="SPEC file (YAML/JSON), or the name of one in specs/")
    parser.add_argument("--out", type=Path, default=None,
                        help="output directory (default results/sweeps/<spec name>)")
    parser.add_argument("--address", default=None, help="Ray cluster address (e.g. HEAD:6379 or auto)")
    parser.add_argument("--workers", type=int, default=None, help="local workers (default: CPU count)")
    parser.add_argument("--backend", choices=BACKENDS, default="auto",
                        help="auto: Ray if installed, else a process pool")
    parser.add_argument("--retry-failed", action="store_true", help="re-run runs recorded with status error")
    parser.add_argument("--max-runs", type=int, default=None, help="execute at most this many runs now")
    parser.add_argument("--quick", action=argparse.BooleanOptionalAction, default=None,
                        help="override the spec's 'quick' (changes the run keys)")
    parser.add_argument("--ship-code", action="store_true",
                        help="Ray: upload this repository's packages to the workers (runtime_env py_modules)")
    parser.add_argument("--timeout", type=float, default=None, metavar="S",
                        help="per-run time limit in seconds (overrides the spec's timeout_s)")
    parser.add_argument("--dry-run", action="store_true", help="list the resolved runs and exit")
    parser.add_argument("--aggregate-only", type=Path, default=None, metavar="OUT",
                        help="only rewrite OUT/sweep.csv and the plots from stored results")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    if args.aggregate_only is not None:
        print(aggregate(args.aggregate_only))
        return 0
    if args.spec is None:
        parser.error("SPEC is required (or --aggregate-only OUT)")
    try:
        spec = load_spec(args.spec)
        runs = expand(spec, quick=args.quick)  # validates every config before anything runs
    except (OSError, ValueError, ModuleNotFoundError) as exc:
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
    if args.dry_run:
        for r in runs:
            print(r.key, f"seed={r.seed}", " ".join(f"{k}={v}" for k, v in r.params))
        return 0
    out = args.out if args.out is not None else RESULTS_ROOT / "sweeps" / spec.name
    previous = signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        summary = run_sweep(spec, out, workers=args.workers, address=args.address, backend=args.backend,
                            retry_failed=args.retry_failed, max_runs=args.max_runs, quick=args.quick,
                            ship_code=args.ship_code, progress=not args.no_progress, timeout_s=args.timeout)
    except KeyboardInterrupt:
        print(f"interrupted; finished runs are stored in {out}/runs, re-run the same command to continue",
              file=sys.stderr)
        return 130
    except (ValueError, RuntimeError) as exc:  # bad option combination, output directory in use
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
    finally:
        signal.signal(signal.SIGTERM, previous)
    print(f"{summary.total} runs: {summary.skipped} already done, {summary.executed} executed "
          f"({summary.ok} ok, {summary.errors} errors) on {summary.backend} in {summary.wall_time_s:.1f} s; "
          f"table {summary.csv}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
