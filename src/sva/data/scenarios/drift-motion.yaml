name: drift-motion
description: >
  Position sensor drifts (+0.5 deg/s) from mid-travel of the third opening stroke; permanent.
duration: 400.0
actuator:
  seed: 12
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
  - {at: {cycle: 3, phase: mid-open}, sensor: position, kind: DRIFT, value: 0.5}
