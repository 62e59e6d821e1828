"""What a batch of ``walk`` runs on potholes shows: falls, footholds, hole passages and lanes (issue 11).

``python -m srbd.batch_report RUN_DIR [RUN_DIR ...] [--against RUN_DIR ...] [--out report.json]``

A run directory is a ``walk`` experiment's output (``walk.json`` and, if kept, the per-tick ``log``); a
directory holding run directories (a batch, or a sweep's ``OUT/runs``, e.g.
``results/sweeps/walk_potholes/runs`` after ``python -m srbd.experiments.sweep walk_potholes``) stands for
all of them. For the batch this gives

- the falls: how many, the 95 % Wilson interval of the rate and the terrain seeds that fell; with
  ``--against`` (a second batch, the baseline), the baseline's and Fisher's exact test (two-sided) of the two,
  and on the seeds both ran, the seeds only one of them falls on and the exact McNemar test of those;
- the runs that left the walkway (``left_walkway``: a foothold beside it, by the ground truth; the ground
  there is only the holes' depth lower, so the fall detector does not call it a fall) and the runs that fell
  or left it, with their Wilson interval and, against a baseline, their paired test;
- every foothold by the ground truth under it against the map's call (``ground_truth_footholds``): level
  on the top, across a rim, on a hole's floor, beside the walkway, each called steppable or not;
- the footholds on steppable cells (``walk.json``'s ``touchdown_log``; those landed without a map do not
  count): over every run and over the runs that walk; and what the terrain (ground truth) has under each
  foothold off them (``unsteppable_footholds``): the foot across a rim (not level under the foot), on a
  hole's floor, off the walkway, or level on the top within the map's erosion margin of an edge; and how many
  of them were aimed into a hole (their swing target inside one: a fallback foothold); and the landing miss,
  the horizontal distance from each foothold to its swing target after the stack's start, over every foothold
  and over those off steppable cells (a foot the rim stops or deflects lands centimetres off; one on open
  ground, a millimetre);
- the hole passages: a hole is *passed* when at least one foothold lands within ``reach`` m (0.35) of its
  centre along x; the passage is *straddled* when two consecutive footholds, at least one of them in it,
  have that hole between them (``srbd.fall_events.straddles`` on a terrain with that hole alone), and is
  *followed by a fall* when the run falls within ``after`` s (3) of the passage's last foothold; with the
  per-tick log, the passage has *a lane change under way* when the reference path's y moved by more than
  1 cm in the 0.5 s before the CoM first reached the hole's centre x (``lane_change_at``). The holes are
  the terrain's (``Terrain.holes``), rebuilt from each run's ``config``;
- the lanes (needs the per-tick log): the share of the walking time (after the stack's start) the reference
  path's lateral offset ``xref`` y, taken from its value at the start, sits within 1 cm of each lane
  ``|offset|``, and between lanes (a change under way); and the lane moves (``lane_moves``: the
  reference's y from one rest of 0.2 s to the next), with how many end back on lane 0;
- the capture margin at touchdown (needs the per-tick log; ``capture_margins``): how far each foothold
  after the start lands outward of the lateral capture point the CoM had at that moment about the stance
  foot before it (the linear inverted pendulum on that foot's line, ``ControllerStack.lateral_capture_point``
  with no time ahead), its percentiles and the share inward of it: a foot inward of it cannot stop the CoM's
  sideways motion, which then carries the CoM past the new stance foot; and the runs with a foothold more
  than ``--deep-inward`` m (0.1) inward of it (``deep_inward_seeds``), paired with ``--against`` like the
  falls (of the region defaults' 535 fresh potholes runs on seeds 490-1024, 9 had one, 7 of the 11 that
  fell or left among them);
- the backward steps (``backward_steps``): the footholds after the start that land more than 0.3 m behind
  the other foot's last along the course (world x), in how many runs, and in how many of the runs that fell
  or left the walkway: a foot placed at or beyond the CoM's capture point stops the CoM short of it, and
  the next step has to go back;
- the runs far off their lane (``off_lane_seeds``): those whose CoM came more than ``--off-lane`` m (0.5) off
  the lane reference after the stack's start (``walk.json``'s ``com_position_max_abs`` in y: the stance
  ticks' largest |CoM y − reference y|, before the MPC's ``lateral_error_limit`` clip), which with
  ``--against`` are paired like the falls: a run that leaves the walkway was far off its lane first, and far
  off the lane is the commoner event, so it shows a change in how the exits start on fewer seeds; with the
  per-tick log, how each got there (``off_lane_onset``): the CoM's and the lane reference's sideways moves in
  the second before;
- the stance force (needs the per-tick log): the runs with an unloaded stance after the stack's start
  (``srbd.fall_events.unloaded_stance_times``) and how many such stances, and how closely the stance foot's
  measured normal force follows the MPC's (``stance_force_errors``: the median and 90th percentile of
  |f_z − u_z| over every single-stance tick of every run, N).
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from srbd.experiments.walk import GROUND_KINDS
from srbd.fall_events import EventRules, run_terrain, straddles, unloaded_stance_times

DEFAULT_EVENT_RULES = EventRules()


@dataclass(frozen=True)
class PassageRules:
    """A passage is the footholds within ``reach`` m of a hole's centre along x; a fall within ``after`` s
    of its last foothold follows it."""

    reach: float = 0.35
    after: float = 3.0

    def __post_init__(self):
        if not (self.reach > 0 and self.after > 0):
            raise ValueError(f"PassageRules needs reach > 0 and after > 0: {self}")


def hole_passages(terrain, touchdowns, fall_time: float | None, rules: PassageRules = PassageRules(),
                  events: EventRules = DEFAULT_EVENT_RULES) -> list[dict]:
    """One dict per hole of ``terrain`` (``Terrain.holes``) the run passed: ``hole`` (index), ``t`` (s, the
    passage's last foothold), ``straddled`` and ``fall_follows`` (see the module docstring).
    ``touchdowns``: ``walk.json``'s ``touchdown_log`` rows (t, foot, landed x y z, ...); ``fall_time`` (s) or
    None for a run that walks."""
    from sim.terrain import Terrain

    if len(touchdowns) == 0:
        return []
    t = np.array([float(r[0]) for r in touchdowns])
    xy = np.array([[float(r[2]), float(r[3])] for r in touchdowns])
    depth = -float(terrain.plane_height)
    out = []
    for k, (x0, x1, y0, y1) in enumerate(terrain.holes):
        inside = np.flatnonzero(np.abs(xy[:, 0] - 0.5 * (x0 + x1)) < rules.reach)
        if inside.size == 0:
            continue
        # that hole alone, in a walkway wide enough that no foothold sees its edge
        alone = Terrain.potholes(holes=[(0.5 * (x0 + x1), 0.5 * (y0 + y1), x1 - x0, y1 - y0)], depth=depth,
                                 walkway=(x0 - 50.0, x1 + 50.0, y0 - 50.0, y1 + 50.0))
        pairs = {(i - 1, i) for i in inside if i > 0} | {(i, i + 1) for i in inside if i + 1 < len(t)}
        straddled = any(straddles(alone, xy[a], xy[b], events) for a, b in sorted(pairs))
        end = float(t[inside[-1]])
        follows = fall_time is not None and 0.0 <= fall_time - end <= rules.after
        out.append({"hole": k, "t": end, "straddled": bool(straddled), "fall_follows": bool(follows)})
    return out


def foothold_ground(terrain, touchdowns) -> list[str]:
    """The ground truth under each foothold (``touchdown_log`` rows): ``walk.ground_under_foot`` of its
    landed xy and its logged level flag, one string per row. The functions below count these; a caller
    needing several of them classifies once and passes ``ground``."""
    from srbd.experiments.walk import ground_under_foot

    return [ground_under_foot(terrain, (r[2], r[3]), bool(r[9])) for r in touchdowns]


def unsteppable_footholds(terrain, touchdowns, ground: list[str] | None = None) -> list[dict]:
    """One dict per foothold perception did not call steppable (``touchdown_log`` rows whose steppable flag
    is False): ``t`` (s), ``kind`` by the ground truth under it (``"rim"``: not level under the foot,
    ``walk.flat_under_foot``; ``"hole_floor"``: level, its centre in a hole; ``"off_walkway"``: level, its
    centre below the top elsewhere; ``"margin"``: level on the top, so a cell the map's erosion of an edge
    or a mapping error made not steppable; ``walk.ground_under_foot``) and ``target_in_hole`` (its swing
    target inside a hole of ``terrain.holes``). ``ground``: :func:`foothold_ground` of the rows, if known."""
    ground = foothold_ground(terrain, touchdowns) if ground is None else ground
    return [{"t": float(r[0]), "kind": "margin" if kind == "level" else kind,
             "target_in_hole": terrain.in_hole(float(r[5]), float(r[6]))}
            for r, kind in zip(touchdowns, ground) if r[8] is False]  # None: landed without a map


def ground_truth_footholds(terrain, touchdowns, ground: list[str] | None = None) -> Counter:
    """Every foothold with a map (``touchdown_log`` rows whose steppable flag is not None) counted by the
    ground truth under it (``walk.ground_under_foot``: ``level``, ``rim``, ``hole_floor``, ``off_walkway``)
    and the map's call: keys ``(kind, steppable)``. The map's call is what the issue's criterion counts; the
    ground truth shows what it missed (a hole floor or the ground beside the walkway the map calls
    steppable). ``ground``: :func:`foothold_ground` of the rows, if known."""
    ground = foothold_ground(terrain, touchdowns) if ground is None else ground
    return Counter((kind, bool(r[8])) for r, kind in zip(touchdowns, ground) if r[8] is not None)


def left_walkway(terrain, touchdowns, ground: list[str] | None = None) -> bool:
    """Whether any foothold (``touchdown_log`` rows) landed beside the walkway (ground truth): the run left
    the course, which the fall detector does not see (the ground beside a potholes walkway is only the
    holes' depth lower). ``ground``: :func:`foothold_ground` of the rows, if known."""
    ground = foothold_ground(terrain, touchdowns) if ground is None else ground
    return "off_walkway" in ground


UNSTEPPABLE_KINDS = ("rim", "hole_floor", "off_walkway", "margin")


def lane_change_at(t, com_x, y_ref, x_at: float, window: float = 0.5, tol: float = 0.01) -> bool | None:
    """Whether the reference path's y ``y_ref`` (m) moved by more than ``tol`` m over the ``window`` s
    before the CoM x ``com_x`` (m) first reaches ``x_at`` (m): a lane change still under way there; None
    when the CoM never gets there. ``t``, ``com_x``, ``y_ref``: (ticks,)."""
    t, com_x, y_ref = (np.asarray(a, float) for a in (t, com_x, y_ref))
    there = np.flatnonzero(com_x >= x_at)
    if there.size == 0:
        return None
    j = int(there[0])
    seen = y_ref[(t >= t[j] - window) & (t <= t[j])]
    return bool(seen.max() - seen.min() > tol)


def lane_shares(t, y_ref, start_time: float, offsets, tol: float = 0.01) -> dict[str, float]:
    """Share of the ticks at ``t >= start_time`` (s) on which ``|y_ref - y_ref(start)|`` (m) lies within
    ``tol`` of each lane ``|offset|`` (keys ``"0.15"``...), and ``"between"`` for the rest."""
    t, y_ref = np.asarray(t, float), np.asarray(y_ref, float)
    sel = t >= start_time
    if not sel.any():
        raise ValueError(f"no tick at or after the start time {start_time} s")
    dev = np.abs(y_ref[sel] - y_ref[sel][0])
    lanes = sorted({round(abs(float(o)), 6) for o in offsets})
    if not lanes:
        raise ValueError("lane_shares needs at least one lane offset")
    shares, claimed = {}, np.zeros(dev.shape, bool)
    for lane in lanes:
        on = np.abs(dev - lane) <= tol
        shares[f"{lane:g}"] = float(on.mean())
        claimed |= on
    shares["between"] = float((~claimed).mean())
    return shares


def lane_moves(t, y_ref, start_time: float, rest: float = 0.2, tol: float = 1e-6) -> list[tuple]:
    """The moves of the reference path's y ``y_ref`` (m, from its value at ``start_time`` s on): a move is
    the ticks over which y changes by more than ``tol`` m a tick, until it rests for ``rest`` s (a shorter
    pause is within the move); one ``(t_start, y_from, y_to)`` (s, m, m; y from its start value) each.
    ``t``, ``y_ref``: (ticks,)."""
    t, y = np.asarray(t, float), np.asarray(y_ref, float)
    sel = t >= start_time
    if not sel.any():
        raise ValueError(f"no tick at or after the start time {start_time} s")
    t, y = t[sel], y[sel] - y[sel][0]
    steps = np.flatnonzero(np.abs(np.diff(y)) > tol)  # y moves from tick i to i + 1
    if steps.size == 0:
        return []
    split = np.flatnonzero(t[steps[1:]] - t[steps[:-1] + 1] >= rest)  # the still time between two steps
    first = np.r_[steps[0], steps[split + 1]]
    last = np.r_[steps[split], steps[-1]] + 1
    return [(float(t[a]), float(y[a]), float(y[b])) for a, b in zip(first, last)]


def stance_force_errors(t, mode, force, u_cmd, start_time: float) -> np.ndarray:
    """|measured − commanded| normal force (N) of the stance foot at every single-stance tick from
    ``start_time`` s: ``mode`` (ticks,) +1 left, -1 right, 0 double; ``force`` (ticks, 2, 3) measured on the
    left and right foot; ``u_cmd`` (ticks, 5) the MPC's input, its third entry the normal force."""
    t, mode = np.asarray(t, float), np.asarray(mode, float)
    force, u_cmd = np.asarray(force, float), np.asarray(u_cmd, float)
    sel = (mode != 0) & (t >= start_time)
    foot = np.where(mode > 0, 0, 1)
    measured = force[np.arange(len(t)), foot, 2]
    return np.abs(measured - u_cmd[:, 2])[sel]


def capture_margins(t, x, touchdowns, start_time: float, gravity: float = 9.81) -> np.ndarray:
    """(n,) m: for each touchdown from ``start_time`` s that follows one of the other foot, how far the new
    foot lands outward (away from the stance foot, across the heading: the yaw ``x[:, 5]`` at touchdown) of
    the lateral capture point the CoM has then about the foot before it (``t`` (ticks,) s, ``x`` (ticks, 12)
    the logged state, ``touchdowns`` the ``touchdown_log`` rows: t, side, landed x y z, ...). Negative:
    inward of it, where the CoM goes on past the new stance foot."""
    from srbd.stack import ControllerStack

    t, x = np.asarray(t, float), np.asarray(x, float)
    out = []
    for before, row in zip(touchdowns[:-1], touchdowns[1:]):
        if row[0] < start_time or row[1] == before[1] or row[0] > t[-1]:
            continue
        i = min(int(np.searchsorted(t, row[0])), len(t) - 1)
        yaw = x[i, 5]
        outward = np.array([-np.sin(yaw), np.cos(yaw)]) * (1.0 if row[1] == "left" else -1.0)
        xi = ControllerStack.lateral_capture_point(x[i], before[2:5], outward, 0.0, gravity)
        out.append(float(np.asarray(row[2:4], float) @ outward - xi))
    return np.asarray(out)


def backward_steps(touchdowns, start_time: float, behind: float = 0.3) -> list[float]:
    """m: for each touchdown from ``start_time`` s that follows one of the other foot, how far it lands
    behind that foot along world x (the course's direction), where more than ``behind`` m (``touchdowns``
    the ``touchdown_log`` rows: t, side, landed x y z, ...)."""
    out = []
    for before, row in zip(touchdowns[:-1], touchdowns[1:]):
        if row[0] >= start_time and row[1] != before[1] and before[2] - row[2] > behind:
            out.append(float(before[2] - row[2]))
    return out


STAGGER = 0.3  # m: a CoM that moved this far sideways in the second before it was far off its lane staggered


def off_lane_onset(t, y, y_ref, mode, start_time: float, off_lane: float = 0.5,
                   window: float = 1.0) -> dict | None:
    """How a run first came more than ``off_lane`` m off its lane (None if it never did in stance after
    ``start_time`` s): the time ``t`` (s) of that stance tick, and over the ``window`` s before it how far the
    CoM moved sideways (``com_dy``, m, the CoM y ``y``) and how far the lane reference did (``lane_dy``, the
    reference y ``y_ref``): a CoM that staggers moves itself off the lane, one that lags a lane change is
    left there by the reference."""
    far = np.flatnonzero((t >= start_time) & (mode != 0) & (np.abs(y - y_ref) > off_lane))
    if not len(far):
        return None
    i = int(far[0])
    j = int(np.searchsorted(t, t[i] - window))
    return {"t": float(t[i]), "com_dy": float(y[i] - y[j]), "lane_dy": float(y_ref[i] - y_ref[j])}


def _run_dirs(paths) -> list[Path]:
    """Run directories: each path with a ``walk.json``, or each sub-directory of a batch directory."""
    dirs = []
    for p in map(Path, paths):
        if (p / "walk.json").is_file():
            dirs.append(p)
        elif p.is_dir():
            dirs.extend(sorted(d for d in p.iterdir() if d.is_dir() and (d / "walk.json").is_file()))
    return dirs


def batch_summary(paths, rules: PassageRules = PassageRules(),
                  events: EventRules = DEFAULT_EVENT_RULES, off_lane: float = 0.5,
                  deep_inward: float = 0.1) -> dict:
    """The module docstring's figures for the runs under ``paths``; raises when none has a ``walk.json``.
    ``off_lane`` (m): how far off its lane reference a run's CoM must come to count as far off the lane;
    ``deep_inward`` (m): how far inward of the capture point a foothold must land to count as deep."""
    if not off_lane > 0:
        raise ValueError(f"off_lane must be > 0 m, got {off_lane}")
    if not deep_inward > 0:
        raise ValueError(f"deep_inward must be > 0 m, got {deep_inward}")
    from sim.logging import read_log
    from srbd.experiments.sweep import wilson_ci

    dirs = _run_dirs(paths)
    if not dirs:
        raise FileNotFoundError(f"no walk.json under any of {list(map(str, paths))}")
    seeds, fell_seeds, step_all, step_walk, passages, lanes = [], [], Counter(), Counter(), Counter(), []
    moves, unloaded, force_errors, off_cells = Counter(), Counter(), [], Counter()
    ground, left_seeds, failed_seeds = Counter(), [], []
    miss, miss_off, margins = [], [], []  # m: landed minus swing target, horizontal; capture margins
    backward, off_lane_seeds, onsets, deep_seeds = Counter(), [], [], []
    for d in dirs:
        record = json.loads((d / "walk.json").read_text())
        m, config = record["metrics"], record.get("config", {})
        rows = m["touchdown_log"]
        fell = bool(m["fell"])
        seeds.append(config.get("terrain_seed"))
        if fell:
            fell_seeds.append(config.get("terrain_seed"))
        lateral_max = (m.get("com_position_max_abs") or [None, None])[1]  # absent: the stack never started
        far = lateral_max is not None and lateral_max > off_lane
        if far:
            off_lane_seeds.append(config.get("terrain_seed"))
        known = [r[8] for r in rows if r[8] is not None]  # None: no map when the foot landed
        step_all.update(on=sum(map(bool, known)), n=len(known))
        if not fell:
            step_walk.update(on=sum(map(bool, known)), n=len(known))
        stack = m.get("stack_config", {})
        start = stack.get("standing_time", 0.0) + stack.get("weight_shift_time", 0.0)
        for r in rows:
            if r[8] is not None and r[0] >= start:
                (miss_off if r[8] is False else miss).append(float(np.hypot(r[2] - r[5], r[3] - r[6])))
        # one read of the log for the stance force and the lanes (a field the run did not log is absent)
        fields = ("t", "x", "xref", "mode", "force", "u_cmd")
        full = read_log(d / "log", fields) if (d / "log").is_dir() else {}
        if {"mode", "force", "u_cmd"} <= set(full):
            unloaded_times = unloaded_stance_times(full["t"], full["mode"], full["force"][:, :, 2], events)
            times = [t0 for t0 in unloaded_times if t0 >= start]
            unloaded.update(runs=1, with_one=bool(times), stances=len(times))
            force_errors.append(stance_force_errors(full["t"], full["mode"], full["force"], full["u_cmd"],
                                                    start))
        if "x" in full:
            margins.append(capture_margins(full["t"], full["x"], rows, start))
            if np.any(margins[-1] < -deep_inward):
                deep_seeds.append(config.get("terrain_seed"))
        onset = None
        if far and {"x", "xref", "mode"} <= set(full):  # walk.json's maximum decided; the log says how
            onset = off_lane_onset(full["t"], full["x"][:, 1], full["xref"][:, 1], full["mode"], start,
                                   off_lane)
        lane_run = bool(full) and bool(stack.get("lane_offsets"))
        if lane_run and "xref" in full:
            lanes.append(lane_shares(full["t"], full["xref"][:, 1], start, stack["lane_offsets"]))
            run_moves = lane_moves(full["t"], full["xref"][:, 1], start)
            moves.update(n=len(run_moves), to_0=sum(abs(move[2]) <= 0.01 for move in run_moves))
        # the lane changes at the holes need the CoM and the reference path
        log = full if lane_run and {"x", "xref"} <= set(full) else None
        terrain = run_terrain(config)
        left = False
        if terrain is not None:
            kinds = foothold_ground(terrain, rows)
            ground.update(ground_truth_footholds(terrain, rows, kinds))
            left = left_walkway(terrain, rows, kinds)
            if left:
                left_seeds.append(config.get("terrain_seed"))
            if left or fell:
                failed_seeds.append(config.get("terrain_seed"))
            for u in unsteppable_footholds(terrain, rows, kinds):
                off_cells.update([u["kind"]])
                off_cells[u["kind"] + "_aimed_in_hole"] += u["target_in_hole"]
        if onset is not None:
            onsets.append(onset | {"seed": config.get("terrain_seed"), "failed": fell or left})
        back = backward_steps(rows, start)
        backward.update(steps=len(back), runs=bool(back),
                        failed_runs=bool(back) and (fell or left))
        if terrain is not None and len(terrain.holes):
            for p in hole_passages(terrain, rows, m["time_to_fall_s"] if fell else None, rules, events):
                kind = "straddled" if p["straddled"] else "other"
                passages[kind] += 1
                passages[kind + "_fall_follows"] += p["fall_follows"]
                if log is not None:
                    x0, x1 = terrain.holes[p["hole"]][:2]
                    late = lane_change_at(log["t"], log["x"][:, 0], log["xref"][:, 1], 0.5 * (x0 + x1))
                    passages[kind + "_lane_change"] += bool(late)
                    passages[kind + "_logged"] += late is not None
    n, falls = len(dirs), len(fell_seeds)
    rate, lo, hi = wilson_ci(falls, n)
    failed = len(failed_seeds)
    failed_rate, failed_lo, failed_hi = wilson_ci(failed, n)
    out = {"runs": n, "falls": falls, "fall_rate": rate, "fall_rate_ci95": [lo, hi],
           "fell_seeds": sorted(s for s in fell_seeds if s is not None),
           "left_walkway_seeds": sorted(s for s in left_seeds if s is not None),
           "fell_or_left": failed, "fell_or_left_rate": failed_rate,
           "fell_or_left_ci95": [failed_lo, failed_hi],
           "fell_or_left_seeds": sorted(s for s in failed_seeds if s is not None),
           "ground_truth": {f"{k}_{'steppable' if ok else 'not_steppable'}": ground[(k, ok)]
                            for k in GROUND_KINDS for ok in (True, False)},
           "seeds": sorted(s for s in seeds if s is not None),
           "steppable_fraction": step_all["on"] / step_all["n"] if step_all["n"] else float("nan"),
           "steppable_fraction_walking": step_walk["on"] / step_walk["n"] if step_walk["n"] else float("nan"),
           "footholds": step_all["n"],
           "unsteppable": {k: off_cells[k] for k in UNSTEPPABLE_KINDS}
           | {k + "_aimed_in_hole": off_cells[k + "_aimed_in_hole"] for k in UNSTEPPABLE_KINDS},
           "backward_steps": {k: backward[k] for k in ("steps", "runs", "failed_runs")},
           "off_lane": off_lane, "off_lane_seeds": sorted(s for s in off_lane_seeds if s is not None),
           "off_lane_failed": len(set(off_lane_seeds) & set(failed_seeds)), "off_lane_onsets": onsets,
           "deep_inward": deep_inward, "deep_inward_seeds": sorted(s for s in deep_seeds if s is not None),
           "deep_inward_failed": len(set(deep_seeds) & set(failed_seeds)),
           "passages": {k: passages[k] for k in ("straddled", "straddled_fall_follows", "other",
                                                 "other_fall_follows", "straddled_lane_change",
                                                 "straddled_logged", "other_lane_change", "other_logged")}}
    every = np.asarray(miss + miss_off)
    if len(every):
        off_median = float(np.median(miss_off)) if miss_off else float("nan")
        out["landing_miss"] = {"median": float(np.median(every)), "p90": float(np.percentile(every, 90)),
                               "p99": float(np.percentile(every, 99)), "median_off_steppable": off_median}
    captured = np.concatenate(margins) if margins else np.zeros(0)
    if len(captured):
        out["capture_margin"] = {"n": len(captured), "median": float(np.median(captured)),
                                 "p1": float(np.percentile(captured, 1)),
                                 "p99": float(np.percentile(captured, 99)),
                                 "inward_fraction": float(np.mean(captured < 0))}
    if lanes:
        out["lane_shares_mean"] = {k: float(np.mean([s[k] for s in lanes])) for k in lanes[0]}
        out["lane_runs"] = len(lanes)
        out["lane_moves"], out["lane_moves_to_0"] = moves["n"], moves["to_0"]
    if unloaded["runs"]:
        errors = np.concatenate(force_errors)
        out["unloaded"] = {"runs_logged": unloaded["runs"], "runs_with_one": unloaded["with_one"],
                           "stances": unloaded["stances"]}
        out["normal_force_error"] = {"median": float(np.median(errors)) if len(errors) else float("nan"),
                                     "p90": float(np.percentile(errors, 90)) if len(errors) else float("nan")}
    return out


def compare(batch: dict, baseline: dict) -> float:
    """Two-sided Fisher's exact test p-value of the two summaries' fall counts."""
    from scipy.stats import fisher_exact

    table = [[batch["falls"], batch["runs"] - batch["falls"]],
             [baseline["falls"], baseline["runs"] - baseline["falls"]]]
    return float(fisher_exact(table).pvalue)


def paired(batch: dict, baseline: dict, outcome: str = "fell_seeds") -> dict | None:
    """The two summaries paired by terrain seed (None when they share none): ``common`` seeds, the seeds
    with the ``outcome`` (``"fell_seeds"``, or ``"fell_or_left_seeds"``) ``only_batch`` and
    ``only_baseline``, and the exact McNemar test (two-sided binomial test of the discordant seeds, p = 1
    when there are none). Pairing removes the seeds' own difficulty, which varies far more than the variants
    do."""
    from scipy.stats import binomtest

    common = sorted(set(batch["seeds"]) & set(baseline["seeds"]))
    if not common:
        return None
    fa, fb = set(batch.get(outcome, [])), set(baseline.get(outcome, []))
    only_a = [s for s in common if s in fa and s not in fb]
    only_b = [s for s in common if s in fb and s not in fa]
    k, n = len(only_a), len(only_a) + len(only_b)
    return {"common": len(common), "only_batch": only_a, "only_baseline": only_b,
            "mcnemar_p": float(binomtest(k, n).pvalue) if n else 1.0}


def _print(name: str, s: dict) -> None:
    lo, hi = s["fall_rate_ci95"]
    print(f"{name}: {s['falls']} of {s['runs']} fell ({100 * s['fall_rate']:.0f} %, 95 % Wilson "
          f"{100 * lo:.0f}-{100 * hi:.0f} %), seeds {s['fell_seeds']}")
    if s["left_walkway_seeds"]:
        lo, hi = s["fell_or_left_ci95"]
        print(f"  left the walkway (a foothold beside it; the fall detector does not see it): seeds "
              f"{s['left_walkway_seeds']}; fell or left: {s['fell_or_left']} of {s['runs']} "
              f"({100 * s['fell_or_left_rate']:.0f} %, 95 % Wilson {100 * lo:.0f}-{100 * hi:.0f} %), seeds "
              f"{s['fell_or_left_seeds']}")
    print(f"  footholds steppable {100 * s['steppable_fraction']:.1f} % "
          f"({100 * s['steppable_fraction_walking']:.1f} % on the walking runs)")
    off = s["unsteppable"]
    total_off = sum(off[k] for k in UNSTEPPABLE_KINDS)
    if total_off:
        kinds = ", ".join(f"{k.replace('_', ' ')} {off[k]} ({off[k + '_aimed_in_hole']} aimed into a hole)"
                          for k in UNSTEPPABLE_KINDS if off[k])
        print(f"  footholds off steppable cells {total_off} of {s['footholds']}, by the terrain under them: "
              f"{kinds}")
    g = s["ground_truth"]
    if any(g.values()):
        kinds = ", ".join(f"{k.replace('_', ' ')} {g[k + '_steppable']} + {g[k + '_not_steppable']}"
                          for k in GROUND_KINDS)
        print(f"  footholds by the terrain under them (the map's call steppable + not): {kinds}")
    if "landing_miss" in s:
        lm = s["landing_miss"]
        off_miss = lm["median_off_steppable"]
        off_text = f"off steppable cells median {100 * off_miss:.1f} cm" if np.isfinite(off_miss) else \
            "none off steppable cells"
        print(f"  landing miss (foothold to swing target): median {100 * lm['median']:.1f} cm, "
              f"90th percentile {100 * lm['p90']:.1f} cm, 99th {100 * lm['p99']:.1f} cm; {off_text}")
    if "capture_margin" in s:
        c = s["capture_margin"]
        print(f"  capture margin at touchdown (outward of the CoM's lateral capture point, {c['n']} "
              f"footholds): median {100 * c['median']:.1f} cm, 1st percentile {100 * c['p1']:.1f} cm, 99th "
              f"{100 * c['p99']:.1f} cm; {100 * c['inward_fraction']:.1f} % inward of it")
        if "deep_inward_seeds" in s:
            deep = s["deep_inward_seeds"]
            print(f"    a foothold more than {100 * s['deep_inward']:g} cm inward of it: {len(deep)} of "
                  f"{s['runs']} runs, {s['deep_inward_failed']} of the {s['fell_or_left']} that fell or "
                  f"left; seeds {deep}")
    b = s["backward_steps"]
    print(f"  backward steps (a foot landing more than 0.3 m behind the other along x): {b['steps']}, in "
          f"{b['runs']} of {s['runs']} runs, {b['failed_runs']} of the {s['fell_or_left']} that fell or left")
    far = s["off_lane_seeds"]
    print(f"  far off the lane (CoM more than {s['off_lane']:g} m off its reference): {len(far)} of "
          f"{s['runs']} runs, {s['off_lane_failed']} of the {s['fell_or_left']} that fell or left; "
          f"seeds {far}")
    onsets = s["off_lane_onsets"]
    if onsets:
        fast = [o for o in onsets if abs(o["com_dy"]) > STAGGER]
        failed = sum(o["failed"] for o in onsets)
        print(f"    the CoM itself moved more than {STAGGER:g} m sideways in the second before (a stagger): "
              f"{sum(o['failed'] for o in fast)} of the {failed} logged that fell or left, "
              f"{sum(not o['failed'] for o in fast)} of the {len(onsets) - failed} others")
    p = s["passages"]
    total = p["straddled"] + p["other"]
    if total:
        print(f"  hole passages {total}: straddled {p['straddled']} ({100 * p['straddled'] / total:.0f} %), "
              f"{p['straddled_fall_follows']} followed by a fall; others {p['other']}, "
              f"{p['other_fall_follows']} followed by a fall")
    if p["straddled_logged"] or p["other_logged"]:
        share = [100 * p[k + "_lane_change"] / max(p[k + "_logged"], 1) for k in ("straddled", "other")]
        print(f"  a lane change under way in the 0.5 s before the CoM reaches the hole's centre: "
              f"straddled {p['straddled_lane_change']} of {p['straddled_logged']} ({share[0]:.0f} %), "
              f"others {p['other_lane_change']} of {p['other_logged']} ({share[1]:.0f} %)")
    if "lane_shares_mean" in s:
        shares = ", ".join(f"{k} {100 * v:.1f} %" for k, v in s["lane_shares_mean"].items())
        print(f"  lane reference (mean over {s['lane_runs']} runs): {shares}")
        print(f"  lane moves {s['lane_moves']} ({s['lane_moves'] / s['lane_runs']:.1f} a run), "
              f"{s['lane_moves_to_0']} of them back to lane 0")
    if "unloaded" in s:
        u, e = s["unloaded"], s["normal_force_error"]
        print(f"  unloaded stances: in {u['runs_with_one']} of {u['runs_logged']} logged runs, "
              f"{u['stances']} in all; stance normal force minus the MPC's: median {e['median']:.1f} N, "
              f"90th percentile {e['p90']:.1f} N")


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", help="walk output directories or batch directories holding them")
    parser.add_argument("--against", nargs="+", default=None, help="the baseline batch's directories")
    parser.add_argument("--reach", type=float, default=PassageRules.reach, help="m, along x of a hole")
    parser.add_argument("--after", type=float, default=PassageRules.after, help="s, passage to fall")
    parser.add_argument("--off-lane", type=float, default=0.5, help="m, CoM off its lane reference")
    parser.add_argument("--deep-inward", type=float, default=0.1,
                        help="m, foothold inward of the capture point")
    parser.add_argument("--out", default=None, help="write the summaries as JSON here")
    args = parser.parse_args(argv)
    rules = PassageRules(args.reach, args.after)
    limits = {"off_lane": args.off_lane, "deep_inward": args.deep_inward}
    result = {"batch": batch_summary(args.runs, rules, **limits)}
    _print("batch", result["batch"])
    if args.against:
        result["baseline"] = batch_summary(args.against, rules, **limits)
        _print("baseline", result["baseline"])
        result["fisher_p"] = compare(result["batch"], result["baseline"])
        print(f"Fisher's exact test (two-sided) of the falls: p = {result['fisher_p']:.3f}")
        pair = paired(result["batch"], result["baseline"])
        if pair is not None:
            result["paired"] = pair
            print(f"paired by seed ({pair['common']} seeds in both): only the batch falls on "
                  f"{pair['only_batch']}, only the baseline on {pair['only_baseline']}; exact McNemar "
                  f"p = {pair['mcnemar_p']:.3f}")
            for name, outcome, label in (("fell_or_left", "fell_or_left_seeds", "fell or left the walkway"),
                                         ("off_lane", "off_lane_seeds", "far off the lane"),
                                         ("deep_inward", "deep_inward_seeds",
                                          "a foothold deep inward of the capture point")):
                other = paired(result["batch"], result["baseline"], outcome)
                result["paired_" + name] = other
                print(f"  {label}: only the batch on {other['only_batch']}, only the baseline on "
                      f"{other['only_baseline']}; exact McNemar p = {other['mcnemar_p']:.3f}")
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
