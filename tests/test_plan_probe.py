import json

import numpy as np
import pytest


def _write_run(d, lane_y: float, ticks: int = 200):
    """A ``walk`` run directory with a per-tick log of a CoM at rest over its left foot (0.1 s of double
    support, then left stance) and the lane reference ``lane_y``; its stack is the terrain defaults'."""
    from srbd.closed_loop import WALK_RESIDUALS, WALK_STACK, WALK_TERRAIN

    (d / "log").mkdir(parents=True)
    t = np.arange(ticks) * 0.0005
    x = np.zeros((ticks, 12))
    x[:, :3] = [0.0, 0.1, 0.9]
    xref = np.zeros((ticks, 12))
    xref[:, 1] = lane_y
    mode = np.where(t < 0.05, 0.0, 1.0)
    r = np.tile([0.0, 0.1, 0.0], (ticks, 1))
    np.savez(d / "log" / "chunk_000000.npz", t=t, x=x, xref=xref, mode=mode, r=r)
    overrides = ",".join([WALK_STACK, WALK_RESIDUALS, WALK_TERRAIN])
    (d / "walk.json").write_text(json.dumps({"metrics": {"stack_overrides": overrides}}))


def test_a_wider_clip_pulls_harder_and_an_inactive_clip_changes_nothing(tmp_path, capsys):
    """With the lane at the CoM's own y every clip is inactive and the plans are the same to the last digit
    (the gait's own sway). A CoM 1 m beside its lane: against that plan, the free plan ends nearer the lane
    the wider the clip (0.1, 0.3, 1.0 m). The phase is the time since the stance began (the log's mode
    change at 0.05 s)."""
    from srbd.plan_probe import main, probe

    _write_run(tmp_path / "on", lane_y=0.1)
    on = probe(tmp_path / "on", 0.06)
    assert on["plans"][0]["y"] == on["plans"][1]["y"] == on["plans"][2]["y"] == on["no_pull_y"]
    assert [p["pull"] for p in on["plans"]] == [0.0, 0.0, 0.0]
    _write_run(tmp_path / "off", lane_y=-0.9)
    far = probe(tmp_path / "off", 0.06)
    assert far["stance"] == "left" and far["t"] == pytest.approx(0.06)
    assert far["com_y"] == 0.1 and far["lane_y"] == -0.9
    assert all(p["ok"] for p in far["plans"])
    pulls = [on["plans"][0]["y"][-1] - p["y"][-1] for p in far["plans"]]  # m towards the lane (−y)
    assert 0 < pulls[0] < pulls[1] < pulls[2]
    np.testing.assert_allclose([p["pull"] for p in far["plans"]], pulls, rtol=0, atol=1e-12)
    main([str(tmp_path / "off"), "0.06", "--limits", "0.1", "1.0", "--out", str(tmp_path / "p.json")])
    assert "cm towards the lane" in capsys.readouterr().out
    assert len(json.loads((tmp_path / "p.json").read_text())["plans"]) == 2


def test_probe_refuses_a_run_without_a_log_a_time_past_it_and_a_bad_limit(tmp_path):
    from srbd.plan_probe import probe

    _write_run(tmp_path / "r", lane_y=0.0)
    with pytest.raises(ValueError, match="no single-stance tick"):
        probe(tmp_path / "r", 5.0)
    with pytest.raises(ValueError, match="clip limit"):
        probe(tmp_path / "r", 0.06, limits=(0.0,))
    (tmp_path / "empty" / "log").mkdir(parents=True)
    (tmp_path / "empty" / "walk.json").write_text(json.dumps({"metrics": {"stack_overrides": ""}}))
    with pytest.raises(FileNotFoundError, match="no per-tick log"):
        probe(tmp_path / "empty", 0.0)
