"""Stance FSM: scheduled, early, late and forced switches from synthetic contact forces (analytic times)."""

import pytest

from ocp.osc_stance import FsmConfig, StanceFSM, StepSchedule

DT = 0.0005


def _run(fsm, t_end, force_fn):
    modes = []
    t = 0.0
    while t <= t_end + 1e-12:
        swing = fsm.swing_foot()
        forces = {"left": 300.0, "right": 300.0}
        if swing is not None:
            forces[swing] = force_fn(t, swing)
        modes.append((t, fsm.update(t, forces)))
        t = round(t + DT, 10)
    return modes


def test_schedule_only_ignores_forces():
    sch = StepSchedule(single_support=0.3, double_support=0.1, start_time=0.2, first_stance="left")
    fsm = StanceFSM(sch, FsmConfig(use_contact=False))
    modes = dict(_run(fsm, 1.2, lambda t, s: 1000.0))  # a contact force all the time: still on schedule
    assert modes[0.1] == "double"
    assert modes[0.2] == "left" and modes[0.4995] == "left"
    assert modes[0.5] == "double" and modes[0.5995] == "double"
    assert modes[0.6] == "right" and modes[0.9] == "double" and modes[1.0] == "left"
    assert [e[1] for e in fsm.events] == ["liftoff", "scheduled", "liftoff", "scheduled", "liftoff"]
    assert fsm.steps == 2


def test_early_touchdown_switches_at_contact():
    sch = StepSchedule(single_support=0.3, double_support=0.1, start_time=0.2)
    fsm = StanceFSM(sch, FsmConfig(min_swing_fraction=0.5))
    # contact at 0.05 s (ignored: before half the swing) and from 0.44 s (early: planned 0.5 s)
    modes = dict(_run(fsm, 0.7, lambda t, s: 500.0 if (0.25 <= t < 0.26 or t >= 0.44) else 0.0))
    assert modes[0.26] == "left"
    assert modes[0.4395] == "left" and modes[0.44] == "double"
    assert fsm.events[1] == (0.44, "early", "right")
    assert modes[0.5395] == "double" and modes[0.54] == "right"  # double support measured from the switch


def test_late_and_forced_touchdown():
    sch = StepSchedule(single_support=0.3, double_support=0.1, start_time=0.2)
    fsm = StanceFSM(sch, FsmConfig(max_late=0.15))
    modes = dict(_run(fsm, 0.6, lambda t, s: 500.0 if t >= 0.55 else 0.0))
    assert modes[0.5495] == "left" and modes[0.55] == "double"
    assert fsm.events[1][1] == "late" and fsm.events[1][0] == pytest.approx(0.55)
    fsm = StanceFSM(sch, FsmConfig(max_late=0.15))
    modes = dict(_run(fsm, 0.7, lambda t, s: 0.0))
    assert modes[0.6495] == "left" and modes[0.65] == "double"
    assert fsm.events[1][1] == "forced"


def test_bad_schedule_rejected():
    with pytest.raises(ValueError):
        StepSchedule(single_support=0.0)
    with pytest.raises(ValueError):
        StepSchedule(first_stance="middle")
    with pytest.raises(ValueError):
        FsmConfig(min_swing_fraction=1.5)
