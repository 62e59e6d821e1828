"""Gait schedule: alternating single-stance modes of fixed duration, and the knot grid of one MPC horizon.

The horizon always holds ``n_modes`` stance modes of ``knots_per_mode`` intervals each; the knots stay
aligned with the mode switches, so the problem's sparsity pattern never changes. Mode 0 is the current stance:
it covers only the remaining ``mode_duration − phase`` (never less than ``min_remaining``), split into
``knots_per_mode`` equal intervals; the later modes are full length. Mode ``i`` stands on the foot of
``stance`` if ``i`` is even, on the other foot otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from srbd.params import STANCES, stance_index


def other_stance(stance: str) -> str:
    """"left" <-> "right"."""
    return STANCES[1 - stance_index(stance)]


@dataclass(frozen=True)
class GaitPlan:
    """Knot grid of one horizon (times in s from now).

    ``stances[i]``: stance foot of mode i (n_modes); ``mode_start[i]``: time mode i starts (mode 0: −phase);
    ``interval_mode[t]``: mode of interval t (T); ``h[t]``: duration of interval t (T);
    ``knot_times[t]``: time of knot x_{t+1}, i.e. the end of interval t (T).
    """

    stances: tuple[str, ...]
    mode_start: np.ndarray
    interval_mode: np.ndarray
    h: np.ndarray
    knot_times: np.ndarray
    phase: float

    @property
    def touchdown_time(self) -> float:
        """Time (s from now) at which the swing foot is planned to touch down (= start of mode 1)."""
        return float(self.mode_start[1]) if len(self.mode_start) > 1 else float(self.knot_times[-1])


@dataclass(frozen=True)
class GaitSchedule:
    """Alternating single stance: ``mode_duration`` (s), ``knots_per_mode`` intervals per mode, ``n_modes``
    modes in the horizon (the current one included), ``min_remaining`` (s) floor on the current mode's
    remaining time (a late touchdown keeps a short, non-degenerate first mode)."""

    mode_duration: float = 0.35
    knots_per_mode: int = 5
    n_modes: int = 2
    min_remaining: float = 0.01

    def __post_init__(self) -> None:
        if not (np.isfinite(self.mode_duration) and self.mode_duration > 0):
            raise ValueError(f"mode_duration must be positive (s), got {self.mode_duration}")
        if int(self.knots_per_mode) != self.knots_per_mode or self.knots_per_mode < 1:
            raise ValueError(f"knots_per_mode must be a positive integer, got {self.knots_per_mode}")
        if int(self.n_modes) != self.n_modes or self.n_modes < 2:
            raise ValueError(f"n_modes must be an integer >= 2 (current + next stance), got {self.n_modes}")
        if not (0 < self.min_remaining <= self.mode_duration):
            raise ValueError(f"min_remaining must be in (0, mode_duration], got {self.min_remaining}")

    @property
    def n_intervals(self) -> int:
        """T = n_modes · knots_per_mode."""
        return int(self.n_modes * self.knots_per_mode)

    @property
    def nominal_dt(self) -> float:
        """Interval length of a full mode (s)."""
        return self.mode_duration / self.knots_per_mode

    def plan(self, phase: float = 0.0, stance: str = "left") -> GaitPlan:
        """Knot grid for ``phase`` (s since the current stance's touchdown) on ``stance``."""
        stance_index(stance)
        phase = float(phase)
        if not np.isfinite(phase) or phase < 0:
            raise ValueError(f"phase must be a finite time >= 0 (s since touchdown), got {phase}")
        k, m = int(self.knots_per_mode), int(self.n_modes)
        remaining = max(self.mode_duration - phase, self.min_remaining)
        h = np.full(k * m, self.nominal_dt)
        h[:k] = remaining / k
        knot_times = np.cumsum(h)
        mode_start = np.concatenate([[-phase], remaining + self.mode_duration * np.arange(m - 1)])
        stances = tuple(stance if i % 2 == 0 else other_stance(stance) for i in range(m))
        interval_mode = np.repeat(np.arange(m), k)
        return GaitPlan(stances, mode_start, interval_mode, h, knot_times, phase)
