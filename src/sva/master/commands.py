"""Actuator commands, fault injection, and the waits on the process image.

* :class:`Commander`: commands are SDO downloads to ``Sva.COMMAND`` (GOTO: ``Sva.TARGET``
  first). A refusal is the abort 0x08000022; the reason is then read from ``Sva.REFUSAL``
  and raised as :class:`~sva.master.errors.CommandRefused`. A target outside the travel is
  refused by the range check of ``Sva.TARGET`` (aborts 0x06090030-32): reported as a
  refusal with ``Refusal.TARGET_OUT_OF_RANGE`` too. Fault injection writes ``Sva.TEST_MODE``
  then ``Sva.FAULT_SENSOR`` ... ``Sva.FAULT_ACTION``.
* :class:`Waiter`: waits are driven by the TPDOs (the process image's condition), never by
  SDO polling. :meth:`Waiter.wait_for` counts by default only states received after the
  last accepted command, and for :data:`STALE_STATE_WINDOW` s after it ignores a sample
  that still shows the state from before it (the device's loop may publish one snapshot it
  took just before the command was applied).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass

from sva.master.errors import (
    ABORT_DEVICE_STATE,
    ABORT_LOCAL_CONTROL,
    CommandRefused,
    MasterError,
    SdoError,
    TestModeRefused,
    Timeout,
    UnexpectedState,
)
from sva.master.pdo import ProcessImage, TpdoReceiver
from sva.master.records import KEY_STATE, ProcessData
from sva.master.sdo import SdoAccess
from sva.profile import Command, FaultAction, FaultKind, Refusal, SensorId, State, Sva

logger = logging.getLogger(__name__)

__all__ = ["SENSORS", "STALE_STATE_WINDOW", "CommandMark", "Commander", "ProgressCallback",
           "Waiter"]

#: Sensor names for ``Sva.FAULT_SENSOR`` (fault sensor select).
SENSORS: Mapping[str, int] = {sensor.key: int(sensor) for sensor in SensorId}
#: Seconds after an accepted command during which a state sample equal to the state before
#: the command is taken as stale (see :meth:`Waiter.wait_for`).
STALE_STATE_WINDOW = 0.2
#: SDO aborts of a value outside the object's range (CiA 301: range, too high, too low).
_RANGE_ABORTS = (0x06090030, 0x06090031, 0x06090032)

ProgressCallback = Callable[[ProcessData], None]


@dataclass(frozen=True)
class CommandMark:
    """Where the last accepted command sits in the stream of TPDO frames.

    :ivar seq: the process image's frame number when it was accepted.
    :ivar time: :func:`time.monotonic` then (``None``: no command yet).
    :ivar pre_state: the state received before it.
    """

    seq: int = 0
    time: float | None = None
    pre_state: State | None = None


class Commander:
    """Commands and fault injection by SDO."""

    def __init__(self, sdo: SdoAccess, image: ProcessImage, node_id: int) -> None:
        self._sdo = sdo
        self._image = image
        self._node_id = node_id
        self._mark = CommandMark()

    @property
    def mark(self) -> CommandMark:
        return self._mark

    def command(self, command: Command | int, target: float | None = None) -> None:
        """Send an actuator command; ``target`` (deg) goes to ``Sva.TARGET`` first and is
        required for ``GOTO``.

        :raises CommandRefused: the device refused it (reason from ``Sva.REFUSAL``).
        :raises SdoError: any other SDO failure.
        """
        if command in Command.__members__.values():
            command = Command(command)  # other numbers are sent as they are
        if command == Command.GOTO and target is None:
            raise ValueError("GOTO needs a target position")
        pre_state = self._image.snapshot().state
        if target is not None:
            try:
                self._sdo.set(Sva.TARGET, float(target))
            except SdoError as exc:
                if exc.code in _RANGE_ABORTS:
                    raise CommandRefused(command, Refusal.TARGET_OUT_OF_RANGE) from exc
                raise
        try:
            self._sdo.set(Sva.COMMAND, int(command))
        except SdoError as exc:
            if exc.code != ABORT_DEVICE_STATE:
                raise
            raise self._refusal(command) from exc
        with self._image.cond:  # the frame number and the time of acceptance, together
            self._mark = CommandMark(self._image.seq, time.monotonic(), pre_state)
        logger.info("command %s accepted", getattr(command, "name", command))

    def _refusal(self, command: Command | int) -> CommandRefused:
        raw = int(self._sdo.get(Sva.REFUSAL))
        try:
            reason = Refusal(raw)
        except ValueError:
            return CommandRefused(command, Refusal.NONE, f"refused, unknown reason code {raw}")
        # "not allowed in the present state" is only useful with the state: one more upload,
        # made only on this refusal (the TPDO's state may be a sample older than the refusal).
        state = self._state_now() if reason == Refusal.NOT_ALLOWED_IN_STATE else None
        return CommandRefused(command, reason, state=state)

    def _state_now(self) -> State | None:
        try:
            return State(int(self._sdo.get(Sva.STATE)))
        except (SdoError, ValueError) as exc:
            logger.debug("state after a refusal not read: %s", exc)
            return None

    def _enable_test_mode(self) -> None:
        try:
            self._sdo.set(Sva.TEST_MODE, 1)
        except SdoError as exc:
            if exc.code == ABORT_LOCAL_CONTROL:
                raise TestModeRefused(
                    f"node 0x{self._node_id:02X} refuses fault injection: it does not run in "
                    "test mode (start it with --test-mode)", exc.code, exc.index,
                    exc.subindex) from exc
            raise

    def inject_fault(self, sensor: str, kind: FaultKind | str | int, value: float = 0.0
                     ) -> None:
        """Inject a sensor fault (the node must run in test mode).

        :param sensor: ``position`` or ``torque``.
        :param kind: a :class:`~sva.profile.FaultKind` (or its name / number).
        :param value: the fault's value (stuck value, bias, amplitude...).
        :raises TestModeRefused: the node does not allow fault injection.
        """
        select = _sensor_select(sensor)
        fault = FaultKind[kind.upper()] if isinstance(kind, str) else FaultKind(kind)
        if fault == FaultKind.NONE:
            raise ValueError("fault kind NONE: use clear_fault()")
        self._enable_test_mode()
        self._sdo.set(Sva.FAULT_SENSOR, select)
        self._sdo.set(Sva.FAULT_KIND, int(fault))
        self._sdo.set(Sva.FAULT_VALUE, float(value))
        self._sdo.set(Sva.FAULT_ACTION, int(FaultAction.INJECT))
        logger.info("fault %s (%g) injected on the %s sensor", fault.name, value, sensor)

    def clear_fault(self, sensor: str) -> None:
        """Clear an injected fault on ``sensor``."""
        select = _sensor_select(sensor)
        self._enable_test_mode()
        self._sdo.set(Sva.FAULT_SENSOR, select)
        self._sdo.set(Sva.FAULT_ACTION, int(FaultAction.CLEAR))
        logger.info("fault cleared on the %s sensor", sensor)


class Waiter:
    """Waits on the process image (TPDOs), in the calling thread."""

    def __init__(self, image: ProcessImage, receiver: TpdoReceiver, commander: Commander
                 ) -> None:
        self._image = image
        self._receiver = receiver
        self._commander = commander

    def wait_until(self, predicate: Callable[[ProcessData], bool], timeout: float,
                   progress_callback: ProgressCallback | None = None) -> ProcessData:
        """Wait until ``predicate(process_data)`` holds; it is checked now and after every
        TPDO frame, ``progress_callback(process_data)`` at each check.

        :raises Timeout: not within ``timeout`` seconds.
        """
        self._receiver.refresh()
        deadline = time.monotonic() + timeout
        image = self._image
        while True:
            data = image.snapshot()
            if progress_callback is not None:
                progress_callback(data)
            if predicate(data):
                return data
            left = deadline - time.monotonic()
            if left <= 0:
                raise Timeout(f"condition not met within {timeout:g} s (last: state "
                              f"{_state_name(data.state)}, position {_fmt(data.position)})")
            seen = data.seq
            with image.cond:
                image.cond.wait_for(lambda: image.seq != seen, left)  # noqa: B023

    def wait_for(self, states: State | Collection[State], timeout: float = 60.0,
                 progress_callback: ProgressCallback | None = None, *,
                 unexpected: Collection[State] = (), fresh: bool = True) -> State:
        """Wait until the actuator state (``Sva.STATE``, by TPDO) is one of ``states``.

        See :meth:`SvaMaster.wait_for <sva.master.client.SvaMaster.wait_for>`.
        """
        targets = frozenset([states] if isinstance(states, State) else states)
        self._receiver.refresh()
        if KEY_STATE not in self._receiver.mapped_objects():
            raise MasterError(f"the actuator state {Sva.STATE} is not mapped in an enabled "
                              "TPDO")
        reached = _state_reached(targets, frozenset(unexpected) - targets,
                                 self._commander.mark if fresh else CommandMark())
        try:
            data = self.wait_until(reached, timeout, progress_callback)
        except Timeout:
            wanted = " or ".join(s.name for s in sorted(targets))
            last = self._image.snapshot()
            raise Timeout(f"actuator not in {wanted} within {timeout:g} s (last state "
                          f"{_state_name(last.state)}, position {_fmt(last.position)})"
                          ) from None
        state = data.state
        assert state is not None
        return state

    def wait_for_process_data(self, timeout: float = 2.0) -> ProcessData:
        """Wait until every enabled TPDO was received at least once since the mapping was
        read.

        :raises Timeout: if one of them did not come within ``timeout``.
        """
        self._receiver.refresh()
        layouts = self._receiver.layouts()
        image = self._image
        try:
            return self.wait_until(lambda _: all(image.frames(lay.cob_id) for lay in layouts),
                                   timeout)
        except Timeout:
            missing = [f"TPDO{lay.number}" for lay in layouts if not image.frames(lay.cob_id)]
            raise Timeout(f"no {', '.join(missing)} within {timeout:g} s") from None


def _state_reached(targets: frozenset[State], stop: frozenset[State], mark: CommandMark
                   ) -> Callable[[ProcessData], bool]:
    """The predicate of :meth:`Waiter.wait_for`: a fresh state sample in ``targets``."""

    def reached(data: ProcessData) -> bool:
        sample, state = data.sample(*KEY_STATE), data.state
        if sample is None or sample.seq <= mark.seq or state is None:
            return False
        if mark.time is not None and state == mark.pre_state and \
                sample.received - mark.time < STALE_STATE_WINDOW:
            return False
        if state in stop:
            raise UnexpectedState(state, targets)
        return state in targets

    return reached


def _sensor_select(sensor: str) -> int:
    try:
        return SENSORS[sensor.lower()]
    except KeyError:
        raise ValueError(f"unknown sensor {sensor!r} (position or torque)") from None


def _state_name(state: State | None) -> str:
    return "unknown" if state is None else state.name


def _fmt(value: float | None) -> str:
    return "unknown" if value is None else f"{value:.2f}"
