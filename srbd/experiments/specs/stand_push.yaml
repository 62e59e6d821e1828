# Push recovery of the standing controller (srbd.experiments.stand): success rate (not `fell`) against the
# lateral / forward push size, 0.1 s pushes at t = 1 s, 2 s to recover. The experiment is deterministic
# (no randomness), so one seed per point; add terrain or state noise to the experiment to make seeds matter.
#   python -m srbd.experiments.sweep stand_push [--workers K | --address HEAD:6379]
experiment: stand
quick: false
base:
  duration: 3.0
  push_time: 1.0
  push_duration: 0.1
grid:
  push_force: [0.0, 25.0, 50.0, 75.0, 100.0, 150.0]
  push_direction: [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]
seeds: 1
timeout_s: 900
metrics: [fell, height_error_max_after_push_m, lateral_excursion_m, max_torque_ratio, qp.clarabel_fallback,
          controller_time_median_ms]
