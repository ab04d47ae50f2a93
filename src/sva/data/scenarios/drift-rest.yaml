name: drift-rest
description: >
  Position sensor drifts slowly (+0.1 deg/s) from the middle of the open dwell of cycle 3,
  the valve at rest; permanent. Issue 11: a drift the range and stuck checks cannot see.
duration: 400.0
actuator:
  seed: 11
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
  - {at: {cycle: 3, phase: rest-open}, sensor: position, kind: DRIFT, value: 0.1}
