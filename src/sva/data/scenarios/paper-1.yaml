name: paper-1
description: >
  Paper scenario 1: regular actuation cycle with a constant resistive load, no sensor fault.
  Plant pump efficiency 87.7 % at the opening load, twin initial value 72 %; four
  open / dwell / close / dwell cycles in 250 s.
duration: 250.0
actuator:
  seed: 1
  plant:
    load:
      seat_factor: 0.0        # constant resistive load (no seat effect), as in the paper
  twin:
    eta_open_init: 0.72
    eta_close_init: 0.72
cycle:
  start: 2.0
  open_dwell: 20.0
  close_dwell: 20.0
  count: 0                  # keep cycling to the end of the run (the 5th opening ends near 250 s)
