# Walking over potholes with perception (srbd.experiments.walk, 0.5 m/s, the walk defaults plus the terrain
# options, WALK_TERRAIN): six 25 x 25 cm holes, 5 cm deep, drawn from each terrain seed in |y| < 0.3 m of a
# 2 m walkway; 20 s per run. Seeds 0-9 were the ones the terrain options were tuned on, 10-19 are held out:
#   python -m srbd.experiments.sweep walk_potholes --workers 2
experiment: walk
quick: false
base:
  terrain: potholes
  duration: 20.0
  terrain_adapt: true
  gif: false
grid:
  terrain_seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19]
seeds: 1
timeout_s: 3600
exclude_files: ["log/*"]
metrics: [fell, time_walked_s, steps, footholds_steppable_fraction, lateral_excursion_m, speed_error]
