"""Online ridge least-squares residual dynamics (DESIGN.md §3): numpy only, no simulator or robot library."""

from estimation.residual import (
    IMPACT_HANDLING,
    SPARSE_PATTERN,
    STRUCTURES,
    PerStanceEstimator,
    ResidualEstimator,
    ResidualEstimatorConfig,
    residual_label,
    sparsity_pattern,
)

__all__ = [
    "IMPACT_HANDLING",
    "SPARSE_PATTERN",
    "STRUCTURES",
    "PerStanceEstimator",
    "ResidualEstimator",
    "ResidualEstimatorConfig",
    "residual_label",
    "sparsity_pattern",
]
