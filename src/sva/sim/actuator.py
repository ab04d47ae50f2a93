"""A simulated actuator: the world (:class:`sva.world.World`) and its firmware
(:class:`sva.firmware.Firmware`) coupled at the I/O boundary, stepped as fast as it can go.

:meth:`Actuator.step` is one control period: the world applies the firmware's last drive
command for ``dt`` and is sampled; the firmware processes the readings and computes the next
drive. ``svasim`` runs it in a loop; ``svanode`` runs the same two objects from its real-time
loop (sva.node.app), so there is one implementation of the physics and one of the firmware.

The simulation also keeps what the firmware cannot know: the truth per stroke
(:class:`StrokeRecord`) that reports and tests compare the firmware's estimates with.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import NamedTuple

from sva.config.schema import ActuatorConfig
from sva.control.fsm import Transition
from sva.firmware import Firmware, Status, StrokeStart, StrokeSummary
from sva.profile import Command, FaultKind, Refusal, SensorFlags, SensorId, State
from sva.redundancy.manager import RedundancyEvent
from sva.world import Truth, World

log = logging.getLogger(__name__)

SENSORS = tuple(s.key for s in SensorId)


class Sample(NamedTuple):
    """One period of a simulation: what the device published and what was true."""

    status: Status
    truth: Truth


@dataclass(slots=True)
class StrokeRecord:
    """A completed S9/S10 episode with the plant's truth over the same interval."""

    kind: str  # "open" or "close"
    t_start: float
    t_end: float = 0.0
    target: float = 0.0
    end_state: str = ""
    plant_end: float = 0.0  # deg
    twin_end: float = 0.0
    sensor_end: float = 0.0
    feedback_end: float = 0.0
    feedback_source: str = "sensor"
    # The parameter the twin estimates: 1 - leaked volume / (D * omega_ref * T) over the part
    # of the stroke the plant ran steadily (between steady_min_deg and steady_max_deg), or
    # over the whole stroke if it never did.
    eta_true_rated: float = 0.0
    eta_true_stroke: float = 0.0  # A*|dx| / (D*|integral omega|)
    eta_estimate: float = 0.0
    eta_variance: float = 0.0
    coulomb_estimate: float = 0.0  # N m, the twin's estimate published at the stroke's end
    coulomb_true: float = 0.0  # N m, the plant's running friction (mid-travel) at the end
    x0: float = 0.0
    disp0: float = 0.0
    leak0: float = 0.0
    steady: tuple[float, float, float, float] | None = None  # t0, leaked0, t1, leaked1


