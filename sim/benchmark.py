"""Simulator throughput: steps per second bare (contact + loops + readout) and with the pelvis depth camera.

``python -m sim.benchmark [seconds]`` prints both figures.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from sim.cassie_sim import CassieSim, SimConfig
from sim.terrain import Terrain

__all__ = ["sim_rate"]


def sim_rate(seconds: float = 2.0, camera_every: float | None = None, terrain: Terrain | None = None,
             config: SimConfig | None = None, hold: bool = True) -> dict:
    """Step Cassie for ``seconds`` of sim time from the standing pose and time it (wall clock).

    ``hold``: a joint PD (kp 200, kd 5 N·m/rad at the actuated joints, about the initial pose) keeps the
    robot on its feet, so the contacts are those of standing (zero torque would fall and lie down).
    ``camera_every``: render the depth camera every that many seconds of sim time (e.g. 0.01 = 100 Hz).
    Returns steps, frames, wall time, ``steps_per_s``, ``real_time_factor``, ``step_ms`` (mean per step
    without rendering) and ``render_ms`` (mean per frame)."""
    if seconds <= 0:
        raise ValueError(f"seconds must be > 0, got {seconds}")
    with CassieSim(terrain or Terrain.flat(), config=config) as sim:
        sim.reset()
        q0, _ = sim.state()
        iq = np.array([sim.cassie.joint_q_index(j) for j in sim.actuated])
        iv = sim.actuated_v
        n = int(round(seconds / sim.dt))
        every = None if camera_every is None else max(1, int(round(camera_every / sim.dt)))
        frames, t_render = 0, 0.0
        t0 = time.perf_counter()
        for k in range(n):
            tau = None
            if hold:
                q, v = sim.state()
                tau = 200.0 * (q0[iq] - q[iq]) - 5.0 * v[iv]
            sim.step(tau)
            if every is not None and (k + 1) % every == 0:
                t1 = time.perf_counter()
                sim.depth_image()
                t_render += time.perf_counter() - t1
                frames += 1
        wall = time.perf_counter() - t0
        return {
            "steps": n,
            "frames": frames,
            "wall_s": wall,
            "steps_per_s": n / wall,
            "real_time_factor": n * sim.dt / wall,
            "step_ms": 1e3 * (wall - t_render) / n,
            "render_ms": 1e3 * t_render / frames if frames else float("nan"),
            "fallen": sim.fallen,
        }


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    seconds = float(argv[0]) if argv else 2.0
    for every in (None, 0.01):
        r = sim_rate(seconds, camera_every=every)
        label = "bare" if every is None else f"camera 64x48 every {every * 1e3:.0f} ms"
        print(f"{label:28s} {r['steps_per_s']:8.0f} steps/s  real-time x{r['real_time_factor']:.2f}  "
              f"step {r['step_ms']:.3f} ms  render {r['render_ms']:.2f} ms  fallen={r['fallen']}")


if __name__ == "__main__":
    main()
