# Slow drifts (0.15-0.25 deg/s) from early in a stroke, below the old rate floor:
#   svasim sweep examples/sweep-early-slow.yaml --out results/early
name: sweep-early-slow
base: paper-1
duration: 220.0
runs: 5
seed: 20261218
fault:
  sensor: position
  kind: DRIFT
  at: {cycle: 3, phase: start-open}
axes:
  fault.value: [0.15, 0.2, 0.25]
  fault.at.phase: [start-open, start-close]
  fault.at.offset: {uniform: [0.5, 2.0]}
  actuator.plant.load.coulomb: {uniform: [140.0, 160.0]}
  actuator.seed: {choice: [1, 2, 3, 4, 5, 6, 7, 8]}