class Actuator:
    """World + firmware with a single step API (and a firmware reset that leaves the valve)."""

    def __init__(self, config: ActuatorConfig | None = None) -> None:
        cfg = config or ActuatorConfig()
        self.config = cfg
        self.dt = cfg.controller.period
        self.n_sub = cfg.controller.plant_substeps
        self.world = World(cfg)
        self.transitions: list[tuple[float, Transition]] = []
        self.strokes: list[StrokeRecord] = []
        self._stroke: StrokeRecord | None = None
        self._events: list[RedundancyEvent] = []  # of firmware instances before a reset
        self._steady_lo = cfg.estimator.steady_min_deg
        self._steady_hi = cfg.estimator.steady_max_deg
        self.firmware = self._boot_firmware()

    def _boot_firmware(self) -> Firmware:
        fw = Firmware(self.config)
        fw.transition_listeners.append(self._on_transition)
        fw.stroke_listeners.append(self._on_stroke)
        fw.boot(self.world.read())
        return fw

    def reset_firmware(self) -> None:
        """Restart the controller (NMT reset node); the valve stays where it physically is."""
        self._events += self.firmware.redundancy_events()
        self._stroke = None
        self.firmware = self._boot_firmware()

    # ---- the loop ----------------------------------------------------------------------------
    def step(self) -> Sample:
        """Advance one control period."""
        self.advance()
        return self.sample

    def advance(self) -> None:
        """:meth:`step` without building its :class:`Sample` (the runner reads what it needs
        every period and takes whole samples at the trace's resolution)."""
        fw = self.firmware
        world = self.world
        dt = self.dt
        fw.advance(world.exchange(fw.drive, dt), dt)
        rec = self._stroke
        if rec is not None:
            position = world.position
            if self._steady_lo <= position <= self._steady_hi:
                p = world.plant
                s = rec.steady
                rec.steady = (p.t, p.leaked) * 2 if s is None else (s[0], s[1], p.t, p.leaked)

    @property
    def status(self) -> Status:
        """What the firmware published in the last period."""
        status = self.firmware.status
        assert status is not None  # booted in __init__
        return status

    @property
    def truth(self) -> Truth:
        return self.world.truth()

    @property
    def sample(self) -> Sample:
        # (the tuple's own constructor: the NamedTuple's is a Python function)
        return tuple.__new__(Sample, (self.status, self.world.truth()))

    # ---- what a test bench asks ------------------------------------------------------------
    @property
    def t(self) -> float:
        return self.world.t

    @property
    def state(self) -> State:
        return self.firmware.state

    def feedback(self) -> float:
        return self.firmware.feedback()

    def check_command(self, cmd: Command | int, target: float | None = None) -> Refusal:
        return self.firmware.check_command(cmd, target)

    def command(self, cmd: Command | int, target: float | None = None) -> Refusal:
        return self.firmware.command(cmd, target)

    def inject_fault(self, sensor: str | SensorId, kind: FaultKind | int, value: float = 0.0
                     ) -> None:
        self.world.inject_fault(sensor, kind, value)

    def clear_fault(self, sensor: str | SensorId) -> None:
        self.world.clear_fault(sensor)

    def sensor_flags(self, sensor: str | SensorId) -> SensorFlags:
        """The sensor's 0x2100 flags, with INJECTED from the world (as the node shows them)."""
        sid = SensorId.parse(sensor)
        s = self.status
        raw = s.position_flags if sid == SensorId.POSITION else s.torque_flags
        flags = SensorFlags(raw)
        return flags | SensorFlags.INJECTED if self.world.fault_injected(sid) else flags

    def redundancy_events(self) -> list[RedundancyEvent]:
        return sorted(self._events + self.firmware.redundancy_events(), key=lambda e: e.t)

    # ---- truth per stroke --------------------------------------------------------------------
    def _on_transition(self, t: float, before: State, tr: Transition) -> None:
        self.transitions.append((t, tr))

    def _on_stroke(self, event: StrokeStart | StrokeSummary) -> None:
        p = self.world.plant
        if isinstance(event, StrokeStart):
            self._stroke = StrokeRecord(kind=event.kind, t_start=event.t, target=event.target,
                                        x0=p.x, disp0=p.displaced, leak0=p.leaked)
            return
        rec, self._stroke = self._stroke, None
        if rec is None:
            return
        m = self.world.model
        dx = abs(p.x - rec.x0)
        displaced = abs(p.displaced - rec.disp0)
        duration = event.t_end - rec.t_start
        rec.t_end = event.t_end
        rec.end_state = event.end_state.name
        rec.plant_end = math.degrees(m.kin.angle(p.x))
        rec.twin_end = event.twin_end
        rec.sensor_end = event.sensor_end
        rec.feedback_end = event.feedback_end
        rec.feedback_source = event.feedback_source.name.lower()
        if displaced > 0.0 and duration > 0.0:
            leaked, span = p.leaked - rec.leak0, duration
            if rec.steady is not None and rec.steady[2] > rec.steady[0]:
                t0, leak0, t1, leak1 = rec.steady
                leaked, span = leak1 - leak0, t1 - t0
            rec.eta_true_rated = 1.0 - leaked / (m.disp * self.firmware.twin.omega_ref * span)
            rec.eta_true_stroke = m.area * dx / displaced
        rec.eta_estimate = event.eta_estimate
        rec.eta_variance = event.eta_variance
        # The last published estimate (one period old: friction is updated per window).
        rec.coulomb_estimate = self.firmware.published_coulomb
        rec.coulomb_true = m.params.load.coulomb
        self.strokes.append(rec)
