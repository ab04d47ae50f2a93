# Monte-Carlo sweep of the issue-11 drift target: position drifts of 0.1 to 5 deg/s starting
# at rest or in motion, in both directions of travel; 50 runs per grid point = 1000 runs.
#   svasim sweep examples/sweep-issue11.yaml --out docs/sweeps/issue11
name: sweep-issue11
base: paper-1               # the paper's cycle and load; its twin starts untrained (72 %)
duration: 220.0             # the fault comes in cycle 3 (~122-180 s), then ~40-100 s after
runs: 50
seed: 20261216
fault:
  sensor: position
  kind: DRIFT
  at: {cycle: 3, phase: rest-open}
axes:
  fault.value: [0.1, 0.3, 1.0, 3.0, 5.0]                          # deg/s
  fault.at.phase: [rest-open, mid-open, rest-close, mid-close]
  fault.at.offset: {uniform: [-3.0, 3.0]}                          # s around the phase point
  actuator.plant.load.coulomb: {uniform: [140.0, 160.0]}           # N m, the plant's friction
  actuator.seed: {choice: [1, 2, 3, 4, 5, 6, 7, 8]}
