"""Cassie description, single-rigid-body dynamics and the experiments."""
