name: bias-step
description: >
  Position sensor reads +2 deg from the middle of the closed dwell of cycle 3 (valve at rest,
  closed); permanent.
duration: 400.0
actuator:
  seed: 13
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
faults:
  - {at: {cycle: 3, phase: rest-close}, sensor: position, kind: BIAS, value: 2.0}
