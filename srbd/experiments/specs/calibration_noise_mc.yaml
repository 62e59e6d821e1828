# Monte Carlo of the calibration-noise analysis (report Fig. 5, srbd.experiments.calibration_noise):
# independent noise draws (seeds) x the checked noise level check_std (m and rad; the metrics
# check_{translation,rotation}_{median,q75}_m are the |z error| at that standard deviation) x the camera pitch
# (the geometry sets how rotation noise maps to z error). 4 x 3 x 10 = 120 runs, ~5 s each here.
#   python -m srbd.experiments.sweep calibration_noise_mc [--workers K | --address HEAD:6379]
#   python -m srbd.experiments.sweep calibration_noise_mc --quick      # CI-sized configs (different keys)
experiment: calibration_noise
quick: false
base:
  renderer: sim
grid:
  check_std: [0.005, 0.01, 0.02, 0.04]
  camera_pitch_down_deg: [35.0, 50.0, 65.0]
seeds: 10
