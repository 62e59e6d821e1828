"""The shared experiment CLI: every Config field is an option, the JSON record is complete."""

import dataclasses
import json

import numpy as np
import pytest

from srbd.experiments.common import config_from_overrides, experiment_main, to_jsonable


@dataclasses.dataclass(frozen=True)
class _Config:
    steps: int = 10
    gain: float = 1.5
    mode: str = "dense"
    enabled: bool = True
    sizes: tuple[float, ...] = (1.0, 2.0)

    @classmethod
    def quick(cls):
        return cls(steps=2)


def _run(config, out, seed, progress=True):
    rng = np.random.default_rng(seed)
    (out / "marker.txt").write_text("x")
    return {"value": float(rng.normal()) * config.gain, "steps": config.steps, "nan": float("nan")}


def test_cli_overrides_and_record(tmp_path):
    record = experiment_main(
        "demo", _Config, _run, ["--out", str(tmp_path), "--quick", "--gain", "3", "--sizes", "0.5,4",
                                "--enabled", "false", "--seed", "7"]
    )
    saved = json.loads((tmp_path / "demo.json").read_text())
    assert saved["config"] == {
        "steps": 2, "gain": 3.0, "mode": "dense", "enabled": False, "sizes": [0.5, 4.0]
    }
    assert saved["seed"] == 7 and saved["quick"] is True
    assert saved["metrics"]["nan"] is None  # NaN is written as null, never as invalid JSON
    expected = float(np.random.default_rng(7).normal()) * 3.0
    assert saved["metrics"]["value"] == pytest.approx(expected)
    assert record["metrics"]["steps"] == 2
    assert "cpu" in saved["machine"] and "numpy" in saved["machine"]["versions"]
    assert saved["machine"]["versions"]["pybullet"] != "?"


def test_unknown_parameter_is_rejected():
    with pytest.raises(ValueError, match="no parameter 'gian'"):
        config_from_overrides(_Config, _Config(), {"gian": "2"})


def test_jsonable_handles_numpy():
    assert to_jsonable({"a": np.arange(3), "b": np.float32(2.5), "c": np.bool_(True)}) == {
        "a": [0, 1, 2], "b": 2.5, "c": True}
