# CPU-bound runs of the demo experiment (single-threaded numpy eigvalsh, ~1.4 s each on an idle core here),
# to measure the sweep's parallel speedup:
#   python -m srbd.experiments.sweep tests/sweep_specs/cpu_bound.yaml --backend pool --workers 1 --out /tmp/sweep_w1
#   python -m srbd.experiments.sweep tests/sweep_specs/cpu_bound.yaml --backend pool --workers 2 --out /tmp/sweep_w2
# (use a fresh --out each time, or the second call skips every run).
experiment: sweep_demo_experiment
pythonpath: [..]
base: {work: 2500}
grid: {x: [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0]}
seeds: [0]
