# Monte Carlo of the calibration-noise analysis (report Fig. 5) over independent seeds.
#   python -m srbd.experiments.sweep calibration_noise_mc [--workers K | --address HEAD:6379]
# TENTATIVE until srbd.experiments.calibration_noise lands: seeds only; add its noise-scale field to `grid`
# once its Config exists (tests/test_sweep.py checks every swept name against the Config).
experiment: calibration_noise
quick: false
seeds: 20
