# Residual estimator window N x ridge lambda for the residual_accuracy experiment (report Fig. 3).
#   python -m srbd.experiments.sweep residual_accuracy_grid [--workers K | --address HEAD:6379]
# Report defaults: N = 140 samples at 2 kHz, lambda = 0.2. The field names `window` and `ridge` are those
# of estimation.ResidualEstimator; they must match srbd.experiments.residual_accuracy.Config (tests/test_sweep.py
# checks it as soon as that module exists).
experiment: residual_accuracy
quick: false
grid:
  window: [35, 70, 140, 280]
  ridge: [0.02, 0.2, 2.0]
seeds: 3
