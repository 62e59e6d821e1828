"""The batch report on synthetic runs: hole passages on a hand-made terrain, lane shares of a known reference,
and the falls of two batches against an analytic Fisher test and exact McNemar test."""

import json

import numpy as np
import pytest

from sim.terrain import Terrain
from srbd.batch_report import (
    PassageRules,
    backward_steps,
    batch_summary,
    capture_margins,
    foothold_ground,
    ground_truth_footholds,
    hole_passages,
    lane_change_at,
    lane_moves,
    lane_shares,
    left_walkway,
    main,
    off_lane_onset,
    paired,
    stance_force_errors,
    unsteppable_footholds,
)
from srbd.experiments.walk import flat_under_foot, ground_under_foot


def _touchdowns(xs, ys, t0=1.0, period=0.33):
    return [[t0 + k * period, "right" if k % 2 == 0 else "left", x, y, 0.0, x, y, 0.0, True, True]
            for k, (x, y) in enumerate(zip(xs, ys))]


def test_potholes_record_their_holes_and_the_ground_is_the_boxes_alone():
    terrain = Terrain.potholes(seed=3)
    rng = np.random.default_rng(3)
    xs, ys = rng.uniform(1.0, 11.0, 6), rng.uniform(-0.3, 0.3, 6)
    np.testing.assert_allclose(terrain.holes, np.c_[xs - 0.125, xs + 0.125, ys - 0.125, ys + 0.125])
    assert np.allclose(terrain.height(xs, ys), -0.05)
    assert Terrain.flat().holes.shape == (0, 4)
    assert terrain.describe()["holes"] == terrain.holes.tolist()
    with pytest.raises(ValueError, match="holes"):
        Terrain(holes=[[1.0, 0.5, 0.0, 1.0]])


def test_hole_passages_tell_straddled_from_other_passages_and_the_fall_that_follows():
    # holes at x = 2 (on the path), x = 4 (on the left: the feet pass to its right), x = 9 (never reached)
    terrain = Terrain.potholes(holes=[(2.0, 0.0, 0.25, 0.25), (4.0, 0.3, 0.25, 0.25), (9.0, 0.0, 0.25, 0.25)])
    xs = np.arange(0.0, 5.01, 0.25)
    ys = np.where(np.arange(xs.size) % 2 == 0, -0.1, 0.1)
    i = int(np.argmin(np.abs(xs - 2.0)))
    ys[i], ys[i + 1] = -0.2, 0.2  # the feet either side of the first hole
    rows = _touchdowns(xs, ys)
    walks = hole_passages(terrain, rows, None)
    assert [p["hole"] for p in walks] == [0, 1]
    assert [p["straddled"] for p in walks] == [True, False]
    assert not any(p["fall_follows"] for p in walks)
    # the passage ends at its last foothold within 0.35 m of the centre along x
    last = max(r[0] for r in rows if abs(r[2] - 2.0) < 0.35)
    assert walks[0]["t"] == pytest.approx(last)
    fell = hole_passages(terrain, rows, last + 2.9)
    assert [p["fall_follows"] for p in fell] == [True, True]  # the second passage ends later, before it too
    assert [p["fall_follows"] for p in hole_passages(terrain, rows, last + 3.1)] == [False, True]
    narrow = hole_passages(terrain, rows, None, PassageRules(reach=0.1))
    assert [p["hole"] for p in narrow] == [0, 1]
    assert hole_passages(terrain, [], None) == []
    with pytest.raises(ValueError, match="PassageRules"):
        PassageRules(reach=0.0)


def test_lane_shares_of_a_reference_that_dwells_on_known_lanes():
    t = np.arange(0.0, 10.0, 0.001)
    y = np.full_like(t, 0.05)  # the start position is the origin of the offsets
    y[(t >= 3) & (t < 5)] = 0.05 + 0.3
    y[(t >= 5) & (t < 6)] = 0.05 - 0.45
    y[(t >= 6) & (t < 7)] = 0.05 + 0.2  # between lanes
    shares = lane_shares(t, y, 1.0, [0, 0.15, -0.15, 0.3, -0.3, 0.45, -0.45])
    assert shares == pytest.approx({"0": 5 / 9, "0.15": 0.0, "0.3": 2 / 9, "0.45": 1 / 9, "between": 1 / 9},
                                   abs=2e-3)
    with pytest.raises(ValueError, match="start time"):
        lane_shares(t, y, 11.0, [0])


