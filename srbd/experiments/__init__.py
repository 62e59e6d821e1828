"""Runnable experiments, one per figure of the report plus our own: ``python -m srbd.experiments.<name>``."""

EXPERIMENTS = (
    "mpc_nominal",
    "residual_accuracy",
    "residual_smoothness",
    "calibration_noise",
    "mode_switch_error",
    "walk",
    "stand",
    "step_in_place",
    "benchmark",
)
