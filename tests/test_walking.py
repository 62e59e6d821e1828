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


@pytest.mark.slow
def test_held_offsets_make_each_stances_first_plan_its_own():
    """``offset_at_switch``: with the residual extrapolated at the old stance's last sample ("last_sample")
    the first MPC solve of a stance costs several times the next one and sends the swing foot behind the
    stance foot; with the last within-stance offset held ("hold"), or the same foot's first within-stance
    offset a stride earlier ("stride"), the first plan costs about what the next one does and steps ahead,
    as the next one does. Oracle: the stance's next solve, 20 ms later. (Without
    perception the default's first plan is consistent too: ratio 1.05 over these 5 s.)"""
    from srbd.closed_loop import WALK_RESIDUALS, tracking_metrics
    from srbd.stack import MODE_CODE

    out = {}
    for mode in ("last_sample", "hold", "stride"):
        overrides = f"{WALK_STACK},{WALK_RESIDUALS},offset_at_switch={mode}"
        cfg = stack_config(overrides, speed=0.5, residuals=True, perception=True)  # as the walk experiment
        result, _, sim = simulate(cfg, 5.0)
        sim.close()
        assert not result.fell
        L = result.log
        ticks = np.flatnonzero((L["mpc_solved"] > 0) & (L["t"] >= cfg.start_time + 0.5))
        ahead = {"first": [], "next": []}
        for a, b, c in zip(ticks[:-2], ticks[1:-1], ticks[2:]):  # consecutive solves
            stance = L["mode"][b]
            # b: a stance's first solve after single stance, c: its next one
            if stance != 0 and L["mode"][a] not in (stance, 0) and L["mode"][c] == stance:
                foot = 0 if stance == MODE_CODE["left"] else 1
                for key, k in (("first", b), ("next", c)):
                    ahead[key].append(L["swing_target"][k, 0] - L["foot"][k, foot, 0])
        out[mode] = (tracking_metrics(result, cfg.start_time)["mpc_switch_cost_ratio_median"],
                     np.median(ahead["first"]), np.median(ahead["next"]))
    ratio, first, following = out["last_sample"]
    assert ratio > 5 and first < 0 < following, out  # the oracle can fail: the accident is there
    for mode in ("hold", "stride"):
        ratio, first, following = out[mode]
        assert ratio < 2 and first > 0.1 and abs(first - following) < 0.05, out