def test_lane_change_at_tells_a_change_under_way_at_the_hole_from_one_finished_before():
    t = np.arange(0.0, 10.0, 0.001)
    com_x = 0.5 * t  # the CoM reaches x = 2 at t = 4 s
    ramp = np.clip((t - 3.0) / 1.5, 0.0, 1.0) * 0.3  # a 0.3 m lane change from 3.0 s to 4.5 s
    assert lane_change_at(t, com_x, ramp, 2.0) is True  # still moving in 3.5-4.0 s
    assert lane_change_at(t, com_x, ramp, 1.0) is False  # x = 1 at 2 s: before it began
    assert lane_change_at(t, com_x, ramp, 2.5) is False  # x = 2.5 at 5 s: over since 4.5 s
    assert lane_change_at(t, com_x, ramp, 2.5, window=0.6) is True  # 4.4-5.0 s holds its last 0.02 m
    assert lane_change_at(t, com_x, ramp, 2.5, window=0.6, tol=0.05) is False
    assert lane_change_at(t, com_x, ramp, 6.0) is None  # the CoM never gets there


def test_lane_moves_are_the_reference_path_between_rests():
    """A hand-made reference y (m): still to 1 s, 0.3 m at 0.2 m/s (1.0-2.5 s), still for 1 s, back to 0 at
    0.2 m/s with a 0.1 s pause half-way (one move: the pause is shorter than the 0.2 s rest), still, then
    0.15 m at the end of the log with no rest after it (a move too)."""
    t = np.arange(0.0, 12.0, 0.001)
    up = np.clip((t - 1.0) * 0.2, 0.0, 0.3)
    down = np.clip((t - 3.5) * 0.2, 0.0, 0.15) + np.clip((t - 4.35) * 0.2, 0.0, 0.15)
    end = np.clip((t - 11.5) * 0.4, 0.0, 0.15)
    y = 0.7 + up - down + end  # the path's own y 0.7 m: moves are from it
    got = lane_moves(t, y, 0.5)
    assert len(got) == 3
    want = [(1.0, 0.0, 0.3), (3.5, 0.3, 0.0), (11.5, 0.0, 0.15)]
    for (t0, a, b), (wt, wa, wb) in zip(got, want):
        assert t0 == pytest.approx(wt, abs=2e-3) and a == pytest.approx(wa, abs=1e-3)
        assert b == pytest.approx(wb, abs=1e-3)
    assert lane_moves(t, y, 0.5, rest=0.05)[1][2] == pytest.approx(0.15, abs=1e-3)  # the pause splits it
    assert lane_moves(t, np.full_like(t, 0.2), 0.0) == []
    with pytest.raises(ValueError, match="start time"):
        lane_moves(t, y, 13.0)


def test_unsteppable_footholds_are_told_apart_by_the_ground_truth_under_the_foot():
    terrain = Terrain.potholes(holes=[(2.0, 0.0, 0.25, 0.25)])  # x 1.875-2.125, walkway |y| < 1
    cases = [((2.12, 0.0), (2.0, 0.0), "rim", True),  # heel on the hole's floor, toe on the top
             ((2.0, 0.02), (2.0, 0.0), "hole_floor", True),  # the whole foot on the floor
             ((5.0, 1.3), (5.0, 0.9), "off_walkway", False),
             ((2.25, 0.0), (2.25, 0.0), "margin", False)]  # level on the top, 3.5 cm past the foot's reach
    rows = []
    for k, (landed, target, _, _) in enumerate(cases):
        level = flat_under_foot(terrain, landed)
        rows.append([1.0 + 0.3 * k, "left", *landed, terrain.height_at(*landed), *target, 0.0, False, level])
    rows.append([3.0, "right", 2.0, 0.0, -0.05, 2.0, 0.0, -0.05, True, True])  # steppable: not listed
    rows.append([3.3, "left", 2.0, 0.0, -0.05, 2.0, 0.0, -0.05, None, True])  # no map: not listed
    got = unsteppable_footholds(terrain, rows)
    assert [u["kind"] for u in got] == [c[2] for c in cases]
    assert [u["target_in_hole"] for u in got] == [c[3] for c in cases]
    assert [u["t"] for u in got] == pytest.approx([1.0, 1.3, 1.6, 1.9])
    # on ground without holes a level foothold off the steppable cells is a margin one
    flat = unsteppable_footholds(Terrain.flat(), [[1.0, "left", 0.5, 0.0, 0.0, 0.5, 0.0, 0.0, False, True]])
    assert flat == [{"t": 1.0, "kind": "margin", "target_in_hole": False}]


