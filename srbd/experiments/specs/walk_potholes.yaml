# Walking over potholes with perception (srbd.experiments.walk, 0.5 m/s, the walk defaults plus the terrain
# options, WALK_TERRAIN): six 25 x 25 cm holes, 5 cm deep, drawn from each terrain seed in |y| < 0.3 m of a
# 2 m walkway; 20 s per run. Seeds 0-9 were the ones the terrain options were tuned on, 10-39 are held out
# (10-19 since the third session, 20-39 since the fourth); the sixteenth session's map and look-ahead came
# from a diagnosis of seeds 0-39 and 80-119 (40-79 held out; issue 11's note):
#   python -m srbd.experiments.sweep walk_potholes --workers 2
experiment: walk
quick: false
base:
  terrain: potholes
  duration: 20.0
  terrain_adapt: true
  gif: false
grid:
  terrain_seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19,
                 20, 21, 22, 23, 24, 25, 26, 27, 28, 29, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39]
seeds: 1
timeout_s: 3600
exclude_files: ["log/*"]
metrics: [fell, time_walked_s, steps, footholds_steppable_fraction, lateral_excursion_m, speed_error]
