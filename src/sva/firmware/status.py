"""What the firmware publishes: one record per control period, and one per completed stroke.

Everything here is known inside the actuator's controller; nothing comes from the simulation's
truth (see :class:`sva.world.Truth` for that).
"""

from __future__ import annotations

from typing import NamedTuple

from sva.profile import Command, Refusal, Source, State


class Status(NamedTuple):
    """The device's published state after a control period (the node maps it onto the OD)."""

    t: float  # s, time of the sample it is based on
    state: State
    last_refusal: Refusal
    last_command: Command
    target: float  # deg
    # position (deg)
    position: float  # reported: sensor, or twin when substituted
    position_source: Source
    position_sensor: float
    position_twin: float
    # torque (N m)
    torque: float
    torque_source: Source
    torque_sensor: float
    torque_twin: float
    # pressures (bar abs) and drive signals
    p_a: float
    p_b: float
    p_spring: float
    p_comp: float
    oil_temperature: float
    motor_speed_rpm: float
    motor_current: float
    # twin parameters
    eta_open: float
    eta_open_var: float
    eta_close: float
    eta_close_var: float
    coulomb: float
    coulomb_var: float
    process_torque: float
    process_torque_var: float
    estimator_flags: int  # sva.profile.EstimatorFlags
    position_flags: int  # sva.profile.SensorFlags (without INJECTED: the firmware can't know)
    torque_flags: int
    # seat friction and wear (0x2201): trends per 100 strokes (openings and closings count)
    seat_torque: float = 0.0  # N m, extra running friction on a seat (estimated)
    seat_torque_var: float = 0.0
    eta_open_trend: float = 0.0  # fraction per 100 strokes
    eta_close_trend: float = 0.0
    coulomb_trend: float = 0.0  # N m per 100 strokes
    strokes: int = 0  # completed strokes since the firmware started
    wear_flags: int = 0  # sva.profile.WearFlags: a step (sudden leak) detected, re-converging
    open_steps: int = 0  # steps detected in the opening efficiency
    close_steps: int = 0
    last_open_step: float = 0.0  # the innovation (fraction) that confirmed the last step
    last_close_step: float = 0.0


class StrokeSummary(NamedTuple):
    """A completed S9/S10 stroke as the firmware saw it."""

    kind: str  # "open" or "close"
    t_start: float
    t_end: float
    target: float  # deg
    end_state: State  # the state the stroke ended in
    twin_end: float  # deg
    sensor_end: float  # deg, the last position reading
    feedback_end: float  # deg, the controller's feedback (sensor or twin)
    feedback_source: Source
    eta_estimate: float  # the direction's efficiency estimate after the stroke's update
    eta_variance: float