def test_ground_truth_counts_every_foothold_and_a_foothold_beside_the_walkway_is_leaving_it(tmp_path, capsys):
    """Footholds on potholes seed 9 placed by hand on the top, a hole's floor, across its rim and beside the
    walkway (|y| > 1 m, 5 cm lower), each with the map's call: the ground truth counts every one, steppable
    or not, and the run with a foothold beside the walkway left it though it did not fall."""
    from srbd.experiments.walk import make_terrain

    terrain = make_terrain("potholes", 9)
    x0, x1, y0, y1 = terrain.holes[0]
    xc, yc = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    cases = [((0.4, 0.0), "level", True), ((xc, yc), "hole_floor", True),  # the map missed the hole
             ((x1 - 0.03, yc), "rim", False), ((0.6, 1.3), "off_walkway", True),
             ((0.5, -0.1), "level", False)]
    rows = []
    for k, (xy, kind, steppable) in enumerate(cases):
        level = flat_under_foot(terrain, xy)
        assert ground_under_foot(terrain, xy, level) == kind
        rows.append([1.0 + 0.3 * k, "left", *xy, terrain.height_at(*xy), *xy, 0.0, steppable, level])
    rows.append([3.0, "right", 0.4, 0.0, 0.0, 0.4, 0.0, 0.0, None, True])  # no map: not counted
    kinds = foothold_ground(terrain, rows)
    assert kinds == [c[1] for c in cases] + ["level"]
    counts = ground_truth_footholds(terrain, rows)
    assert counts == ground_truth_footholds(terrain, rows, kinds)
    assert counts == {("level", True): 1, ("hole_floor", True): 1, ("rim", False): 1,
                      ("off_walkway", True): 1, ("level", False): 1}
    assert left_walkway(terrain, rows) and not left_walkway(terrain, rows[:3])
    for name, seed, run_rows, fell in (("s9", 9, rows, False), ("s9b", 9, rows[:3], True)):
        _write_walk_json(tmp_path / "b" / name, seed, fell, run_rows, "potholes")
    s = batch_summary([tmp_path / "b"])
    assert (s["falls"], s["left_walkway_seeds"], s["fell_or_left"]) == (1, [9], 2)
    assert s["ground_truth"]["hole_floor_steppable"] == 2 and s["ground_truth"]["off_walkway_steppable"] == 1
    assert s["ground_truth"]["level_not_steppable"] == 1 and s["ground_truth"]["rim_not_steppable"] == 2
    main([str(tmp_path / "b")])
    assert "left the walkway" in capsys.readouterr().out
    # paired on falls or leaving: the seed only one batch left on is discordant
    pair = paired({"seeds": [1, 2], "fell_or_left_seeds": [1]},
                  {"seeds": [1, 2], "fell_or_left_seeds": [1, 2]}, "fell_or_left_seeds")
    assert pair["only_baseline"] == [2] and pair["only_batch"] == [] and pair["mcnemar_p"] == 1.0


def _write_walk_json(d, seed, fell, rows, terrain="flat", **metrics_extra):
    """A run directory ``d`` with only a ``walk.json``: the touchdown ``rows``, a fall at 5 s if ``fell``, and
    any further ``metrics_extra``."""
    d.mkdir(parents=True)
    metrics = {"fell": fell, "time_to_fall_s": 5.0 if fell else None, "duration_s": 20.0,
               "touchdown_log": rows, "stack_config": {}} | metrics_extra
    (d / "walk.json").write_text(json.dumps({"config": {"terrain": terrain, "terrain_seed": seed},
                                             "metrics": metrics}))


def _write_run(d, seed, fell, steppable):
    rows = _touchdowns(np.arange(0.0, 3.0, 0.25), np.zeros(12))
    for r, s in zip(rows, steppable):
        r[8] = s
    _write_walk_json(d, seed, fell, rows)


