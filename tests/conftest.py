"""Test-wide settings: headless plotting and quick notebooks."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
# Notebooks executed by nbmake inherit this and run their experiment in --quick mode.
os.environ.setdefault("SRBD_QUICK", "1")
