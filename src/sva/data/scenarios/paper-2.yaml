name: paper-2
description: >
  Paper scenario 2: as scenario 1, the position sensor fails at 200 s (output 0 V, reads
  -30 deg). The detectors flag it, estimation freezes, the twin becomes the controller's
  feedback and the valve keeps completing its strokes. Run to 320 s so that several strokes
  follow the fault.
duration: 320.0
actuator:
  seed: 2
  plant:
    load:
      seat_factor: 0.0
  twin:
    eta_open_init: 0.72
    eta_close_init: 0.72
cycle:
  start: 2.0
  open_dwell: 20.0
  close_dwell: 20.0
  count: 0
faults:
  - {t: 200.0, sensor: position, kind: ZERO_VOLT}
