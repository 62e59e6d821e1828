"""PyBullet Cassie simulator: terrains, loops, springs, pelvis depth camera, state readout, logging.

>>> from sim import CassieSim, Terrain, SimConfig
>>> sim = CassieSim(terrain=Terrain.flat(), dt=0.0005, config=SimConfig())
>>> sim.reset(); sim.step(tau); x = sim.srbd_state()
"""

from sim.cassie_sim import (
    CassieSim,
    ContactEvent,
    DepthFrame,
    FootContact,
    SimConfig,
    default_camera_extrinsics,
)
from sim.logging import TickLogger, read_log
from sim.terrain import Terrain

__all__ = [
    "CassieSim",
    "ContactEvent",
    "DepthFrame",
    "FootContact",
    "SimConfig",
    "Terrain",
    "TickLogger",
    "default_camera_extrinsics",
    "read_log",
]
