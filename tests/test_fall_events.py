"""The fall-event classification on synthetic runs whose events are placed by hand."""

import json

import numpy as np
import pytest

from srbd.fall_events import (
    EventRules,
    classify,
    failure_streak_times,
    main,
    run_events,
    run_terrain,
    straddles,
    unloaded_stance_times,
)


def _touchdowns(n=16, period=0.33, width=0.2):
    """Alternating footholds along +x, ``width`` apart across, one every ``period`` s from t = 1."""
    rows = []
    for k in range(n):
        foot = "right" if k % 2 == 0 else "left"
        y = width / 2 if foot == "left" else -width / 2
        rows.append([1.0 + k * period, foot, 0.15 * k, y, 0.0, 0.15 * k, y, 0.0, True, True])
    return rows


def _with_events():
    rows = _touchdowns()
    # touchdown 4 (t = 2.32) late: every later touchdown 0.17 s later
    for row in rows[4:]:
        row[0] += 0.17
    rows[7][3] = rows[6][3] + 0.65 * (1 if rows[7][1] == "left" else -1)  # wide: |dy| = 0.65
    rows[8][3] = rows[7][3] - 0.03 * (1 if rows[8][1] == "left" else -1)  # crossed: 3 cm past the other
    rows[10][8] = False  # on a cell the map did not call steppable
    return rows


def _log(fail_from=3.0, n_fail=4):
    t = np.arange(0.0, 6.0, 0.0005)
    solved = (np.arange(len(t)) % 40 == 0).astype(float)  # a solve every 20 ms
    ok = np.ones_like(t)
    ok[(t >= fail_from) & (t < fail_from + 0.02 * n_fail - 1e-9)] = 0.0
    return {"t": t, "mpc_solved": solved, "mpc_ok": ok}


def test_failure_streak_times_marks_the_streak_th_consecutive_failure():
    t = np.arange(10) * 0.02
    ok = np.array([1, 0, 0, 0, 0, 1, 0, 0, 1, 0], float)
    assert failure_streak_times(t, np.ones(10), ok, 3) == [pytest.approx(0.06)]
    assert failure_streak_times(t, np.ones(10), ok, 2) == [pytest.approx(0.04), pytest.approx(0.14)]
    assert failure_streak_times(t, np.zeros(10), ok, 1) == []  # no solve, no failure


def _stance_log(unloaded=((2, 0.06, 0.08),), period=0.33, n=10, dt=0.0005):
    """Alternating single stances (left first) of ``period`` s from t = 0 with the stance foot loaded to
    300 N and the swing foot at 0; ``unloaded``: (stance index, start s into it, length s) at 10 N."""
    t = np.arange(0.0, n * period, dt)
    k = np.minimum((t / period).astype(int), n - 1)
    mode = np.where(k % 2 == 0, 1.0, -1.0)
    force = np.zeros((len(t), 2, 3))
    force[k % 2 == 0, 0, 2] = 300.0
    force[k % 2 == 1, 1, 2] = 300.0
    for i, start, length in unloaded:
        sel = (k == i) & (t >= i * period + start) & (t < i * period + start + length)
        force[sel, 0 if i % 2 == 0 else 1, 2] = 10.0
    return {"t": t, "mode": mode, "force": force, "mpc_solved": np.zeros_like(t), "mpc_ok": np.ones_like(t)}


def test_unloaded_stance_is_a_stance_whose_foot_loses_its_load_past_the_grace_time():
    log = _stance_log(((2, 0.06, 0.08), (5, 0.10, 0.03), (7, 0.0, 0.045), (8, 0.0, 0.10)))
    times = unloaded_stance_times(log["t"], log["mode"], log["force"][:, :, 2])
    # stance 2: 80 ms unloaded; stance 5: 30 ms (too short); stance 7: unloaded only in its grace time;
    # stance 8: 100 ms from touchdown, 50 ms of it past the grace time
    assert times == [pytest.approx(2 * 0.33), pytest.approx(8 * 0.33)]
    assert unloaded_stance_times(log["t"], log["mode"], log["force"][:, :, 2],
                                 EventRules(unloaded_time=0.025)) == pytest.approx([0.66, 1.65, 2.64])
    # double support (mode 0) is never a stance; the swing foot's zero force is not the stance foot's
    assert unloaded_stance_times(log["t"], np.zeros_like(log["t"]), log["force"][:, :, 2]) == []
    fell = {"fell": True, "time_to_fall_s": 3.3, "duration_s": 3.3, "touchdown_log": _touchdowns(2)}
    assert run_events(fell, log, window=3.0)["unloaded_stance"] == pytest.approx(0.66)
    assert run_events(fell, log, window=1.0)["unloaded_stance"] == pytest.approx(2.64)  # stance 8 only
    assert "unloaded_stance" not in run_events(fell, log, window=0.5)


