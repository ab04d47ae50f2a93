# Monte-Carlo sweep: slow position drifts at rest, before the detectors are tuned.
#   svasim sweep examples/sweep-drift.yaml --out results/sweep-drift
# 2 kinds x 3 magnitudes x 4 runs = 24 runs of 300 s (~2 s each on one core).
name: sweep-drift
base: paper-1               # built-in scenario (or a path relative to this file)
duration: 300.0
runs: 4                     # Monte-Carlo runs per grid point (each its own seed)
seed: 2026                  # master seed: the whole sweep is reproducible from it
fault:                      # added to the base scenario's faults (paper-1 has none)
  sensor: position
  kind: DRIFT
  at: {cycle: 3, phase: rest-open}
axes:
  fault.kind: [DRIFT, BIAS]
  fault.value: [0.05, 0.1, 0.5]             # deg/s for DRIFT, deg for BIAS
  fault.at.offset: {uniform: [-5.0, 5.0]}   # s around the middle of the dwell, per run
  actuator.plant.load.coulomb: {uniform: [140.0, 160.0]}
