# PENDING: srbd.experiments.walk does not exist yet; the field names `terrain`, `terrain_seed` and
# `push_force` are the intended ones and must match walk.Config (tests/test_sweep.py checks it once walk
# exists). Success rate (status ok and not `fell`) against terrain seed and push size.
#   python -m srbd.experiments.sweep walk_terrain_push --address HEAD:6379
experiment: walk
quick: false
base:
  terrain: random_blocks
grid:
  terrain_seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
  push_force: [0.0, 25.0, 50.0, 75.0, 100.0]
seeds: 1
