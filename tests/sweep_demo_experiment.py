"""A tiny experiment for the sweep tests (follows srbd.experiments.common; not a real study).

``run`` sleeps ``sleep`` seconds, optionally does ``work`` rounds of single-threaded numpy linear algebra
(CPU-bound, for speedup measurements), raises for ``x == fail_at``, kills its own process with
``os._exit(3)`` for ``x == crash_at``, appends one line per finished run to ``log`` (if set) and returns
metrics derived analytically from ``x`` and the seed, so a test can recompute them.
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path

import numpy as np

from srbd.experiments.common import experiment_main


@dataclasses.dataclass(frozen=True)
class Config:
    x: float = 1.0
    label: str = "a"
    sleep: float = 0.0
    work: int = 0
    fail_at: float | None = None
    crash_at: float | None = None
    log: str = ""

    def __post_init__(self):
        if self.sleep < 0 or self.work < 0:
            raise ValueError("sleep and work must be >= 0")

    @classmethod
    def quick(cls):
        return cls(sleep=0.0, work=0)


def expected_metrics(config: Config, seed: int) -> dict:
    """The metrics ``run`` returns, computed independently of it (test oracle)."""
    noise = float(np.random.default_rng(seed).normal())
    return {"value": config.x ** 2 + 0.1 * noise, "fell": bool(noise > 1.0), "nested": {"half": config.x / 2}}


def run(config: Config, out: Path, seed: int, progress: bool = True) -> dict:
    if config.crash_at is not None and config.x == config.crash_at:
        os._exit(3)
    if config.fail_at is not None and config.x == config.fail_at:
        raise ValueError(f"demo failure at x={config.x}")
    cpu0 = time.process_time()
    time.sleep(config.sleep)
    rng = np.random.default_rng(seed)
    noise = float(rng.normal())
    checksum = 0.0
    a = np.random.default_rng(1).normal(size=(120, 120))
    for _ in range(config.work):
        checksum += float(np.linalg.eigvalsh(a @ a.T)[-1])
    (out / "sweep_demo_experiment.txt").write_text(f"x={config.x} seed={seed}\n")
    if config.log:
        with open(config.log, "a") as fh:
            fh.write(f"{config.x} {config.label} {seed} {os.getpid()} {time.time()}\n")
    return {"value": config.x ** 2 + 0.1 * noise, "fell": bool(noise > 1.0), "nested": {"half": config.x / 2},
            "series": [1.0, 2.0], "checksum": checksum, "pid": os.getpid(),
            "omp_threads": os.environ.get("OMP_NUM_THREADS", "unset"),
            "cpu_time_s": time.process_time() - cpu0}


def main(argv=None):
    return experiment_main("sweep_demo_experiment", Config, run, argv, doc=__doc__)


if __name__ == "__main__":
    main()
