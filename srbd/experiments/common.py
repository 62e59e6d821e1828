"""Shared command-line and output plumbing for ``python -m srbd.experiments.<name>``.

Every experiment module defines

* ``Config``: a frozen dataclass of its parameters, with a classmethod ``quick()`` giving the reduced
  CI-sized configuration;
* ``run(config, out, seed) -> dict``: does the work, writes its figures into ``out`` and returns the
  metrics (JSON-serializable);
* ``main(argv=None)``: ``return experiment_main("<name>", Config, run, argv)``.

``experiment_main`` turns every ``Config`` field into a ``--field-name`` option, so a sweep or a user
can set any parameter without the experiment writing argparse code, and it always writes
``OUT/<name>.json`` with the metrics, the resolved config, the seed and the machine it ran on.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import importlib.metadata
import json
import os
import platform
import sys
import tempfile
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MPLBACKEND", "Agg")

RESULTS_ROOT = Path("results")


def to_jsonable(obj: Any) -> Any:
    """Convert numpy scalars/arrays, dataclasses and paths to plain JSON types (NaN/Inf -> None)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        value = float(obj)
        return value if np.isfinite(value) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_json(path: Path, obj: Any) -> Path:
    """Write ``obj`` as JSON atomically (temp file + rename): an interrupted run never leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as fh:
        json.dump(to_jsonable(obj), fh, indent=2, sort_keys=False)
        fh.write("\n")
    os.replace(tmp, path)
    return path


def machine_info() -> dict[str, Any]:
    """CPU, core count, Python and library versions, date: recorded with every result."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    versions = {}
    for dist in ("numpy", "scipy", "casadi", "pin", "pybullet", "clarabel", "osqp", "opencv-python-headless"):
        try:
            versions[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:  # an absent optional library is simply not listed
            continue
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "versions": versions,
        "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    }


def _field_type(cls: type, field: dataclasses.Field) -> Any:
    hints = typing.get_type_hints(cls)
    return hints.get(field.name, field.type)


def _parse_value(kind: Any, text: str) -> Any:
    origin = typing.get_origin(kind)
    if kind is bool:
        low = text.lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise argparse.ArgumentTypeError(f"expected a boolean, got {text!r}")
    if kind in (int, float, str):
        return kind(text)
    if origin is tuple or kind is tuple:
        args = typing.get_args(kind)
        inner = args[0] if args else float
        return tuple(inner(v) for v in text.split(",") if v != "")
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        args = [a for a in typing.get_args(kind) if a is not type(None)]
        if text.lower() in ("none", "null"):
            return None
        return _parse_value(args[0], text)
    if typing.get_origin(kind) is typing.Literal:
        choices = typing.get_args(kind)
        if text not in choices:
            raise argparse.ArgumentTypeError(f"expected one of {choices}, got {text!r}")
        return text
    return text


def config_from_overrides(config_cls: type, base: Any, overrides: dict[str, Any]) -> Any:
    """Return ``base`` with fields replaced; strings are parsed with the field's type. Unknown keys raise."""
    names = {f.name: f for f in dataclasses.fields(config_cls)}
    parsed = {}
    for key, value in overrides.items():
        key = key.replace("-", "_")
        if key not in names:
            raise ValueError(f"{config_cls.__qualname__} has no parameter {key!r}; known: {sorted(names)}")
        if isinstance(value, str):
            value = _parse_value(_field_type(config_cls, names[key]), value)
        elif isinstance(value, list):
            value = tuple(value)
        parsed[key] = value
    return dataclasses.replace(base, **parsed)


def build_parser(name: str, config_cls: type, doc: str | None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=f"python -m srbd.experiments.{name}",
        description=(doc or "").strip().split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--out", type=Path, default=None, help=f"output directory (default results/{name}/)")
    parser.add_argument("--quick", action="store_true", help="reduced run for CI and notebooks")
    parser.add_argument("--seed", type=int, default=0, help="seed for every random thing in the run")
    parser.add_argument("--no-progress", action="store_true", help="disable progress bars")
    group = parser.add_argument_group("experiment parameters (Config fields)")
    defaults = config_cls()
    for field in dataclasses.fields(config_cls):
        group.add_argument(
            "--" + field.name.replace("_", "-"),
            dest=f"cfg__{field.name}",
            type=str,
            default=None,
            help=f"{_field_type(config_cls, field)} (default {getattr(defaults, field.name)!r})",
        )
    return parser


def experiment_main(
    name: str,
    config_cls: type,
    run: Callable[..., dict[str, Any]],
    argv: list[str] | None = None,
    doc: str | None = None,
) -> dict[str, Any]:
    """Parse the command line, run the experiment, write ``OUT/<name>.json``; returns the record."""
    parser = build_parser(name, config_cls, doc)
    args = parser.parse_args(argv)
    overrides = {
        k[len("cfg__"):]: v for k, v in vars(args).items() if k.startswith("cfg__") and v is not None
    }
    base = config_cls.quick() if args.quick else config_cls()
    config = config_from_overrides(config_cls, base, overrides)
    out = args.out if args.out is not None else RESULTS_ROOT / name
    return run_experiment(name, run, config, out=out, seed=args.seed, quick=args.quick,
                          progress=not args.no_progress)


def run_experiment(
    name: str,
    run: Callable[..., dict[str, Any]],
    config: Any,
    out: Path,
    seed: int = 0,
    quick: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Run ``run(config, out, seed, progress=...)`` and save metrics, config and machine to JSON."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    started = _dt.datetime.now(_dt.UTC)
    metrics = run(config, out, seed, progress=progress)
    record = {
        "experiment": name,
        "seed": seed,
        "quick": quick,
        "config": config,
        "metrics": metrics,
        "wall_time_s": (_dt.datetime.now(_dt.UTC) - started).total_seconds(),
        "machine": machine_info(),
        "command": " ".join([Path(sys.executable).name, "-m", f"srbd.experiments.{name}", *sys.argv[1:]]),
    }
    write_json(out / f"{name}.json", record)
    return record
