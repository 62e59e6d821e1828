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


def test_zero_double_support_switches_straight_to_the_other_foot():
    sch = StepSchedule(single_support=0.3, double_support=0.0, start_time=0.1)
    fsm = StanceFSM(sch, FsmConfig(use_contact=False))
    modes = dict(_run(fsm, 0.8, lambda t, s: 0.0))
    assert modes[0.3995] == "left" and modes[0.4] == "right" and modes[0.7] == "left"
    assert "double" not in {m for t, m in modes.items() if t >= 0.1}


def test_plan_from_mpc_holds_the_interval_input():
    import numpy as np

    from ocp.osc_stance import plan_from_mpc

    class Sol:  # the fields of ocp.mpc.MpcSolution used
        knot_times = np.array([0.05, 0.1, 0.15])
        u = np.array([[1.0, 2.0, 300.0, 4.0, 5.0], [6.0, 7.0, 310.0, 9.0, 10.0], [0, 0, 320.0, 0, 0]])
        x = np.tile(np.arange(12.0), (3, 1))
        swing_target = np.array([0.1, -0.1, 0.0])
        touchdown_time = 0.12

    p = plan_from_mpc(Sol(), t_solve=1.0, t=1.07, stance="left", liftoff_time=0.9)
    assert np.allclose(p.force, [6.0, 7.0, 310.0]) and np.allclose(p.moment, [0.0, 9.0, 10.0])
    assert p.touchdown_time == pytest.approx(1.12) and np.allclose(p.swing_target, [0.1, -0.1, 0.0])
    assert p.com_height == 2.0 and np.allclose(p.pelvis_rpy, [3.0, 4.0, 5.0])
    assert plan_from_mpc(Sol(), 1.0, 1.0, "left").force[2] == 300.0
    assert plan_from_mpc(Sol(), 1.0, 2.0, "left").force[2] == 320.0
    assert plan_from_mpc(Sol(), 1.0, 1.07, "double").force is None