def test_batch_summary_counts_falls_and_footholds_and_compares_two_batches(tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    _write_run(a / "s1", 1, False, [True] * 12)
    _write_run(a / "s2", 2, False, [True] * 11 + [False])
    _write_run(b / "s1", 1, True, [True] * 12)
    _write_run(b / "s2", 2, True, [False] * 6 + [None] * 6)  # None: landed without a map
    (a / "unfinished").mkdir()
    s = batch_summary([a])
    assert (s["runs"], s["falls"], s["fell_seeds"]) == (2, 0, [])
    assert s["steppable_fraction"] == pytest.approx(23 / 24)
    assert s["steppable_fraction_walking"] == pytest.approx(23 / 24)
    assert s["footholds"] == 24 and s["unsteppable"]["margin"] == 1  # level flat ground under it
    assert sum(s["unsteppable"].values()) == 1
    t = batch_summary([b / "s1", b / "s2"])
    assert (t["falls"], t["fell_seeds"]) == (2, [1, 2]) and np.isnan(t["steppable_fraction_walking"])
    assert t["steppable_fraction"] == pytest.approx(12 / 18)
    # 0 of 2 against 2 of 2: the hypergeometric tables (0, 2) and (2, 0) have 1/6 each, p = 1/3
    result = main([str(a), "--against", str(b), "--out", str(tmp_path / "r.json")])
    assert result["fisher_p"] == pytest.approx(1 / 3)
    assert json.loads((tmp_path / "r.json").read_text())["baseline"]["falls"] == 2
    # paired: both seeds fall only in the baseline, McNemar's binomial p = 2 · (1/2)² = 1/2
    assert result["paired"] == {"common": 2, "only_batch": [], "only_baseline": [1, 2], "mcnemar_p": 0.5}
    out = capsys.readouterr().out
    assert "p = 0.333" in out and "McNemar p = 0.500" in out
    assert paired({"seeds": [1], "fell_seeds": []}, {"seeds": [2], "fell_seeds": [2]}) is None
    # 8 discordant seeds, 1 against 7: p = 2 · (C(8,0) + C(8,1)) / 2⁸; seed 1 (both fall) does not count
    many = paired({"seeds": list(range(10)), "fell_seeds": [0, 1]},
                  {"seeds": list(range(10)), "fell_seeds": list(range(1, 9))})
    assert many["only_baseline"] == [2, 3, 4, 5, 6, 7, 8] and many["mcnemar_p"] == pytest.approx(18 / 256)
    assert many["only_batch"] == [0]
    with pytest.raises(FileNotFoundError, match="no walk.json"):
        batch_summary([a / "unfinished"])


def test_batch_summary_counts_the_hole_passages_with_a_lane_change_under_way(tmp_path, capsys):
    """A logged run on potholes seed 9 (its holes at least 0.45 m apart along x) whose reference path changes
    lane just as the CoM reaches the first hole, and holds still for the others: one passage with a change
    under way, of all the passages the CoM reaches."""
    from sim.logging import TickLogger
    from srbd.experiments.walk import make_terrain

    terrain = make_terrain("potholes", 9)
    centres = np.sort(0.5 * (terrain.holes[:, 0] + terrain.holes[:, 1]))
    assert np.diff(centres).min() > 0.45
    speed, end = 0.5, 2.0 * (centres[-1] + 0.5)  # the CoM walks past every hole
    d = tmp_path / "batch" / "s9"
    t = np.arange(0.0, end, 0.01)
    reach = centres[0] / speed  # the CoM reaches the first hole's centre at this time
    y_ref = np.clip((t - (reach - 1.0)) / 1.2, 0.0, 1.0) * 0.3  # 0.3 m from 1.0 s before until 0.2 s after
    with TickLogger(d / "log") as log:
        for k, tk in enumerate(t):
            x = np.zeros(12)
            x[0] = speed * tk
            log.record(t=tk, x=x, xref=np.array([speed * tk, y_ref[k], 0.9]))
    xs = np.arange(0.0, speed * end, 0.25)
    rows = _touchdowns(xs, np.where(np.arange(xs.size) % 2 == 0, -0.1, 0.1), t0=0.0, period=0.5)
    metrics = {"fell": False, "time_to_fall_s": None, "duration_s": float(end), "touchdown_log": rows,
               "stack_config": {"lane_offsets": [0.0, 0.3], "standing_time": 0.0, "weight_shift_time": 0.0}}
    (d / "walk.json").write_text(json.dumps({"config": {"terrain": "potholes", "terrain_seed": 9},
                                             "metrics": metrics}))
    summary = batch_summary([tmp_path / "batch"])
    assert (summary["lane_moves"], summary["lane_moves_to_0"]) == (1, 0)  # the one change, to 0.3
    p = summary["passages"]
    assert p["straddled"] + p["other"] == len(centres)
    assert p["straddled_logged"] + p["other_logged"] == len(centres)
    assert p["straddled_lane_change"] + p["other_lane_change"] == 1
    main([str(tmp_path / "batch")])
    out = capsys.readouterr().out
    assert "a lane change under way" in out and "lane moves 1 (1.0 a run), 0 of them back to lane 0" in out


def test_stance_force_errors_and_unloaded_stances_of_a_logged_batch(tmp_path, capsys):
    """Hand-made logs: alternating 0.33 s stances from t = 0 (left first), the MPC asking 300 N and the
    stance foot measured at 300 + e N; in one run the third stance's foot drops to 10 N for 0.1 s."""
    from sim.logging import TickLogger

    dt, period = 0.0005, 0.33
    t = np.arange(0.0, 10 * period, dt)
    k = (t / period).astype(int)
    mode = np.where(k % 2 == 0, 1.0, -1.0)
    mode[t < 0.5] = 0.0  # double support before the start: never counted
    err = 20.0 * np.sin(40.0 * t)
    for name, hop in (("s1", False), ("s2", True)):
        force = np.zeros((len(t), 2, 3))
        force[k % 2 == 0, 0, 2] = 300.0 + err[k % 2 == 0]
        force[k % 2 == 1, 1, 2] = 300.0 + err[k % 2 == 1]
        if hop:
            force[(k == 2) & (t >= 2 * period + 0.1) & (t < 2 * period + 0.2), 0, 2] = 10.0
        u = np.zeros((len(t), 5))
        u[:, 2] = 300.0
        d = tmp_path / "batch" / name
        with TickLogger(d / "log") as log:
            for i in range(len(t)):
                log.record(t=t[i], mode=mode[i], force=force[i], u_cmd=u[i])
        metrics = {"fell": False, "time_to_fall_s": None, "duration_s": float(t[-1]),
                   "touchdown_log": _touchdowns(np.arange(0.0, 2.0, 0.25), np.zeros(8)),
                   "stack_config": {"standing_time": 0.3, "weight_shift_time": 0.2}}
        (d / "walk.json").write_text(json.dumps({"config": {"terrain": "flat", "terrain_seed": int(name[1])},
                                                 "metrics": metrics}))
    errors = stance_force_errors(t, mode, force, u, 0.5)
    sel = (mode != 0) & (t >= 0.5)
    hop_ticks = (k == 2) & (t >= 2 * period + 0.1) & (t < 2 * period + 0.2)
    np.testing.assert_allclose(errors, np.where(hop_ticks, 290.0, np.abs(err))[sel])
    summary = batch_summary([tmp_path / "batch"])
    assert summary["unloaded"] == {"runs_logged": 2, "runs_with_one": 1, "stances": 1}
    both = np.concatenate([np.abs(err)[sel], np.where(hop_ticks, 290.0, np.abs(err))[sel]])
    assert summary["normal_force_error"]["median"] == pytest.approx(np.median(both))
    assert summary["normal_force_error"]["p90"] == pytest.approx(np.percentile(both, 90))
    main([str(tmp_path / "batch")])
    assert "unloaded stances: in 1 of 2 logged runs, 1 in all" in capsys.readouterr().out


def test_landing_miss_is_the_distance_from_each_foothold_to_its_target_after_the_start(tmp_path, capsys):
    misses = np.array([0.001, 0.002, 0.003, 0.004, 0.030, 0.050])  # m; the last two off steppable cells
    rows = []
    for k, d in enumerate(misses):
        target = np.array([0.3 * k, 0.1])
        landed = target + d * np.array([0.6, -0.8])  # a 3-4-5 triangle: the distance is d
        rows.append([1.2 + 0.3 * k, "left", *landed, 0.0, *target, 0.0, bool(k < 4), True])
    rows.append([0.5, "left", 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, True, True])  # before the start: left out
    rows.append([3.5, "left", 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, None, True])  # no map: left out
    d = tmp_path / "s1"
    d.mkdir()
    metrics = {"fell": False, "time_to_fall_s": None, "duration_s": 20.0, "touchdown_log": rows,
               "stack_config": {"standing_time": 0.6, "weight_shift_time": 0.4}}
    (d / "walk.json").write_text(json.dumps({"config": {"terrain": "flat", "terrain_seed": 1},
                                             "metrics": metrics}))
    s = batch_summary([d])
    assert s["landing_miss"]["median"] == pytest.approx(0.0035)
    assert s["landing_miss"]["p90"] == pytest.approx(np.percentile(misses, 90))
    assert s["landing_miss"]["p99"] == pytest.approx(np.percentile(misses, 99))
    assert s["landing_miss"]["median_off_steppable"] == pytest.approx(0.040)
    main([str(d)])
    out = capsys.readouterr().out
    assert "landing miss (foothold to swing target): median" in out and "cells median 4.0 cm" in out
    rows[4][8] = rows[5][8] = True  # every foothold on steppable cells: no median of none
    (d / "walk.json").write_text(json.dumps({"config": {"terrain": "flat", "terrain_seed": 1},
                                             "metrics": metrics}))
    main([str(d)])
    assert "; none off steppable cells" in capsys.readouterr().out


def _rotated(v, yaw):
    """(2,) ``v`` turned by ``yaw`` (rad) about the vertical."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("z", yaw).apply([v[0], v[1], 0.0])[:2]


@pytest.mark.parametrize("yaw", [0.0, np.pi / 2, -2.0])
def test_capture_margin_of_a_foothold_against_the_pendulum_about_it(yaw):
    """Analytic: the CoM 0.981 m over the right stance foot's ground (omega = sqrt(10) 1/s), 0.1 m left of
    its line and moving left at 0.05 sqrt(10) m/s, so the capture point is 0.15 m left of the foot; a left
    foot 0.35 m left of the stance foot lands 0.20 m outward of it, a right foot after a left one the mirror.
    The scene is turned by ``yaw``. Independent: about the new foot the pendulum carries the CoM beyond the
    foot's line, outward, exactly when the margin is negative (solve_ivp over random states)."""
    from scipy.integrate import solve_ivp

    g, z = 9.81, 0.981
    omega = np.sqrt(g / z)
    stance = np.array([1.0, -0.1])
    rows, xs = [], []
    for k, (side, lateral, foot_lateral) in enumerate((("right", 0.0, 0.0), ("left", 0.1, 0.35))):
        foot = stance + _rotated([0.2 * k, foot_lateral], yaw)
        rows.append([1.0 + k, side, *foot, 0.0, *foot, 0.0, True, True])
        state = np.zeros(12)
        state[:2] = stance + _rotated([0.1, lateral], yaw)
        state[2], state[5] = z, yaw
        state[6:8] = _rotated([0.5, 0.05 * omega], yaw)
        xs.append(state)
    margins = capture_margins([1.0, 2.0], np.array(xs), rows, start_time=0.5, gravity=g)
    np.testing.assert_allclose(margins, [0.20], atol=1e-12)
    # the mirror: a right foot after a left one, 0.35 m to the right of it, the CoM moving right
    mirror = [[1.0, "left", *stance, 0.0, *stance, 0.0, True, True],
              [2.0, "right", *(stance + _rotated([0.2, -0.35], yaw)), 0.0, 0, 0, 0.0, True, True]]
    x_m = np.array(xs)
    x_m[1, :2] = stance + _rotated([0.1, -0.1], yaw)
    x_m[1, 6:8] = _rotated([0.5, -0.05 * omega], yaw)
    np.testing.assert_allclose(capture_margins([1.0, 2.0], x_m, mirror, 0.5, g), [0.20], atol=1e-12)
    # before the start, or the same foot twice: not counted
    assert len(capture_margins([1.0, 2.0], np.array(xs), rows, start_time=2.5, gravity=g)) == 0
    assert len(capture_margins([1.0, 2.0], np.array(xs), [rows[1], rows[1]], 0.5, g)) == 0

    rng = np.random.default_rng(7)
    for _ in range(20):
        lateral, v, foot_lateral = rng.uniform(-0.1, 0.2), rng.uniform(-0.5, 0.5), rng.uniform(0.0, 0.4)
        x1 = np.zeros((2, 12))
        x1[1, :2] = stance + _rotated([0.0, lateral], yaw)
        x1[1, 2], x1[1, 5] = z, yaw
        x1[1, 6:8] = _rotated([0.0, v], yaw)
        rows_r = [rows[0], [2.0, "left", *(stance + _rotated([0.0, foot_lateral], yaw)), 0.0, 0, 0, 0, True,
                            True]]
        (margin,) = capture_margins([1.0, 2.0], x1, rows_r, 0.5, g)
        # lateral coordinate relative to the new foot: y'' = omega^2 y
        sol = solve_ivp(lambda _, s: [s[1], omega ** 2 * s[0]], (0.0, 3.0), [lateral - foot_lateral, v],
                        rtol=1e-10, atol=1e-12)
        carried_past = sol.y[0, -1] > 0  # beyond the new foot's line, outward, after 3 s
        if abs(margin) > 1e-3:
            assert carried_past == (margin < 0), (lateral, v, foot_lateral, margin)


def _straight_walk_rows():
    """Touchdown rows every 0.3 s from 0.3 s, right first, alternating 0.15 m either side of y = 0."""
    return [[0.3 * (k + 1), "left" if k % 2 else "right", 0.15 * (k + 1), 0.15 if k % 2 else -0.15, 0.0,
             0.0, 0.0, 0.0, True, True] for k in range(9)]


def _write_straight_walk(d, seed, rows):
    """A logged run in ``d``: the CoM walking straight along x at 0.5 m/s, 0.9 m over the ground, for 3 s,
    the touchdown ``rows``, the stack starting at 1 s."""
    from sim.logging import TickLogger

    t = np.arange(0.0, 3.0, 0.01)
    x = np.zeros((len(t), 12))
    x[:, 0], x[:, 2], x[:, 6] = 0.5 * t, 0.9, 0.5
    with TickLogger(d / "log") as log:
        for i in range(len(t)):
            log.record(t=t[i], x=x[i])
    metrics = {"fell": False, "time_to_fall_s": None, "duration_s": 3.0, "touchdown_log": rows,
               "stack_config": {"standing_time": 0.5, "weight_shift_time": 0.5}}
    (d / "walk.json").write_text(json.dumps({"config": {"terrain": "flat", "terrain_seed": seed},
                                             "metrics": metrics}))


def test_batch_summary_reports_the_capture_margins_of_a_logged_run(tmp_path, capsys):
    """Alternating footholds 0.15 m either side of a CoM walking straight along x at 0.9 m over the ground,
    no lateral speed: each foot lands 0.15 m outward of the capture point; those before the start are left
    out."""
    d = tmp_path / "s1"
    _write_straight_walk(d, 1, _straight_walk_rows())
    c = batch_summary([d])["capture_margin"]
    assert c["n"] == 6 and c["inward_fraction"] == 0.0  # the touchdowns at 1.2-2.7 s, after the start
    assert c["median"] == pytest.approx(0.15) and c["p1"] == pytest.approx(0.15)
    main([str(d)])
    assert "capture margin at touchdown (outward of the CoM's lateral capture point, 6 footholds): median " \
           "15.0 cm" in capsys.readouterr().out


def test_a_foothold_deep_inward_of_the_capture_point_marks_its_run_and_is_paired(tmp_path, capsys):
    """The straight walk above, in which seed 2's left foot at 1.8 s lands at y = −0.12 m instead of 0.15 m:
    about the right stance foot at y = −0.15 m, with the CoM at y = 0 at rest sideways, the capture point is
    at 0, so that foot lands 0.12 m inward of it. It counts as deep at 0.1 m, not at 0.15 m, and is paired by
    seed against a batch where no foot does."""
    for batch, inward_seed in (("a", None), ("b", 2)):
        for seed in (1, 2):
            rows = _straight_walk_rows()
            if seed == inward_seed:
                rows[5][3] = -0.12  # the left foot at 1.8 s
            _write_straight_walk(tmp_path / batch / f"s{seed}", seed, rows)
    b = batch_summary([tmp_path / "b"])
    assert b["deep_inward_seeds"] == [2] and b["deep_inward_failed"] == 0
    assert b["capture_margin"]["inward_fraction"] == pytest.approx(1 / 12)  # of the two runs' 12
    assert batch_summary([tmp_path / "b"], deep_inward=0.15)["deep_inward_seeds"] == []
    assert batch_summary([tmp_path / "a"])["deep_inward_seeds"] == []
    result = main([str(tmp_path / "b"), "--against", str(tmp_path / "a")])
    assert result["paired_deep_inward"] == {"common": 2, "only_batch": [2], "only_baseline": [],
                                            "mcnemar_p": 1.0}
    assert "a foothold more than 10 cm inward of it: 1 of 2 runs" in capsys.readouterr().out
    with pytest.raises(ValueError, match="deep_inward"):
        batch_summary([tmp_path / "a"], deep_inward=0.0)


def test_backward_steps_are_the_footholds_landing_behind_the_other_foot(tmp_path, capsys):
    """Footholds 0.2 m apart along x with one step 0.5 m back (x 0.7 after 1.2) and one 0.2 m back (1.2
    after 1.4): the backward step is the one 0.5 m behind the other foot's last (the 0.2 m one counts with
    a 0.1 m threshold), a step before the start or a second touchdown of the same foot is not counted; the
    batch counts it in its run, and in the runs that fell."""
    xs = [0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 0.7, 1.2, 1.4, 1.2]
    rows = _touchdowns(xs, np.zeros(len(xs)))
    assert backward_steps(rows, 0.0) == [pytest.approx(0.5)]
    assert backward_steps(rows, 0.0, behind=0.1) == [pytest.approx(0.5), pytest.approx(0.2)]
    assert backward_steps(rows, rows[7][0] + 0.01) == []  # the backward step is before the start
    same_foot = [list(r) for r in rows]
    same_foot[7][1] = same_foot[6][1]  # the same foot twice: no other foot before it
    assert backward_steps(same_foot, 0.0) == []
    forward = _touchdowns(xs[:6], np.zeros(6))
    for name, seed, run_rows, fell in (("s1", 1, rows, True), ("s2", 2, forward, False)):
        _write_walk_json(tmp_path / "b" / name, seed, fell, run_rows)
    s = batch_summary([tmp_path / "b"])
    assert s["backward_steps"] == {"steps": 1, "runs": 1, "failed_runs": 1}
    main([str(tmp_path / "b")])
    assert "backward steps (a foot landing more than 0.3 m behind the other along x): 1, in 1 of 2 runs, " \
           "1 of the 1 that fell or left" in capsys.readouterr().out


def test_runs_far_off_the_lane_are_the_stance_ticks_beyond_the_threshold_and_are_paired(tmp_path, capsys):
    """The CoM's largest y error from ``tracking_metrics`` (stance ticks after the start only) decides which
    runs were far off their lane: a 0.9 m error in double support or before the start does not count."""
    from types import SimpleNamespace

    from srbd.closed_loop import tracking_metrics

    t = np.arange(0.0, 4.0, 0.01)
    mode = np.where(t < 3.0, 1, 0)  # stance, then double support from 3 s
    x, xref = np.zeros((len(t), 12)), np.zeros((len(t), 12))
    xref[:, 1] = 0.15  # the lane
    # batch: {seed: the peak error in stance at 2 s}; None: 0.9 m only outside stance
    peaks = {"a": {1: 0.6, 2: 0.45, 3: None}, "b": {1: 0.6, 2: 0.55, 3: None}}
    for b in peaks:
        for seed, peak in peaks[b].items():
            y = 0.15 + np.where((t > 3.5) | (t < 0.5), 0.9, 0.0)  # double support and before the start
            if peak is not None:
                y = y + peak * np.exp(-((t - 2.0) / 0.2) ** 2)
            x[:, 1] = y
            metrics = tracking_metrics(SimpleNamespace(log={"t": t, "mode": mode, "x": x, "xref": xref,
                                                            "mpc_solved": np.zeros(len(t))}), 0.5)
            _write_walk_json(tmp_path / b / f"s{seed}", seed, False, [],
                             com_position_max_abs=metrics["com_position_max_abs"])
    assert batch_summary([tmp_path / "a"])["off_lane_seeds"] == [1]
    assert batch_summary([tmp_path / "a"], off_lane=0.4)["off_lane_seeds"] == [1, 2]
    result = main([str(tmp_path / "b"), "--against", str(tmp_path / "a")])
    assert result["batch"]["off_lane_seeds"] == [1, 2]
    assert result["paired_off_lane"] == {"common": 3, "only_batch": [2], "only_baseline": [],
                                         "mcnemar_p": 1.0}
    assert "far off the lane (CoM more than 0.5 m off its reference): 2 of 3 runs" in capsys.readouterr().out
    with pytest.raises(ValueError, match="off_lane"):
        batch_summary([tmp_path / "a"], off_lane=0.0)


def test_off_lane_onset_tells_a_stagger_from_a_lane_that_moved_away():
    """A CoM moving 0.4 m/s sideways off a still lane passes 0.5 m at 2.26 s, having moved 0.4 m in the second
    before; a lane reference leaving a still CoM at 1.2 m/s from 1.5 s passes 0.5 m at 1.92 s, having moved
    0.504 m; a crossing in double support counts at the next stance tick; a run within 0.5 m has none."""
    t = np.arange(301) / 100.0
    stance = np.ones_like(t)
    still = np.zeros_like(t)
    ramp = 0.4 * np.clip(t - 1.0, 0.0, None)  # m: the CoM leaving at 0.4 m/s from 1 s
    stagger = off_lane_onset(t, ramp, still, stance, 0.5)
    assert stagger["t"] == pytest.approx(2.26) and stagger["com_dy"] == pytest.approx(0.4)
    assert stagger["lane_dy"] == 0.0
    lane = off_lane_onset(t, still, -1.2 * np.clip(t - 1.5, 0.0, None), stance, 0.5)
    assert lane["t"] == pytest.approx(1.92) and lane["lane_dy"] == pytest.approx(-0.504)
    assert lane["com_dy"] == 0.0
    double = np.where((t > 2.0) & (t < 2.4), 0.0, 1.0)
    assert off_lane_onset(t, ramp, still, double, 0.5)["t"] == pytest.approx(2.4)
    assert off_lane_onset(t, ramp, still, stance, 0.5, off_lane=0.9) is None
    assert off_lane_onset(t, ramp, still, stance, 2.5)["t"] == pytest.approx(2.5)
