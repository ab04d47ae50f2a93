"""The firmware's status served from the object dictionary, by the device profile's names.

One table (:data:`CHANNEL_VALUES`, :data:`PLAIN_VALUES`, :data:`LOOP_VALUES`) says which
:class:`Status` field goes into which object. The objects are *live*
(:meth:`ObjectStore.set_live <sva.node.objects.ObjectStore.set_live>`): a publish only swaps
the snapshot they are read from, and an SDO upload or a TPDO takes its value when it reads
it, so nothing is encoded that no one reads (writing the ~55 objects every 10 ms period cost
3.7 times the firmware's step). The swap happens inside the device's batch (its lock held),
so a TPDO never carries half an update; at the end of the batch the change-of-state TPDOs
mapping live objects compare their payload with the last one sent.

:data:`STORED_VALUES` (state, refusal, last command) stay stored objects: a command from the
bus sets them at once, before the next period's status shows them; a publish writes them
only when they changed. EMCY follows the sensors' and the actuator's fault state.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from sva.firmware.status import Status
from sva.node.device import channel_status_bits
from sva.node.od import Value
from sva.profile import (
    EMCY_OF_SENSOR,
    EmcyCode,
    ErrorRegister,
    SensorFlags,
    SensorId,
    Source,
    State,
    Sva,
)
from sva.profile.emcy import EmcyDetail
from sva.profile.objects import Channel, Obj

logger = logging.getLogger(__name__)

Getter = Callable[[Status], float]
_FAULTY = int(SensorFlags.FAULTY)

#: CiA 443 channels and the status field each carries.
CHANNEL_VALUES: tuple[tuple[Channel, Getter], ...] = (
    (Sva.POSITION, lambda s: s.position),
    (Sva.POSITION_SENSOR, lambda s: s.position_sensor),
    (Sva.POSITION_TWIN, lambda s: s.position_twin),
    (Sva.TORQUE, lambda s: s.torque),
    (Sva.TORQUE_SENSOR, lambda s: s.torque_sensor),
    (Sva.TORQUE_TWIN, lambda s: s.torque_twin),
    (Sva.P_A, lambda s: s.p_a),
    (Sva.P_B, lambda s: s.p_b),
    (Sva.P_SPRING, lambda s: s.p_spring),
    (Sva.P_COMP, lambda s: s.p_comp),
    (Sva.OIL_TEMPERATURE, lambda s: s.oil_temperature),
)
#: Reported channels whose status bit 1 says "substituted by the twin", and their source.
SUBSTITUTED: dict[Channel, Callable[[Status], Source]] = {
    Sva.POSITION: lambda s: s.position_source,
    Sva.TORQUE: lambda s: s.torque_source,
}
#: Raw sensor channels whose status bit 0 says "invalid" while the sensor is declared faulty.
INVALID_WHEN_FAULTY: dict[Channel, SensorId] = {
    Sva.POSITION_SENSOR: SensorId.POSITION,
    Sva.TORQUE_SENSOR: SensorId.TORQUE,
}

#: Objects the application also writes itself, on a command: stored, written on change.
STORED_VALUES: tuple[tuple[Obj, Callable[[Status], int]], ...] = (
    (Sva.STATE, lambda s: int(s.state)),
    (Sva.REFUSAL, lambda s: int(s.last_refusal)),
    (Sva.LAST_COMMAND, lambda s: int(s.last_command)),
)
#: The loop's counters, in the order :meth:`StatusWriter.write` takes them.
LOOP_VALUES: tuple[Obj, ...] = (Sva.LOOP_PERIOD_US, Sva.LOOP_STEPS, Sva.LOOP_OVERRUNS,
                                Sva.LOOP_MAX_STEP_US, Sva.LOOP_TIME_MS)

#: Plain live objects: (object, value).
PLAIN_VALUES: tuple[tuple[Obj, Callable[[Status], float | int]], ...] = (
    (Sva.ETA_OPEN, lambda s: s.eta_open),
    (Sva.ETA_OPEN_VAR, lambda s: s.eta_open_var),
    (Sva.ETA_CLOSE, lambda s: s.eta_close),
    (Sva.ETA_CLOSE_VAR, lambda s: s.eta_close_var),
    (Sva.COULOMB, lambda s: s.coulomb),
    (Sva.COULOMB_VAR, lambda s: s.coulomb_var),
    (Sva.PROCESS_TORQUE, lambda s: s.process_torque),
    (Sva.PROCESS_TORQUE_VAR, lambda s: s.process_torque_var),
    (Sva.ESTIMATOR_FLAGS, lambda s: s.estimator_flags),
    (Sva.MOTOR_SPEED_RPM, lambda s: s.motor_speed_rpm),
    (Sva.MOTOR_CURRENT_A, lambda s: s.motor_current),
    (Sva.ETA_OPEN_TREND, lambda s: s.eta_open_trend),
    (Sva.ETA_CLOSE_TREND, lambda s: s.eta_close_trend),
    (Sva.COULOMB_TREND, lambda s: s.coulomb_trend),
    (Sva.STROKES, lambda s: s.strokes),
    (Sva.WEAR_FLAGS, lambda s: s.wear_flags),
    (Sva.OPEN_STEPS, lambda s: s.open_steps),
    (Sva.CLOSE_STEPS, lambda s: s.close_steps),
    (Sva.LAST_OPEN_STEP, lambda s: s.last_open_step),
    (Sva.LAST_CLOSE_STEP, lambda s: s.last_close_step),
    (Sva.SEAT_FRICTION, lambda s: s.seat_torque),
    (Sva.SEAT_FRICTION_VAR, lambda s: s.seat_torque_var),
)


class StatusWriter:
    """Serves a status from the device and keeps the device's EMCY in step with it.

    :param get_value: / ``set_value``: the device's present value of an object, a local write.
    :param set_live: ``(obj, reader)``: serve ``obj`` from ``reader()`` when it is read.
    :param generation: the device's count of stored values
        (:attr:`ObjectStore.generation <sva.node.objects.ObjectStore.generation>`): the
        channel limits, read by every status byte, are kept while it stands. Without it they
        are read every time.
    """

    def __init__(self, initial: Status, *, get_value: Callable[[Obj], Value],
                 set_value: Callable[[Obj, Value], None],
                 set_live: Callable[[Obj, Callable[[], Value]], None],
                 raise_error: Callable[[int, int, bytes], bool],
                 clear_error: Callable[[int], bool],
                 generation: Callable[[], int] | None = None) -> None:
        self._get = get_value
        self._generation = generation
        self._limits: dict[Channel, tuple[float, float]] = {}
        self._limits_generation = -1
        self._set = set_value
        self._raise = raise_error
        self._clear = clear_error
        self.emcy_active: set[int] = set()
        #: The EMCY conditions :meth:`_update_emcy` last acted on (None: act on the next).
        self._conditions: tuple[bool, ...] | None = None
        # The snapshot the live objects are read from (swapped whole, under the device lock).
        self._status = initial
        self._flags = {SensorId.POSITION: 0, SensorId.TORQUE: 0}
        self._loop: tuple[int, ...] = (0,) * len(LOOP_VALUES)
        for obj, get in PLAIN_VALUES:
            set_live(obj, self._reader(get))
        for ch, get in CHANNEL_VALUES:
            set_live(ch.value, self._reader(get))
            set_live(ch.status, self._status_reader(ch))
        for obj, sensor in ((Sva.POSITION_FLAGS, SensorId.POSITION),
                            (Sva.TORQUE_FLAGS, SensorId.TORQUE)):
            set_live(obj, lambda sensor=sensor: self._flags[sensor])  # type: ignore[misc]
        for k, obj in enumerate(LOOP_VALUES):
            set_live(obj, lambda k=k: self._loop[k])  # type: ignore[misc]

    def _reader(self, get: Callable[[Status], float | int]) -> Callable[[], Value]:
        return lambda: get(self._status)

    def _status_reader(self, ch: Channel) -> Callable[[], Value]:
        value = dict(CHANNEL_VALUES)[ch]
        source = SUBSTITUTED.get(ch)
        sensor = INVALID_WHEN_FAULTY.get(ch)
        # Read at every TPDO comparison (each period): the bits are added as ints (enum flag
        # arithmetic costs more than the rest), the limits come from _limits_of.
        faulty, twin = int(SensorFlags.FAULTY), Source.TWIN

        def status() -> int:
            s = self._status
            invalid = sensor is not None and bool(self._flags[sensor] & faulty)
            substituted = source is not None and source(s) == twin
            lower, upper = self._limits_of(ch)
            return channel_status_bits(value(s), lower, upper, invalid=invalid,
                                       substituted=substituted)
        return status

    def _limits_of(self, ch: Channel) -> tuple[float, float]:
        """The channel's (lower, upper) limits, kept while the device stored nothing."""
        if self._generation is None:
            return float(self._get(ch.lower_limit)), float(self._get(ch.upper_limit))
        generation = self._generation()
        if generation != self._limits_generation:
            self._limits = {}
            self._limits_generation = generation
        found = self._limits.get(ch)
        if found is None:
            found = self._limits[ch] = (float(self._get(ch.lower_limit)),
                                        float(self._get(ch.upper_limit)))
        return found

    def write(self, s: Status, position_flags: int, torque_flags: int,
              loop: tuple[int, ...] | None = None) -> None:
        """``*_flags``: the 0x2100 flags to show (the firmware's, plus INJECTED in test mode);
        ``loop``: the values of :data:`LOOP_VALUES` (default: unchanged)."""
        self._status = s
        self._flags = {SensorId.POSITION: position_flags, SensorId.TORQUE: torque_flags}
        if loop is not None:
            self._loop = tuple(v & 0xFFFFFFFF for v in loop)
        for obj, get in STORED_VALUES:
            value = get(s)
            if self._get(obj) != value:
                self._set(obj, value)
        self._update_emcy(s, position_flags, torque_flags)

    def _update_emcy(self, s: Status, position_flags: int, torque_flags: int) -> None:
        # Every period; an EMCY changes only when one of the four conditions does.
        conditions = (bool(position_flags & _FAULTY), bool(torque_flags & _FAULTY),
                      s.state == State.S11_FAULT, s.wear_flags != 0)
        if conditions == self._conditions:
            return
        flags = {SensorId.POSITION: position_flags, SensorId.TORQUE: torque_flags}
        wanted: dict[int, tuple[bool, int, bool]] = {
            EMCY_OF_SENSOR[sid]: (bool(f & SensorFlags.FAULTY), f, True)
            for sid, f in flags.items()}
        wanted[EmcyCode.DEVICE_SPECIFIC] = (s.state == State.S11_FAULT, int(s.state), False)
        # A step in a pump efficiency (sudden leak): while the twin re-converges.
        wanted[EmcyCode.EFFICIENCY_STEP] = (s.wear_flags != 0, s.wear_flags, False)
        for code, (active, detail_flags, substituted) in wanted.items():
            if active and code not in self.emcy_active:
                # manufacturer bytes: which sensor, its flags, substituted by the twin
                data = EmcyDetail(code & 0xFF, detail_flags, substituted, round(s.t)).pack()
                reg = ErrorRegister.GENERIC | ErrorRegister.MANUFACTURER
                self._raise(code, reg, data)
                self.emcy_active.add(code)
                # (sva.node.emcy logs every EMCY raised, at WARNING: once is enough)
                logger.debug("t=%.2f EMCY 0x%04X raised", s.t, code)
            elif not active and code in self.emcy_active:
                self._clear(code)
                self.emcy_active.discard(code)
                logger.info("t=%.2f EMCY 0x%04X cleared", s.t, code)
        self._conditions = conditions  # (not before: a raise that failed is tried again)

    def forget(self) -> None:
        """After a reset node (the device dropped its active errors itself)."""
        self.emcy_active.clear()
        self._conditions = None
