"""The SVA application on the CANopen device: the actuator loop served through the EDS.

:class:`ActuatorNode` couples one :class:`~sva.sim.actuator.Actuator` to one
:class:`~sva.node.device.CanopenDevice`:

* a real-time loop steps the actuator every control period (100 Hz; ``speed`` > 1 runs the
  simulation faster than the wall clock for tests), counts deadline overruns (a step that ends
  after the start of the next period) and never skips a step: if it falls more than
  ``max_lag`` behind, it logs, counts a lag reset and carries on from now;
* after each period the snapshot is published into the object dictionary (CiA 443 channels
  0x6100/0x6101/0x6103/0x6105 with status bytes, manufacturer objects 0x2002-0x2400), which
  drives the TPDOs;
* remote writes to the command (0x2000), the fault-injection action (0x2101 sub 5) and the
  settings (0x2300/0x2301) are applied inside the write veto, atomically with the check: a
  command the actuator's state refuses gets abort 0x08000022, the reason lands in 0x2003 and
  nothing else changes;
* a sensor declared faulty (and substituted by the twin) raises EMCY 0x5001 (position) or 0x5002
  (torque), cleared on recovery; the actuator's fault state S11 raises 0xFF00.

Lock order: the device lock (held while the veto runs) may take the application lock; the loop
never holds the application lock while it calls into the device, so the two cannot deadlock.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from os import PathLike

import can

from sva.config.schema import ActuatorConfig
from sva.node.device import CanopenDevice
from sva.node.emcy import ErrorRegister
from sva.node.errors import AbortCode
from sva.node.od import Value
from sva.profile import Command, FaultKind, Refusal, Source, State
from sva.redundancy.manager import FLAG_FAULTY
from sva.sim.actuator import Actuator, Snapshot

logger = logging.getLogger(__name__)

# Manufacturer objects (see eds/sva.eds and docs/object-dictionary.md).
OD_COMMAND = 0x2000
OD_TARGET = 0x2001
OD_STATE = 0x2002
OD_REFUSAL = 0x2003
OD_LAST_COMMAND = 0x2004
OD_LOOP = 0x2010
OD_SENSOR_STATUS = 0x2100
OD_FAULT_INJECTION = 0x2101
OD_TWIN_PARAMETERS = 0x2200
OD_CONTROLLER = 0x2300
OD_DETECTOR = 0x2301
OD_DRIVE = 0x2400
# CiA 443 process objects.
OD_PRESSURES = 0x6100
OD_TEMPERATURES = 0x6101
OD_ROTATIONAL = 0x6103
OD_ANALOGUE = 0x6105

EMCY_POSITION_SENSOR = 0x5001
EMCY_TORQUE_SENSOR = 0x5002
EMCY_ACTUATOR_FAULT = 0xFF00
EMCY_SOFTWARE = 0x6000  # the application loop failed

SENSOR_SELECT = {1: "position", 2: "torque"}
FAULT_ACTION_INJECT = 1
FAULT_ACTION_CLEAR = 2

# 0x2300 / 0x2301 sub-index -> (Actuator.update_settings key, scale from OD units)
_SETTINGS: dict[tuple[int, int], tuple[str, float]] = {
    (OD_CONTROLLER, 1): ("max_speed_rpm", 1.0),
    (OD_CONTROLLER, 2): ("eos_tolerance_deg", 1.0),
    (OD_CONTROLLER, 3): ("stroke_timeout", 1.0),
    (OD_DETECTOR, 1): ("stuck_window", 1e-3),
    (OD_DETECTOR, 2): ("recovery_time", 1e-3),
    (OD_DETECTOR, 3): ("range_debounce", 1.0),
}


@dataclass
class LoopStats:
    period_us: int = 0
    steps: int = 0
    overruns: int = 0
    lag_resets: int = 0
    max_step_us: int = 0
    publishes: int = 0


class ActuatorNode:
    """One simulated SVA node on a bus."""

    def __init__(self, bus: can.BusABC, node_id: int, eds_path: str | PathLike[str],
                 config: ActuatorConfig | None = None, *, speed: float = 1.0,
                 test_mode: bool = False, parameter_file: str | PathLike[str] | None = None,
                 clock: Callable[[], float] = time.monotonic, max_lag: float = 1.0,
                 publish_period: float = 0.01) -> None:
        if not speed > 0.0:
            raise ValueError("speed must be > 0")
        self.config = config or ActuatorConfig()
        self.speed = speed
        self.test_mode = test_mode
        self.max_lag = max_lag
        self.publish_period = publish_period
        self._clock = clock
        self._lock = threading.RLock()
        self.actuator = Actuator(self.config)
        self.stats = LoopStats(period_us=round(self.actuator.dt * 1e6))
        self.device = CanopenDevice(bus, node_id, eds_path, clock=clock,
                                    parameter_file=parameter_file)
        self._after_commit: tuple[Command, float] | None = None
        self.device.set_write_veto(self._veto)
        self.device.add_batch_write_listener(self._on_rpdo_written)
        self.device.add_reset_hook(self._on_reset_node)
        self._emcy_active: set[int] = set()
        self._generation = 0  # bumped by every remote write that changes the actuator
        self._thread: threading.Thread | None = None
        self._next_publish = -math.inf
        self._stop = threading.Event()
        self.failed = threading.Event()  # set when the actuator loop died (see error)
        self.error: BaseException | None = None
        self._initialise_objects()

    # ---- life cycle ----------------------------------------------------------------------
    def start(self, *, thread: bool = True) -> None:
        """Start the CANopen services (boot-up, PRE-OPERATIONAL) and the loop."""
        self._stop.clear()
        self.device.start()
        self._publish(self.actuator.snapshot)
        if thread:
            self._thread = threading.Thread(target=self.run, name="sva-loop", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        """Stop the loop, then the CANopen services (no more heartbeat or EMCY)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self._thread = None
        if self.device.running:
            self.device.stop()

    def __enter__(self) -> ActuatorNode:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def node_id(self) -> int:
        return self.device.node_id

    # ---- the real-time loop ----------------------------------------------------------------
    def run(self, duration: float | None = None) -> None:
        """Step the actuator in (scaled) real time until :meth:`stop` or ``duration`` s."""
        clock = self._clock
        period = self.actuator.dt / self.speed
        start = clock()
        deadline = start + period
        self._next_publish = start
        while not self._stop.is_set():
            now = clock()
            if duration is not None and now - start >= duration:
                break
            if now < deadline:
                self.device.process(now)
                self._stop.wait(min(deadline - now, 0.005))
                continue
            t0 = clock()
            if not self.step(t0):
                return
            t1 = clock()
            st = self.stats
            st.max_step_us = max(st.max_step_us, round((t1 - t0) * 1e6))
            deadline += period
            if t1 > deadline:
                st.overruns += 1
                if t1 - deadline > self.max_lag:
                    st.lag_resets += 1
                    logger.warning("loop %.3f s behind real time: continuing from now",
                                   t1 - deadline)
                    deadline = t1

    def step(self, now: float | None = None) -> bool:
        """One control period at ``now`` (default: the node's clock): step the actuator,
        publish (at most every ``publish_period``), run the device's timers.

        :meth:`run` calls it in real time; a test may call it directly, with a fake clock,
        to drive the node deterministically. Returns False if the application failed (the
        EMCY 0x6000 is sent and :attr:`failed` is set).
        """
        t0 = self._clock() if now is None else now
        try:
            with self._lock:
                snap = self.actuator.step()
                generation = self._generation
            self.stats.steps += 1
            if t0 >= self._next_publish and self._publish(snap, generation):
                self._next_publish += self.publish_period
                if self._next_publish < t0:  # fell behind: publish on the period from now
                    self._next_publish = t0 + self.publish_period
        except Exception as exc:  # the application failed: say so on the bus, stop it
            self._fail(exc)
            return False
        self.device.process(t0)
        return True

    def _fail(self, exc: BaseException) -> None:
        logger.exception("actuator loop failed at step %d: %s", self.stats.steps, exc)
        self.error = exc
        try:
            self.device.raise_error(EMCY_SOFTWARE, ErrorRegister.GENERIC
                                    | ErrorRegister.MANUFACTURER, b"LOOP")
        except Exception:  # pragma: no cover - the device itself is broken
            logger.exception("could not send the EMCY")
        self.failed.set()

    # ---- object dictionary -----------------------------------------------------------------
    def _initialise_objects(self) -> None:
        """Power-on values of the application settings.

        A setting saved with 0x1010 (already restored into the OD by the device) wins and is
        applied to the actuator; any other comes from the configuration file.
        """
        c, d = self.config.controller, self.config.detector
        dev = self.device
        configured: dict[tuple[int, int], float] = {
            (OD_CONTROLLER, 1): round(c.max_speed_rpm),
            (OD_CONTROLLER, 2): c.eos_tolerance_deg,
            (OD_CONTROLLER, 3): round(c.stroke_timeout),
            (OD_DETECTOR, 1): round(d.stuck_window * 1000),
            (OD_DETECTOR, 2): round(d.recovery_time * 1000),
            (OD_DETECTOR, 3): d.range_debounce,
        }
        saved: dict[str, float] = {}
        for (index, sub), value in configured.items():
            if dev.is_saved(index, sub):
                name, scale = _SETTINGS[(index, sub)]
                saved[name] = float(dev.get_value(index, sub)) * scale
            else:
                dev.set_value(index, sub, value)
        if saved:
            try:
                with self._lock:
                    self.actuator.update_settings(**saved)
                logger.info("saved settings applied: %s", saved)
            except (ValueError, OverflowError) as exc:
                logger.warning("saved settings %s ignored (%s): using the configuration",
                               saved, exc)
                for key, value in configured.items():
                    dev.set_value(key[0], key[1], value)
        dev.set_value(OD_TARGET, 0, self.actuator.target)
        dev.set_value(OD_FAULT_INJECTION, 1, 0)

    def _publish(self, s: Snapshot, generation: int | None = None) -> bool:
        """Write a snapshot into the OD as one batch (TPDOs see all of it or none of it).

        ``generation`` is the command generation the snapshot was taken at: if a remote write
        changed the actuator since (the veto runs under the device lock, which the batch holds),
        the snapshot is stale and is dropped; the next period publishes a fresh one.
        """
        with self.device.batch():
            if generation is not None and generation != self._generation:
                return False
            self._publish_locked(s)
        return True

    def _publish_locked(self, s: Snapshot) -> None:
        dev = self.device
        self.stats.publishes += 1
        dev.set_value(OD_STATE, 0, int(s.state))
        dev.set_value(OD_REFUSAL, 0, int(s.last_refusal))
        dev.set_value(OD_LAST_COMMAND, 0, int(s.last_command))
        pos_faulty = bool(s.position_flags & FLAG_FAULTY)
        tq_faulty = bool(s.torque_flags & FLAG_FAULTY)
        pos_sub = s.position_source == Source.TWIN
        tq_sub = s.torque_source == Source.TWIN
        dev.publish_channel(OD_ROTATIONAL, 1, s.position, substituted=pos_sub)
        dev.publish_channel(OD_ROTATIONAL, 2, s.position_sensor, invalid=pos_faulty)
        dev.publish_channel(OD_ROTATIONAL, 3, s.position_twin)
        dev.publish_channel(OD_ANALOGUE, 1, s.torque, substituted=tq_sub)
        dev.publish_channel(OD_ANALOGUE, 2, s.torque_sensor, invalid=tq_faulty)
        dev.publish_channel(OD_ANALOGUE, 3, s.torque_twin)
        for ch, value in enumerate((s.p_a, s.p_b, s.p_spring, s.p_comp), start=1):
            dev.publish_channel(OD_PRESSURES, ch, value)
        dev.publish_channel(OD_TEMPERATURES, 1, s.oil_temperature)
        dev.set_value(OD_SENSOR_STATUS, 1, s.position_flags)
        dev.set_value(OD_SENSOR_STATUS, 2, s.torque_flags)
        for sub, value in enumerate((s.eta_open, s.eta_open_var, s.eta_close, s.eta_close_var,
                                     s.coulomb, s.coulomb_var, s.process_torque,
                                     s.process_torque_var), start=1):
            dev.set_value(OD_TWIN_PARAMETERS, sub, float(value))
        dev.set_value(OD_TWIN_PARAMETERS, 9, s.estimator_flags)
        dev.set_value(OD_DRIVE, 1, s.motor_speed_rpm)
        dev.set_value(OD_DRIVE, 2, s.motor_current)
        st = self.stats
        for sub, value in enumerate((st.period_us, st.steps, st.overruns, st.max_step_us,
                                     round(s.t * 1000)), start=1):
            dev.set_value(OD_LOOP, sub, value & 0xFFFFFFFF)
        self._update_emcy(s, pos_faulty, tq_faulty)

    def _update_emcy(self, s: Snapshot, pos_faulty: bool, tq_faulty: bool) -> None:
        wanted = {
            EMCY_POSITION_SENSOR: pos_faulty,
            EMCY_TORQUE_SENSOR: tq_faulty,
            EMCY_ACTUATOR_FAULT: s.state == State.S11_FAULT,
        }
        flags = {EMCY_POSITION_SENSOR: s.position_flags, EMCY_TORQUE_SENSOR: s.torque_flags,
                 EMCY_ACTUATOR_FAULT: int(s.state)}
        for code, active in wanted.items():
            if active and code not in self._emcy_active:
                # manufacturer bytes: which sensor, its flags, substituted by the twin
                data = struct.pack("<BBBH", code & 0xFF, flags[code],
                                   1 if code != EMCY_ACTUATOR_FAULT else 0,
                                   round(s.t) & 0xFFFF)
                reg = ErrorRegister.GENERIC | ErrorRegister.MANUFACTURER
                self.device.raise_error(code, reg, data)
                self._emcy_active.add(code)
                logger.warning("t=%.2f EMCY 0x%04X raised", s.t, code)
            elif not active and code in self._emcy_active:
                self.device.clear_error(code)
                self._emcy_active.discard(code)
                logger.info("t=%.2f EMCY 0x%04X cleared", s.t, code)

    # ---- remote writes -------------------------------------------------------------------------
    def _veto(self, index: int, subindex: int, value: Value) -> int | None:
        """Check and apply application writes atomically; an abort code refuses the write."""
        if index == OD_COMMAND:
            pending = self.device.pending_values()
            if pending:
                # Part of an RPDO: judge it with the frame's own target, apply it once the whole
                # frame is committed (all-or-nothing; see _on_rpdo_written).
                return self._check_command(int(value), pending)
            self._after_commit = None
            return self._apply_command(int(value))
        if index == OD_FAULT_INJECTION:
            return self._apply_fault_object(subindex, value)
        key = _SETTINGS.get((index, subindex))
        if key is not None:
            name, scale = key
            with self._lock:
                try:
                    self.actuator.update_settings(**{name: float(value) * scale})
                except ValueError:
                    return AbortCode.INVALID_VALUE
        return None

    def _check_command(self, code: int, pending: dict[tuple[int, int], Value]) -> int | None:
        try:
            cmd = Command(code)
        except ValueError:
            return AbortCode.INVALID_VALUE
        target = float(pending.get((OD_TARGET, 0), self.device.get_value(OD_TARGET, 0)))
        with self._lock:
            refusal = self.actuator.check_command(cmd, target if cmd == Command.GOTO else None)
        if refusal != Refusal.NONE:
            self.device.set_value(OD_REFUSAL, 0, int(refusal))
            return AbortCode.DATA_DEVICE_STATE
        self._after_commit = (cmd, target)
        return None

    def _on_rpdo_written(self, writes: list[tuple[int, int, Value]]) -> None:
        """After an RPDO's objects are all stored: apply the command it carried."""
        deferred, self._after_commit = self._after_commit, None
        if deferred is None or not any(i == OD_COMMAND for i, _, _ in writes):
            return  # (a deferred command of a frame that failed later is dropped here)
        cmd, target = deferred
        refusal = self._execute(cmd, target)
        if refusal != Refusal.NONE:  # the state changed between the check and the commit
            logger.warning("RPDO command %s refused at apply: %s", cmd.name, refusal.name)

    def _apply_command(self, code: int) -> int | None:
        try:
            cmd = Command(code)
        except ValueError:
            with self._lock:
                self.actuator.last_refusal = Refusal.UNKNOWN_COMMAND
            self.device.set_value(OD_REFUSAL, 0, int(Refusal.UNKNOWN_COMMAND))
            return AbortCode.INVALID_VALUE
        refusal = self._execute(cmd, float(self.device.get_value(OD_TARGET, 0)))
        if refusal != Refusal.NONE:
            logger.info("command %s refused: %s", cmd.name, refusal.name)
            return AbortCode.DATA_DEVICE_STATE
        return None

    def _execute(self, cmd: Command, target: float) -> Refusal:
        """Apply a command to the actuator and show the outcome in 0x2002-0x2004."""
        with self._lock:
            refusal = self.actuator.command(cmd, target if cmd == Command.GOTO else None)
            state = self.actuator.state
            self._generation += 1
        self.device.set_value(OD_REFUSAL, 0, int(refusal))
        self.device.set_value(OD_STATE, 0, int(state))
        if refusal == Refusal.NONE:
            self.device.set_value(OD_LAST_COMMAND, 0, int(cmd))
        return refusal

    def _apply_fault_object(self, subindex: int, value: Value) -> int | None:
        if subindex == 4 and not math.isfinite(float(value)):
            return AbortCode.INVALID_VALUE
        if subindex == 1:
            if int(value) and not self.test_mode:
                return AbortCode.DATA_LOCAL_CONTROL  # test mode only when the node allows it
            return None
        if subindex != 5 or int(value) == 0:
            return None
        dev = self.device
        if not int(dev.get_value(OD_FAULT_INJECTION, 1)):
            return AbortCode.DATA_DEVICE_STATE
        sensor = SENSOR_SELECT.get(int(dev.get_value(OD_FAULT_INJECTION, 2)))
        if sensor is None:
            return AbortCode.INVALID_VALUE
        with self._lock:
            self._generation += 1
            if int(value) == FAULT_ACTION_INJECT:
                kind = FaultKind(int(dev.get_value(OD_FAULT_INJECTION, 3)))
                if kind == FaultKind.NONE:
                    return AbortCode.INVALID_VALUE
                fval = float(dev.get_value(OD_FAULT_INJECTION, 4))
                self.actuator.inject_fault(sensor, kind, fval)
            elif int(value) == FAULT_ACTION_CLEAR:
                self.actuator.clear_fault(sensor)
            else:
                return AbortCode.INVALID_VALUE
        return None

    def _on_reset_node(self) -> None:
        """NMT reset node: the application restarts from its power-on state."""
        with self._lock:
            self.actuator = Actuator(self.config)
            self._generation += 1
        for code in list(self._emcy_active):
            self.device.clear_error(code)
        self._emcy_active.clear()
        self._initialise_objects()
        self._publish(self.actuator.snapshot)
        logger.info("application reset")
