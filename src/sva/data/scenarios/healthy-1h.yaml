name: healthy-1h
description: >
  One simulated hour of healthy, noisy operation with the default plant (seat friction,
  breakaway) for the false-alarm rate of the detectors. No fault is injected: every
  redundancy event in the report is a false alarm.
duration: 3600.0
actuator:
  seed: 3
cycle:
  start: 2.0
  open_dwell: 15.0
  close_dwell: 15.0
  count: 0
trace_period: 1.0
