"""Cassie description, single-rigid-body dynamics and the experiments."""

__all__ = ["SrbdModel", "SrbdParams"]


def __getattr__(name):  # lazy: importing srbd does not import casadi/pinocchio
    if name == "SrbdParams":
        from srbd.params import SrbdParams

        return SrbdParams
    if name == "SrbdModel":
        from srbd.model import SrbdModel

        return SrbdModel
    raise AttributeError(f"module 'srbd' has no attribute {name!r}")
