# Walking robustness (srbd.experiments.walk): success rate (status ok and not `fell`) against the terrain
# seed of the random blocks and the push size (0.1 s at t = 5 s). 10 x 5 = 50 runs of 30 s; no GIFs.
#   python -m srbd.experiments.sweep walk_terrain_push --address HEAD:6379        # a cluster
#   python -m srbd.experiments.sweep walk_terrain_push --quick --workers 2         # 2.5 s runs, here
# The experiment draws no random numbers of its own (terrain_seed sets the terrain), so one seed per point.
experiment: walk
quick: false
base:
  terrain: random_blocks
  gif: false
grid:
  terrain_seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
  push_force: [0.0, 25.0, 50.0, 75.0, 100.0]
seeds: 1
timeout_s: 3600
# the per-tick closed-loop logs (~2 MB per simulated second) are not kept; drop this line to keep them
exclude_files: ["log/*"]
metrics: [fell, steps, distance_m, speed_error, foothold_error_median_m, mpc_solve_ms_median]
