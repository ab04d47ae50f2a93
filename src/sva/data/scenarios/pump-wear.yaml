name: pump-wear
description: >
  Pump wear: volumetric efficiency 0.877 -> 0.80 over 1500 s (about 24 cycles) from the start
  of cycle 2; no sensor fault. The estimators should follow it.
duration: 1800.0
trace_period: 0.5
actuator:
  seed: 16
  plant:
    load:
      seat_factor: 0.0        # the paper's constant resistive load
  twin:
    eta_open_init: 0.72
    eta_close_init: 0.72
  estimator:
    # The wear the operator designs for: 0.877 -> 0.80 over ~48 strokes is 0.0016 per stroke;
    # the estimators' process noise follows from it (sva.twin.wear).
    eta_wear_per_stroke: 0.002
cycle:                      # the paper's cycle: open, 20 s dwell, close, 20 s dwell
  start: 2.0
  open_dwell: 20.0
  close_dwell: 20.0
  count: 0
plant_changes:
  - {param: pump.eta_ref, from: 0.877, to: 0.80, at: {cycle: 2, phase: start-open},
     duration: 1500.0}
