"""Optimal control: gait schedule, collocation MPC QP (CasADi -> Clarabel/OSQP), operational space control.

Exports are lazy, so ``import ocp`` is cheap; ``ocp.SrbdMpc`` etc. import their module on first use.
"""

_EXPORTS = {
    "GaitSchedule": "ocp.gait",
    "GaitPlan": "ocp.gait",
    "MpcConfig": "ocp.config",
    "SrbdMpc": "ocp.mpc",
    "MpcSolution": "ocp.mpc",
    "CollocationQp": "ocp.transcription",
    "QpData": "ocp.transcription",
    "ClarabelAdapter": "ocp.solvers",
    "OsqpAdapter": "ocp.solvers",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'ocp' has no attribute {name!r}")
