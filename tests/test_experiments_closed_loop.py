"""Smoke tests of the closed-loop experiments in quick mode (slow: the notebooks run them in CI already), and
the experiment configs the sweep specs rely on."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from srbd.experiments import mode_switch_error, mpc_nominal, residual_accuracy, residual_smoothness, walk
from srbd.experiments.common import run_experiment

SPECS = Path(__file__).resolve().parents[1] / "srbd" / "experiments" / "specs"


def test_sweep_spec_fields_exist():
    for spec_name, module in (("residual_accuracy_grid.yaml", residual_accuracy),
                              ("walk_terrain_push.yaml", walk), ("walk_push.yaml", walk),
                              ("walk_potholes.yaml", walk)):
        spec = yaml.safe_load((SPECS / spec_name).read_text())
        names = {f.name for f in dataclasses.fields(module.Config)}
        assert set(spec.get("grid", {})) <= names, spec_name
        assert set(spec.get("base", {})) <= names, spec_name
    assert walk.Config(terrain="random_blocks").terrain == "random_blocks"
    with pytest.raises(ValueError):
        walk.Config(terrain="lava")
    with pytest.raises(ValueError, match="residual_use"):
        walk.Config(residual_use="both")
    with pytest.raises(ValueError, match="impact_handling"):
        walk.Config(impact_handling="ignore")
    stairs = walk.make_terrain("stairs", 0)
    edges = np.flatnonzero(np.abs(np.diff(stairs.height(np.linspace(0.0, 9.0, 9001), np.zeros(9001)))) > 0.02)
    assert len(edges) == 12  # 5 cm up and down, three times


def test_walk_stack_option_that_the_terrain_options_would_replace_is_refused():
    """With ``terrain_adapt`` the terrain options follow ``--stack``: a stack option they set to another
    value would be replaced without a word, so the config refuses it; the base options the terrain options
    are meant to replace, options they do not set and equal values pass, as does the same option after
    ``WALK_TERRAIN`` without ``terrain_adapt`` (which the built override string then keeps)."""
    from srbd.closed_loop import WALK_RESIDUALS, WALK_STACK, WALK_TERRAIN, stack_config

    base = WALK_STACK + "," + WALK_RESIDUALS
    for extra in ("foothold_fallback_radius=0.3", "swing_target_from_map=true", "mpc__fz_min=100.0",
                  "lane_sweep=true"):  # (valid only with the lanes the terrain options add)
        walk.Config(terrain="potholes", terrain_adapt=True, stack=base + "," + extra)
    for extra in ("swing_target_from_map=false", "mpc__fz_min=0", "lane_offsets=0;0.2;-0.2",
                  "foothold_fallback=cell"):
        with pytest.raises(ValueError, match=extra.split("=")[0]):
            walk.Config(terrain="potholes", terrain_adapt=True, stack=base + "," + extra)
    walk.Config(terrain="potholes", terrain_adapt=False, stack=base + "," + WALK_TERRAIN + ",mpc__fz_min=0")
    assert stack_config(base + "," + WALK_TERRAIN + ",mpc__fz_min=0").mpc.fz_min == 0.0
    assert stack_config(base + ",mpc__fz_min=0," + WALK_TERRAIN).mpc.fz_min == 100.0  # what was refused
    with pytest.raises(ValueError, match="lane_sweep needs lane_offsets"):
        stack_config(base + ",lane_sweep=true")  # alone, without the terrain options' lanes


def _run(module, name, tmp_path):
    record = run_experiment(name, module.run, module.Config.quick(), out=tmp_path, quick=True, progress=False)
    assert (tmp_path / f"{name}.png").exists()
    assert json.loads((tmp_path / f"{name}.json").read_text())["metrics"]
    return record["metrics"]


@pytest.mark.slow
def test_mpc_nominal_quick(tmp_path):
    m = _run(mpc_nominal, "mpc_nominal", tmp_path)
    assert m["steps"] >= 1
    assert (m["time_to_fall_s"] is None) == (not m["fell"])
    assert (tmp_path / "log").is_dir()


@pytest.mark.slow
def test_residual_accuracy_quick(tmp_path):
    m = _run(residual_accuracy, "residual_accuracy", tmp_path)
    med = m["median_error"]
    # the residual models predict better than the nominal one mid-stride (the report's Fig. 3)
    assert med["dense"]["mid_stride"] < med["nominal"]["mid_stride"]
    assert med["sparse"]["mid_stride"] < med["nominal"]["mid_stride"]
    assert len(m["sweep"]) == 2 * 2 * 2
    # the replayed (140, 0.2) entry reproduces the online estimator's error
    row = next(r for r in m["sweep"]
               if r["structure"] == "dense" and r["window"] == 140 and r["ridge"] == 0.2)
    # (rel 1e-2: the replay's first sample has no prior estimate, NaN, and is left out of its median)
    assert row["median_mid_stride"] == pytest.approx(med["dense"]["mid_stride"], rel=1e-2)


@pytest.mark.slow
def test_residual_smoothness_quick(tmp_path):
    m = _run(residual_smoothness, "residual_smoothness", tmp_path)
    assert m["steps_shown"] >= 1
    for s in ("dense", "sparse"):
        assert m["delta_B"][s]["bound"] >= m["delta_B"][s]["mid_stride"]["median"] >= 0


@pytest.mark.slow
def test_mode_switch_error_quick(tmp_path):
    m = _run(mode_switch_error, "mode_switch_error", tmp_path)
    gap = m["median_error_between_switch_and_footfall"]
    # wrong dynamics between the early switch and the footfall: the nominal model is far off, the residual
    # model adapts (the report's Fig. 6)
    assert gap["nominal_wrong"] > gap["nominal_correct"]
    assert gap["residual_wrong"] < gap["nominal_wrong"]
    assert np.isclose(m["footfall_time_s"] - m["wrong_switch_time_s"], 0.05)


@pytest.mark.slow
def test_walk_quick(tmp_path):
    m = _run(walk, "walk", tmp_path)
    assert m["commanded_speed"] == 0.5
    assert m["steps"] >= 1
    assert (tmp_path / "walk.gif").exists()


def test_switch_cost_ratio_compares_each_stances_first_solve_with_its_next():
    """``mpc_switch_cost_ratio_*`` on a synthetic log: three stances whose first solves cost 40, 5 and 60
    against 5 in the rest of each stance; the first stance after the take-over has no earlier solve to
    switch from, a failed next solve drops its stance, and a log without costs gives no ratio."""
    from types import SimpleNamespace

    from srbd.closed_loop import tracking_metrics

    n = 48
    mode = np.repeat([1.0, -1.0, 1.0, -1.0], 12)
    solved = np.zeros(n)
    solved[::3] = 1.0  # solves at each stance's ticks 0, 3, 6, 9
    cost = np.where(solved > 0, 5.0, 0.0)
    cost[[12, 24, 36]] = (40.0, 5.0, 60.0)
    ok = np.ones(n)
    ok[39] = 0.0  # the last stance's second solve failed
    cost[39] = 0.0
    log = {"t": np.arange(n) * 0.005, "mode": mode, "mpc_solved": solved, "x": np.zeros((n, 12)),
           "xdes": np.zeros((n, 12)), "xref": np.zeros((n, 12)), "mpc_solve_time": np.full(n, 1e-3),
           "mpc_ok": ok, "mpc_cost": cost}
    out = tracking_metrics(SimpleNamespace(log=log), 0.0)
    assert out["mpc_switch_cost_ratio_median"] == pytest.approx(np.median([8.0, 1.0]))
    assert out["mpc_switch_cost_ratio_over_5"] == pytest.approx(0.5)
    del log["mpc_cost"]
    assert "mpc_switch_cost_ratio_median" not in tracking_metrics(SimpleNamespace(log=log), 0.0)


def test_plan_error_is_the_departure_from_the_followed_plan_one_period_after_each_solve():
    """``tracking_metrics``' ``plan_error_*`` on a synthetic log: the robot drifts from each plan at a known
    rate per stance; the error is read on the last tick before the next solve; a period spanning the
    touchdown (stance change) is left out, as is the last solve (no next one)."""
    from types import SimpleNamespace

    from srbd.closed_loop import tracking_metrics

    n = 40
    mode = np.where(np.arange(n) < 20, 1.0, -1.0)  # left stance, touchdown at tick 20, right stance
    solved = np.zeros(n)
    solved[[0, 4, 8, 12, 16, 18, 22, 24, 28, 32, 36]] = 1.0  # the period 18-21 spans the touchdown
    x = np.zeros((n, 12))
    last = 0
    for k in range(n):
        last = k if solved[k] else last
        x[k, 7] = x[k, 9] = (0.1 if mode[k] > 0 else 0.3) * (k - last)  # departure since the last solve
    log = {"t": np.arange(n) * 0.005, "mode": mode, "mpc_solved": solved, "x": x, "xdes": np.zeros((n, 12)),
           "xref": np.zeros((n, 12)), "mpc_solve_time": np.full(n, 1e-3), "mpc_ok": np.ones(n)}
    out = tracking_metrics(SimpleNamespace(log=log), 0.0)
    left = [0.3, 0.3, 0.3, 0.3, 0.1]  # periods 0-3, 4-7, 8-11, 12-15 and 16-17
    right = [0.3, 0.9, 0.9, 0.9]  # 22-23, 24-27, 28-31, 32-35
    for stance, errors in (("left", left), ("right", right)):
        rms = np.sqrt(np.mean(np.square(errors)))
        assert out[f"plan_error_velocity_rms_{stance}"] == pytest.approx([0.0, rms, 0.0])
        assert out[f"plan_error_omega_rms_{stance}"] == pytest.approx([rms, 0.0, 0.0])
