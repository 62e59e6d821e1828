# Push recovery while walking (srbd.experiments.walk, flat ground, 0.5 m/s, the walk defaults): a 0.1 s
# lateral (+y) push of each size at each of 7 instants 0.1 s apart from t = 5 s, i.e. at every phase of one
# 0.7 s stride (left stance, then right stance); 4 s to recover. The experiment draws no random numbers of
# its own, so one seed per point. "Largest push survived" = the largest force with no fall at any phase:
#   python -m srbd.experiments.sweep walk_push --workers 2
# By the gait's left/right symmetry a -y push in one stance is a +y push in the other.
experiment: walk
quick: false
base:
  terrain: flat
  duration: 9.0
  push_duration: 0.1
  gif: false
grid:
  push_force: [25.0, 50.0, 75.0, 100.0, 150.0]
  push_time: [5.0, 5.1, 5.2, 5.3, 5.4, 5.5, 5.6]
seeds: 1
timeout_s: 3600
exclude_files: ["log/*"]
metrics: [fell, steps, lateral_drift_m, speed_error]