def test_run_events_finds_each_placed_event_and_respects_the_window():
    rows = _with_events()
    fell = {"fell": True, "time_to_fall_s": 6.0, "duration_s": 6.0, "touchdown_log": rows}
    events = run_events(fell, _log(), window=5.0)
    assert events == {"late_touchdown": pytest.approx(rows[4][0]), "wide_step": pytest.approx(rows[7][0]),
                      "crossed_step": pytest.approx(rows[8][0]), "mpc_failure_streak": pytest.approx(3.04),
                      "unsteppable_foothold": pytest.approx(rows[10][0])}
    assert list(events) == sorted(events, key=events.get)  # in time order
    # a window starting after the late touchdown and the streak drops both
    later = run_events(fell, _log(), window=6.0 - 3.2)
    assert set(later) == {"wide_step", "crossed_step", "unsteppable_foothold"}
    # without the log there is no streak; a stricter rule for "wide" drops the wide step
    assert "mpc_failure_streak" not in run_events(fell, None)
    assert "wide_step" not in run_events(fell, None, rules=EventRules(wide=0.7))
    # a run that walks: the last window s (the same exposure)
    walked = dict(fell, fell=False, time_to_fall_s=None)
    assert run_events(walked, _log(), window=1.0) == {}
    assert "late_touchdown" in run_events(walked, _log(), window=np.inf)


def test_classify_summarizes_falls_and_walks_and_skips_unfinished_runs(tmp_path, capsys):
    def write(name, metrics, log=None):
        d = tmp_path / name
        d.mkdir()
        (d / "walk.json").write_text(json.dumps({"metrics": metrics}))
        if log is not None:
            (d / "log").mkdir()
            np.savez(d / "log" / "chunk_000000.npz", **log)
        return d

    rows = _with_events()
    a = write("a", {"fell": True, "time_to_fall_s": 6.0, "duration_s": 6.0, "touchdown_log": rows}, _log())
    b = write("b", {"fell": False, "time_to_fall_s": None, "duration_s": 6.0, "touchdown_log": _touchdowns()},
              _log(fail_from=5.5))
    unfinished = tmp_path / "c"
    unfinished.mkdir()
    out = tmp_path / "events.json"
    result = main([str(a), str(b), str(unfinished), "--out", str(out)])
    assert result["falls"] == 1 and result["walks"] == 1 and result["skipped"] == [str(unfinished)]
    assert result["first_event_of_falls"] == {"late_touchdown": 1}
    assert result["falls_with_event"]["unsteppable_foothold"] == 1
    assert result["walks_with_event"] == {"mpc_failure_streak": 1}  # run b's streak at 5.54 s
    assert json.loads(out.read_text())["runs"][str(a)]["events"]["wide_step"] == pytest.approx(rows[7][0])
    assert "1 falls, 1 runs that walk" in capsys.readouterr().out
    with pytest.raises(FileNotFoundError, match="no walk.json"):
        classify([unfinished])
    with pytest.raises(ValueError, match="EventRules"):
        EventRules(streak=0)


def test_straddle_is_a_hole_between_consecutive_feet_on_the_run_terrain(tmp_path):
    from sim.terrain import Terrain

    # one 25 cm hole at (2, 0), 5 cm deep; the walkway at z = 0
    hole = Terrain.potholes(holes=[(2.0, 0.0, 0.25, 0.25)])
    assert straddles(hole, (2.0, 0.2), (2.05, -0.2))  # one foot each side of the hole
    assert not straddles(hole, (2.0, 0.2), (2.05, 0.15))  # both on its left
    assert not straddles(hole, (1.5, 0.07), (1.6, -0.07))  # before it
    # feet 1.5 cm past two rims of a corner: the corner between them is within a foot's width of both
    assert not straddles(hole, (2.14, 0.10), (2.10, 0.14))
    assert straddles(hole, (2.14, 0.10), (2.10, 0.14), EventRules(foot_clearance=0.0))
    assert not straddles(hole, (2.0, 0.15), (2.0, -0.15), EventRules(straddle_depth=0.06))  # deeper than it
    # a step up lies between its feet too, but no lower than the lower foot: not a straddle
    assert not straddles(Terrain.steps(), (0.9, 0.1), (1.3, -0.1))
    rows = _touchdowns()
    rows[6][2:4] = [2.0, -0.2]
    rows[7][2:4] = [2.05, 0.2]
    fell = {"fell": True, "time_to_fall_s": 6.0, "duration_s": 6.0, "touchdown_log": rows}
    assert run_events(fell, None, terrain=hole) == {"straddle": pytest.approx(rows[7][0])}
    assert run_events(fell, None) == {}  # no terrain, no straddle
    # classify rebuilds the terrain from the run's config; a run without one gets none
    d = tmp_path / "run"
    d.mkdir()
    seeded = run_terrain({"terrain": "potholes", "terrain_seed": 3})
    rng = np.random.default_rng(3)
    hx, hy = rng.uniform(1.0, 11.0, 6)[0], rng.uniform(-0.3, 0.3, 6)[0]
    assert seeded.height(hx, hy) == pytest.approx(-0.05) and run_terrain({}) is None
    rows[6][2:4], rows[7][2:4] = [hx, hy - 0.2], [hx + 0.05, hy + 0.2]
    (d / "walk.json").write_text(json.dumps({"config": {"terrain": "potholes", "terrain_seed": 3},
                                             "metrics": fell}))
    assert classify([d])["runs"][str(d)]["events"] == {"straddle": pytest.approx(rows[7][0])}
