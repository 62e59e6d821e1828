"""Test-wide settings (repo root, so they hold for tests/ and notebooks/ alike): headless, quick notebooks."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
# Notebooks executed by nbmake inherit this and run their experiment in --quick mode.
os.environ.setdefault("SRBD_QUICK", "1")
# Two shared cores: a threaded BLAS thrashes (lstsq at N=1000 ran 700x slower with 2 threads under load).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
