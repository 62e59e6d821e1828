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

    ``hold``: a joint PD about the standing pose (kp 1000 N·m/rad, kd 20 N·m·s/rad; foot 300, 3) keeps the
    robot on its feet for ~1.5 s (it slowly tips over its toes: no balance control), and the sim is reset
    whenever it falls (``resets`` counts them), so the contacts are those of standing, both feet down.
    ``camera_every``: render the depth camera every that many seconds of sim time (e.g. 0.01 = 100 Hz).
    Returns steps, frames, resets, wall time, ``steps_per_s``, ``real_time_factor``, ``step_ms`` (mean per
    step without rendering, including the readout and the hold PD), ``physics_ms`` (mean ``stepSimulation``
    alone) and ``render_ms`` (mean per frame)."""
    if seconds <= 0:
        raise ValueError(f"seconds must be > 0, got {seconds}")
    with CassieSim(terrain or Terrain.flat(), config=config) as sim:
        sim.reset()
        q0, _ = sim.state()
        iq = np.array([sim.cassie.joint_q_index(j) for j in sim.actuated])
        iv = sim.actuated_v
        kp = np.array([1000.0, 1000.0, 1000.0, 1000.0, 300.0] * 2)
        kd = np.array([20.0, 20.0, 20.0, 20.0, 3.0] * 2)
        n = int(round(seconds / sim.dt))
        resets = 0
        every = None if camera_every is None else max(1, int(round(camera_every / sim.dt)))
        frames, t_render = 0, 0.0
        t0 = time.perf_counter()
        phys0 = sim.physics_wall_time
        for k in range(n):
            tau = None
            if hold:
                q, v = sim.state()
                tau = kp * (q0[iq] - q[iq]) - kd * v[iv]
            if not sim.step(tau):
                sim.reset()
                resets += 1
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
            "physics_ms": 1e3 * (sim.physics_wall_time - phys0) / n,
            "render_ms": 1e3 * t_render / frames if frames else float("nan"),
            "resets": resets,
        }


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    seconds = float(argv[0]) if argv else 2.0
    for every in (None, 0.01):
        r = sim_rate(seconds, camera_every=every)
        label = "bare" if every is None else f"camera 64x48 every {every * 1e3:.0f} ms"
        print(f"{label:28s} {r['steps_per_s']:8.0f} steps/s  real-time x{r['real_time_factor']:.2f}  "
              f"step {r['step_ms']:.3f} ms (physics {r['physics_ms']:.3f})  render {r['render_ms']:.2f} ms  "
              f"resets={r['resets']}")


if __name__ == "__main__":
    main()
