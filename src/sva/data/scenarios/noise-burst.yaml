name: noise-burst
description: >
  Two 5 s bursts of 20x the position sensor's noise (0.6 deg std), at rest in cycle 3 and
  mid-stroke in cycle 4: a transmitter that noisy is failing, so they are to be flagged.
duration: 300.0
actuator:
  seed: 14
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
  - {at: {cycle: 3, phase: rest-open}, sensor: position, kind: NOISE_BURST, value: 0.6,
     duration: 5.0, failure: true}
  - {at: {cycle: 4, phase: mid-close}, sensor: position, kind: NOISE_BURST, value: 0.6,
     duration: 5.0, failure: true}
