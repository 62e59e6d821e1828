"""Fixtures shared by the tests."""

import pytest

from srbd import SrbdParams


@pytest.fixture(scope="session")
def cassie_rounded_params():
    """Cassie's SRBD numbers (from srbd.cassie at height 0.95 m, feet 0.27 m apart), rounded."""
    return SrbdParams(
        mass=32.94,
        inertia=[[2.037, 0.0, -0.421], [0.0, 1.740, 0.0], [-0.421, 0.0, 0.912]],
        com=[0.0, 0.0, 0.829],
        feet=[[0.0, 0.135, 0.0], [0.0, -0.135, 0.0]],
    )
