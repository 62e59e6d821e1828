# Residual estimator window N x ridge lambda, closed loop, for srbd.experiments.residual_accuracy (Fig. 3).
#   python -m srbd.experiments.sweep residual_accuracy_grid [--quick] [--workers K | --address HEAD:6379]
# Report defaults: N = 140 samples at 2 kHz, lambda = 0.2 (Config fields `window`, `ridge`).
# The experiment already replays its own N x lambda grid offline on ONE recorded run (sweep_windows x
# sweep_ridges); this sweep is the closed-loop counterpart: the residuals are fed to the MPC
# (stack residuals=true), so N and lambda change the walking itself (fell, steps, tracking, online error).
# The offline replay is cut to the run's own (N, lambda) to save time. The experiment draws no random numbers,
# so one seed per point.
experiment: residual_accuracy
quick: false
base:
  stack: "stance_force=track,com_tracking=true,residuals=true"
  sweep_windows: [140]
  sweep_ridges: [0.2]
grid:
  window: [35, 70, 140, 280]
  ridge: [0.02, 0.2, 2.0]
seeds: 1
timeout_s: 1800
# the per-tick closed-loop logs (~2 MB per simulated second) are not kept; drop this line to keep them
exclude_files: ["log/*"]
metrics: [run.fell, run.steps, median_error.dense.mid_stride, median_error.sparse.mid_stride,
          median_error.nominal.mid_stride, improvement_mid_stride.sparse]
