# Ten healthy, noisy simulated hours (default plant with seats and breakaway), ten seeds:
#   svasim sweep examples/sweep-healthy.yaml --out docs/sweeps/healthy
name: sweep-healthy
base: healthy-1h
duration: 3600.0
runs: 10
seed: 20261217
axes:
  actuator.plant.load.coulomb: {uniform: [140.0, 160.0]}
