"""What comes first before a fall: the events of ``walk`` runs, classified (issue 11's diagnosis).

``python -m srbd.fall_events RUN_DIR [RUN_DIR ...] [--window 5] [--out events.json]``

A run directory is a ``walk`` experiment's output: ``walk.json`` and, if kept, the per-tick ``log``. For each
run this finds the first time of each event in the ``window`` s before the fall (in the last ``window`` s
of one that walks, the same length of exposure):

- ``wide_step``: a foothold more than ``wide`` m (0.6) across the walk (world y; the walk runs along +x)
  from the previous one;
- ``crossed_step``: a foothold less than ``crossed`` m (0.05) on its own side of the previous (stance) one;
- ``unsteppable_foothold``: a foot landed on a cell perception's map did not call steppable;
- ``late_touchdown``: a step longer than ``late`` s (0.4; the walking step is 0.33-0.35 s);
- ``mpc_failure_streak``: ``streak`` (3) MPC solves in a row that failed (needs the per-tick log);
- ``straddle``: two consecutive footholds with a hole between them: the ground somewhere on the segment
  joining them, more than ``foot_clearance`` m (0.03) from either foot, lies more than ``straddle_depth`` m
  (0.02) below the ground under the lower foot (needs the terrain: rebuilt from the run's ``config``,
  ``terrain`` and ``terrain_seed``, as ``srbd.experiments.walk.make_terrain`` builds it);
- ``unloaded_stance``: a single stance in which the stance foot's measured normal force stays below
  ``unloaded_force`` N (60, a fifth of the weight) for ``unloaded_time`` s (0.04) or longer, not counting
  its first ``unloaded_grace`` s (0.05, the foot loading after touchdown): the robot hops or its stance leg
  loses the ground, and no lateral force holds the CoM (needs the per-tick log).

A fall is filed under its earliest event. The summary counts that, how many falls show each event, and how
many walking runs show it (an event as common in the runs that walk says little about the falls).
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

EVENTS = ("wide_step", "crossed_step", "unsteppable_foothold", "late_touchdown", "mpc_failure_streak",
          "straddle", "unloaded_stance")


@dataclass(frozen=True)
class EventRules:
    """Thresholds of the events: ``wide`` (m), ``crossed`` (m), ``late`` (s), ``streak`` (solves),
    ``straddle_depth`` and ``foot_clearance`` (m), ``unloaded_force`` (N), ``unloaded_time`` and
    ``unloaded_grace`` (s)."""

    wide: float = 0.6
    crossed: float = 0.05
    late: float = 0.4
    streak: int = 3
    straddle_depth: float = 0.02
    foot_clearance: float = 0.03
    unloaded_force: float = 60.0
    unloaded_time: float = 0.04
    unloaded_grace: float = 0.05

    def __post_init__(self):
        if not (self.wide > 0 and self.late > 0 and self.streak >= 1 and np.isfinite(self.crossed)
                and self.straddle_depth > 0 and self.foot_clearance >= 0 and self.unloaded_force > 0
                and self.unloaded_time > 0 and self.unloaded_grace >= 0):
            raise ValueError("EventRules needs wide > 0, late > 0, streak >= 1, finite crossed, "
                             "straddle_depth > 0, foot_clearance >= 0, unloaded_force > 0, "
                             f"unloaded_time > 0, unloaded_grace >= 0: {self}")


def straddles(terrain, a, b, rules: EventRules = EventRules(), samples: int = 41) -> bool:
    """A hole lies between the footholds ``a`` and ``b`` (world xy, m) on ``terrain`` (``height(x, y)``):
    the ground on the segment between them, beyond ``rules.foot_clearance`` of either foot, dips more than
    ``rules.straddle_depth`` below the ground under the lower foot."""
    a, b = np.asarray(a, float)[:2], np.asarray(b, float)[:2]
    length = float(np.linalg.norm(b - a))
    if length <= 2 * rules.foot_clearance:
        return False
    s = np.linspace(rules.foot_clearance / length, 1 - rules.foot_clearance / length, samples)
    pts = a + s[:, None] * (b - a)
    ground = np.asarray(terrain.height(pts[:, 0], pts[:, 1]))
    feet = min(float(terrain.height(a[0], a[1])), float(terrain.height(b[0], b[1])))
    return bool(ground.min() < feet - rules.straddle_depth)


def failure_streak_times(t, solved, ok, streak: int) -> list[float]:
    """Times (s) at which ``streak`` consecutive MPC solves have failed: the ``streak``-th solve of each run
    of failures. ``t``, ``solved``, ``ok`` (ticks,): per-tick time, a solve happened, it succeeded."""
    t, solved, ok = (np.asarray(a) for a in (t, solved, ok))
    times, run = [], 0
    for t_, good in zip(t[solved > 0.5], ok[solved > 0.5]):
        run = 0 if good > 0.5 else run + 1
        if run == streak:
            times.append(float(t_))
    return times


def unloaded_stance_times(t, mode, normal_force, rules: EventRules = EventRules()) -> list[float]:
    """Start times (s) of the single stances with an unloaded stretch (``unloaded_stance`` in the module
    docstring). ``t`` (ticks,) s; ``mode`` (ticks,) +1 left stance, -1 right, 0 double support;
    ``normal_force`` (ticks, 2) N, measured on the left and right foot."""
    t, mode, normal_force = np.asarray(t, float), np.asarray(mode, float), np.asarray(normal_force, float)
    if len(t) < 2:
        return []
    dt = float(np.median(np.diff(t)))
    starts = np.flatnonzero(np.diff(mode, prepend=np.nan) != 0)
    ends = np.append(starts[1:], len(t))
    times = []
    for a, b in zip(starts, ends):
        if mode[a] == 0:
            continue
        fz = normal_force[a:b, 0 if mode[a] > 0 else 1]
        low = (fz < rules.unloaded_force) & (t[a:b] >= t[a] + rules.unloaded_grace)
        # the longest run of unloaded ticks
        edges = np.diff(np.concatenate([[0], low.astype(int), [0]]))
        runs = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
        if len(runs) and runs.max() * dt >= rules.unloaded_time - 1e-9:
            times.append(float(t[a]))
    return times


def run_events(metrics: dict, log: dict | None = None, window: float = 5.0,
               rules: EventRules = EventRules(), terrain=None) -> dict[str, float]:
    """``{event: first time (s)}``, in time order, of one run from its ``walk.json`` ``metrics``, optional
    per-tick ``log`` (``sim.logging.read_log``) and optional ``terrain`` (``sim.terrain.Terrain``; without
    it no ``straddle``): within ``window`` s before the fall, or the last ``window`` s of a run that walks
    (the same exposure; ``np.inf`` for the whole run)."""
    end = float(metrics["time_to_fall_s"]) if metrics["fell"] else float(metrics["duration_s"])
    start = end - window
    touchdowns = metrics["touchdown_log"]  # t, foot, landed x y z, target x y z, steppable, flat
    events: dict[str, float] = {}
    for prev, row in zip(touchdowns, touchdowns[1:]):
        t = float(row[0])
        if t < start:
            continue
        across = float(row[3]) - float(prev[3])
        side = 1.0 if row[1] == "left" else -1.0
        if abs(across) > rules.wide:
            events.setdefault("wide_step", t)
        if side * across < rules.crossed:
            events.setdefault("crossed_step", t)
        if row[8] is False:
            events.setdefault("unsteppable_foothold", t)
        if t - float(prev[0]) > rules.late:
            events.setdefault("late_touchdown", t)
        if terrain is not None and "straddle" not in events and straddles(terrain, prev[2:4], row[2:4],
                                                                          rules):
            events["straddle"] = t
    if log and "mpc_solved" in log:
        streaks = [s for s in failure_streak_times(log["t"], log["mpc_solved"], log["mpc_ok"], rules.streak)
                   if s >= start]
        if streaks:
            events["mpc_failure_streak"] = streaks[0]
    if log and "force" in log and "mode" in log:
        unloaded = [s for s in unloaded_stance_times(log["t"], log["mode"], log["force"][:, :, 2], rules)
                    if start <= s <= end]
        if unloaded:
            events["unloaded_stance"] = unloaded[0]
    return dict(sorted(events.items(), key=lambda kv: kv[1]))


def run_terrain(config: dict):
    """The terrain a ``walk`` run walked on, rebuilt from its ``config`` (``terrain``, ``terrain_seed``), or
    None when the config does not name one."""
    if "terrain" not in config:
        return None
    from srbd.experiments.walk import make_terrain

    return make_terrain(config["terrain"], config.get("terrain_seed", 0))


def classify(run_dirs, window: float = 5.0, rules: EventRules = EventRules()) -> dict:
    """Events of every run in ``run_dirs`` and the summary (see the module docstring); directories without
    a ``walk.json`` (unfinished runs) are listed under ``skipped``."""
    from sim.logging import read_log

    runs, first, in_falls, in_walks, skipped = {}, Counter(), Counter(), Counter(), []
    n_falls = n_walks = 0
    for d in map(Path, run_dirs):
        path = d / "walk.json"
        if not path.is_file():  # an unfinished run, or not a walk output
            skipped.append(str(d))
            continue
        record = json.loads(path.read_text())
        metrics = record["metrics"]
        log = (read_log(d / "log", ("t", "mpc_solved", "mpc_ok", "mode", "force")) if (d / "log").is_dir()
               else None)
        events = run_events(metrics, log, window, rules, run_terrain(record.get("config", {})))
        runs[str(d)] = {"fell": bool(metrics["fell"]), "time_to_fall_s": metrics.get("time_to_fall_s"),
                        "terrain": metrics.get("terrain"), "has_log": bool(log), "events": events}
        if metrics["fell"]:
            n_falls += 1
            in_falls.update(events.keys())
            if events:
                first[next(iter(events))] += 1
        else:
            n_walks += 1
            in_walks.update(events.keys())
    if not runs:
        raise FileNotFoundError(f"no walk.json in any of the {len(skipped)} directories given")
    return {"window_s": window, "rules": asdict(rules), "runs": runs, "skipped": skipped,
            "falls": n_falls, "walks": n_walks, "first_event_of_falls": dict(first),
            "falls_with_event": dict(in_falls), "walks_with_event": dict(in_walks)}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", help="walk output directories")
    parser.add_argument("--window", type=float, default=5.0, help="s before the fall")
    parser.add_argument("--out", default=None, help="write the whole classification as JSON here")
    args = parser.parse_args(argv)
    result = classify(args.runs, args.window)
    for d, r in result["runs"].items():
        status = f"fell at {r['time_to_fall_s']:.1f} s" if r["fell"] else "walked"
        events = ", ".join(f"{k} {v:.2f}" for k, v in r["events"].items()) or "-"
        print(f"{d}: {status}{'' if r['has_log'] else ' (no per-tick log)'}: {events}")
    if result["skipped"]:
        print(f"skipped {len(result['skipped'])} directories without walk.json (unfinished runs?)")
    print(f"{result['falls']} falls, {result['walks']} runs that walk")
    for name in EVENTS:
        print(f"  {name:22s} first in {result['first_event_of_falls'].get(name, 0):3d} falls, "
              f"in {result['falls_with_event'].get(name, 0):3d} falls, "
              f"in {result['walks_with_event'].get(name, 0):3d} walking runs")
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
