"""Closed-loop walking of the full controller stack (MPC + OSC) on flat ground in PyBullet (issue 11).

Oracle: the simulator's CoM trajectory (``sim.srbd_state``, recorded per tick), independent of the
controller's own plan: distance walked over the time walked against the commanded speed, lateral drift
from the position at the take-over, and the sim's fall detector (pelvis tilt / height).
"""

import numpy as np
import pytest

from srbd.closed_loop import BEST_STACK, WALK_STACK, simulate, stack_config


def _walk(speed: float, duration: float, overrides: str = BEST_STACK) -> dict:
    cfg = stack_config(overrides, speed=speed)
    result, _, sim = simulate(cfg, duration)
    sim.close()
    x, t = result.log["x"], result.log["t"]
    i0 = int(np.argmax(t >= cfg.start_time))
    walked = (result.fall_time if result.fell else result.duration_s) - cfg.start_time
    return {
        "fell": result.fell, "reason": result.fall_reason, "steps": result.steps, "walked": walked,
        "speed": (x[-1, 0] - x[i0, 0]) / walked, "drift": x[-1, 1] - x[i0, 1],
        "yaw": float(np.max(np.abs(x[i0:, 5]))), "mpc_failures": result.mpc_failures,
    }


def test_walk_short_makes_progress():
    """2.6 s (1.5 s of MPC walking at 0.5 m/s): no fall, steps taken, moving forward near the command."""
    m = _walk(0.5, 2.6)
    assert not m["fell"], m
    assert m["steps"] >= 3, m
    assert 0.25 < m["speed"] < 0.75, m
    assert abs(m["drift"]) < 0.15, m


@pytest.mark.slow
@pytest.mark.parametrize("speed,duration,overrides", [(0.5, 30.0, BEST_STACK), (0.0, 15.0, BEST_STACK),
                                                      (1.0, 30.0, WALK_STACK), (0.5, 15.0, WALK_STACK)])
def test_walk_flat(speed, duration, overrides):
    """The issue-11 target: 30 s at 0.5 m/s (BEST_STACK; 15 s stepping in place) and 30 s at 1.0 m/s
    (WALK_STACK) without a fall, mean speed within 0.1 m/s of the command, bounded lateral drift and
    heading."""
    m = _walk(speed, duration, overrides)
    assert not m["fell"], m
    assert m["steps"] >= int(0.9 * (duration - 1.1) / 0.35), m
    assert abs(m["speed"] - speed) < 0.1, m
    assert abs(m["drift"]) < 0.5, m
    assert m["yaw"] < 0.2, m
    assert m["mpc_failures"] == 0, m
