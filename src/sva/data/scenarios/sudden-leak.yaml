name: sudden-leak
description: >
  Sudden internal leak: pump efficiency steps down by 5 points (0.877 -> 0.827) in the middle
  of the open dwell of cycle 4; no sensor fault.
duration: 500.0
actuator:
  seed: 17
  plant:
    load:
      seat_factor: 0.0        # the paper's constant resistive load
  twin:
    eta_open_init: 0.72
    eta_close_init: 0.72
cycle:                      # the paper's cycle: open, 20 s dwell, close, 20 s dwell
  start: 2.0
  open_dwell: 20.0
  close_dwell: 20.0
  count: 0
plant_changes:
  - {kind: step, param: pump.eta_ref, to: 0.827, at: {cycle: 4, phase: rest-open}}
