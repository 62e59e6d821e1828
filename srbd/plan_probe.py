"""The MPC's free plan from a logged moment of a ``walk`` run, the lateral reference clipped at each limit.

``python -m srbd.plan_probe RUN_DIR T [--limits 0.1 0.3 1.0] [--out probe.json]``

A ``walk`` run keeps, per tick, the state ``x``, the reference ``xref`` (its y the lane reference before the
``lateral_error_limit`` clip), the stance ``mode`` and the planned stance foot ``r``. At the first
single-stance tick from ``T`` s this rebuilds the run's MPC (``stack_overrides`` in its ``walk.json``) and
solves it free (no foothold pins, no residuals, flat ground at the stance foot) from that state, with the
reference y clipped to within each limit of the CoM y, as the stack's ``_mpc_reference`` does, and once with
the reference at the CoM's own y (no pull: the gait's own sway). Each plan's *pull* is how much nearer the
lane reference it ends the horizon than that one: how hard the carrot pulls a CoM that is off its lane.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def probe(run_dir, t: float, limits=(0.1, 0.3, 1.0), lane_y: float | None = None) -> dict:
    """The plans from the run's first single-stance tick at or after ``t`` s, one per clip limit (m).

    ``lane_y`` (m): the lane reference y to use instead of the logged one. Returns the tick's time, CoM y and
    lateral velocity, lane reference y, stance, and per limit the planned CoM y at 0.25, 0.5, 0.75 s and at
    the horizon's end, its pull towards the lane (m, against the plan with no pull) and the free footholds'
    y."""
    from sim.logging import read_log
    from srbd.closed_loop import stack_config
    from srbd.stack import ControllerStack

    if any(not limit > 0 for limit in limits):
        raise ValueError(f"a clip limit must be > 0 m, got {list(limits)}")
    run_dir = Path(run_dir)
    record = json.loads((run_dir / "walk.json").read_text())
    log = read_log(run_dir / "log", ("t", "x", "xref", "mode", "r"))
    if not log:
        raise FileNotFoundError(f"{run_dir} has no per-tick log")
    after = np.flatnonzero((log["t"] >= t) & (log["mode"] != 0))
    if not len(after):
        raise ValueError(f"no single-stance tick at or after t = {t} s in {run_dir}")
    i = int(after[0])
    # the stance's phase: the time since the mode last changed
    changed = np.flatnonzero(log["mode"][: i + 1] != log["mode"][i])
    start = log["t"][changed[-1] + 1] if len(changed) else log["t"][0]
    x, mode, foot = log["x"][i], int(log["mode"][i]), log["r"][i]
    lane = float(log["xref"][i, 1]) if lane_y is None else float(lane_y)
    config = stack_config(record["metrics"]["stack_overrides"])
    mpc = ControllerStack(config).mpc.mpc
    stance = "left" if mode > 0 else "right"
    horizon = config.mpc.n_modes * config.mpc.mode_duration

    def plan(ref_y):
        sol = mpc.solve(x, phase=float(log["t"][i] - start), stance=stance, stance_foot=foot,
                        velocity=(config.speed, config.lateral_speed),
                        reference_xy=np.array([log["xref"][i, 0], ref_y]))
        if not sol.ok:
            return None
        ys = [float(sol.state_at(s)[1]) for s in (0.25, 0.5, 0.75, horizon - 1e-6)]
        return ys, [float(v) for v in sol.footholds[1:, 1]]

    still = plan(float(x[1]))
    towards = np.sign(lane - x[1])
    plans = []
    for limit in limits:
        got = plan(float(np.clip(lane, x[1] - limit, x[1] + limit)))
        if got is None or still is None:
            plans.append({"limit": float(limit), "ok": False})
            continue
        plans.append({"limit": float(limit), "ok": True, "y": got[0], "footholds_y": got[1],
                      "pull": float(towards * (got[0][-1] - still[0][-1]))})
    return {"t": float(log["t"][i]), "com_y": float(x[1]), "com_vy": float(x[7]), "lane_y": lane,
            "stance": stance, "horizon_s": horizon, "no_pull_y": None if still is None else still[0],
            "plans": plans}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", help="a walk output directory with its per-tick log")
    parser.add_argument("t", type=float, help="s: the first single-stance tick from here")
    parser.add_argument("--limits", type=float, nargs="+", default=[0.1, 0.3, 1.0], help="m, clip limits")
    parser.add_argument("--out", default=None, help="write the result as JSON here")
    args = parser.parse_args(argv)
    result = probe(args.run, args.t, args.limits)
    print(f"t = {result['t']:.3f} s, {result['stance']} stance: CoM y {result['com_y']:.3f} m "
          f"(v_y {result['com_vy']:.2f} m/s), lane reference y {result['lane_y']:.3f} m")
    for p in result["plans"]:
        if not p["ok"]:
            print(f"  clip {p['limit']:.2f} m: the solve failed")
            continue
        print(f"  clip {p['limit']:.2f} m: planned CoM y at 0.25 / 0.5 / 0.75 / {result['horizon_s']:.2f} s "
              f"{' / '.join(f'{v:.3f}' for v in p['y'])} m, pulled {100 * p['pull']:.1f} cm towards the "
              f"lane; footholds y {' / '.join(f'{v:.3f}' for v in p['footholds_y'])} m")
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
