# Wear at 0.5 points per cycle (0.877 -> 0.757 over ~24 cycles) on the default plant's
# seats: svasim run examples/wear-fast-seats.yaml --report results/wear.json
name: wear-fast-seats
description: >
  Fast pump wear on a plant with seats: volumetric efficiency 0.877 -> 0.757 over 1500 s
  (about 24 cycles, 0.5 points per cycle) from the start of cycle 2; no sensor fault. Near
  0.78 the worn pump can no longer seat the valve at the creep speed (docs/redundancy.md).
duration: 1800.0
trace_period: 0.5
actuator:
  seed: 16
  plant:
    load:
      seat_factor: 0.5        # the default plant's seat friction
  twin:
    eta_open_init: 0.72
    eta_close_init: 0.72
  estimator:
    # The wear the operator designs for: 0.877 -> 0.757 over ~48 strokes is 0.0025 per stroke;
    # the estimators' process noise follows from it (sva.twin.wear).
    eta_wear_per_stroke: 0.0025
cycle:                      # the paper's cycle: open, 20 s dwell, close, 20 s dwell
  start: 2.0
  open_dwell: 20.0
  close_dwell: 20.0
  count: 0
plant_changes:
  - {param: pump.eta_ref, from: 0.877, to: 0.757, at: {cycle: 2, phase: start-open},
     duration: 1500.0}
