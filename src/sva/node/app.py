"""The SVA application on the CANopen device: the actuator's firmware served through the EDS.

:class:`ActuatorNode` couples one :class:`~sva.firmware.Firmware` and the actuator's I/O (an
:class:`~sva.firmware.io.ActuatorIO`: the simulated :class:`~sva.world.World`, or a HIL rig's
sensors and drive) to one :class:`~sva.node.device.CanopenDevice`:

* a real-time loop runs one control period every 10 ms (``speed`` > 1 runs a simulated world
  faster than the wall clock for tests): the I/O applies the last drive command and is
  sampled, the firmware computes the next one. It counts deadline overruns (a step that ends
  after the start of the next period) and never skips a step: if it falls more than
  ``max_lag`` behind, it logs, counts a lag reset and carries on from now;
* after each period the firmware's status is published: the object dictionary serves it
  from then on, read when an SDO upload or a TPDO needs it (:mod:`sva.node.publish`);
* remote writes to the command, the fault-injection action and the live settings are
  applied inside the write veto, atomically with the check: a command the actuator's state
  refuses gets abort 0x08000022, the reason lands in the refusal object and nothing else
  changes;
* NMT reset node restarts the firmware only: the I/O (the valve) stays where it is, and the
  new firmware boots from its readings (:meth:`Firmware.boot <sva.firmware.Firmware.boot>`);
* when the device's master consumer (0x2500) reports the master lost, the next period gives
  the firmware the reaction's command (0x2500 sub 3: hold, close to the fail-safe position,
  ESD), through the same firmware entry point as a command from the bus;
* with ``autostart=False`` the node powers up in SIIS bootloader mode (:mod:`sva.node.program`):
  until a master starts the application in 0x1F51 the firmware is not stepped, the I/O gets
  the bootloader's holding drive and nothing is published; the start is a reset node.

Every object is named through :mod:`sva.profile`. Lock order: the device lock (held while the
veto runs) may take the application lock; the loop never holds the application lock while it
calls into the device, so the two cannot deadlock.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from os import PathLike
from typing import Protocol

import can

from sva.config.schema import ActuatorConfig
from sva.firmware import Firmware, Status
from sva.firmware.io import ActuatorIO, FaultInjector
from sva.node import heap
from sva.node.device import CanopenDevice
from sva.node.dispatch import ReceiveFilters
from sva.node.errors import AbortCode
from sva.node.lss import LssStore
from sva.node.od import Value
from sva.node.program import BOOTLOADER_DRIVE
from sva.node.publish import StatusWriter
from sva.node.sdo import DEFAULT_SDO_TIMEOUT
from sva.node.signature import SignatureRecorder
from sva.node.strokelog import StrokeLog
from sva.profile import (
    SETTINGS,
    Command,
    EmcyCode,
    ErrorRegister,
    FaultAction,
    FaultKind,
    MasterLossReaction,
    Refusal,
    SensorFlags,
    SensorId,
    Setting,
    Sva,
)
from sva.profile.objects import Obj

logger = logging.getLogger(__name__)

_SETTING_OF: dict[tuple[int, int], Setting] = {s.obj.key: s for s in SETTINGS}

#: The commands a master loss gives the firmware, in order: the next one is tried only when
#: the firmware refuses the previous one for a reason in :data:`_ESCALATE`; any other refusal
#: means there is nothing to do (at rest, closed, ESD already under way).
_LOSS_COMMANDS: dict[MasterLossReaction, tuple[Command, ...]] = {
    MasterLossReaction.NONE: (),
    MasterLossReaction.HOLD: (Command.HOLD,),
    MasterLossReaction.FAIL_SAFE: (Command.CLOSE, Command.ESD),
    MasterLossReaction.ESD: (Command.ESD,),
}
#: The drive cannot close under control: the spring (ESD) is the way to the fail-safe position.
_ESCALATE = frozenset({Refusal.NO_POSITION_SOURCE, Refusal.FAULT_ACTIVE})
#: Seconds between two runs of the device timers (heartbeat, TPDO event timers, EMCY
#: inhibit, SDO timeout) at most, between the periods of :func:`run_periods`.
TIMER_INTERVAL = 0.005


@dataclass
class LoopStats:
    period_us: int = 0
    steps: int = 0
    overruns: int = 0
    lag_resets: int = 0
    max_step_us: int = 0
    publishes: int = 0


class ActuatorNode:
    """One SVA node on a bus: firmware + I/O + CANopen device.

    :param io: the actuator's hardware; it outlives firmware resets. In test mode, fault
        injection (0x2101) needs an I/O that is also a
        :class:`~sva.firmware.io.FaultInjector`.
    :param node_id: 1..127, or 0xFF: unconfigured, waiting for a node-ID by LSS.
    :param serial_number: 0x1018 sub 4 (the LSS address); ``lss_store``: where LSS store
        configuration writes (see :mod:`sva.node.lss`).
    :param use_notifier: False when something else feeds the device its frames (a
        :class:`~sva.node.field.NodeSet`: one receive path for many nodes on one bus).
    :param autostart: False: SIIS power-up in bootloader mode (see the module doc).
    :param sdo_timeout: seconds on ``clock`` after which a silent segmented SDO transfer is
        aborted (see :class:`~sva.node.device.CanopenDevice`).
    :param receive_filters: filter the bus to the node's own CAN-IDs while it runs (see
        :class:`~sva.node.dispatch.ReceiveFilters`); for a bus the node has to itself.
    """

    def __init__(self, bus: can.BusABC, node_id: int, eds_path: str | PathLike[str],
                 config: ActuatorConfig | None = None, *, io: ActuatorIO,
                 speed: float = 1.0, test_mode: bool = False,
                 parameter_file: str | PathLike[str] | None = None,
                 clock: Callable[[], float] = time.monotonic, max_lag: float = 1.0,
                 publish_period: float = 0.01, serial_number: int | None = None,
                 lss_store: LssStore | None = None, use_notifier: bool = True,
                 autostart: bool = True, receive_filters: bool = False,
                 sdo_timeout: float = DEFAULT_SDO_TIMEOUT) -> None:
        if not speed > 0.0:
            raise ValueError("speed must be > 0")
        self.config = config or ActuatorConfig()
        self.io = io
        self.speed = speed
        self.test_mode = test_mode
        self.max_lag = max_lag
        self.use_notifier = use_notifier
        self.publish_period = publish_period
        self._clock = clock
        self._lock = threading.RLock()
        self._after_commit: tuple[Command, float] | None = None
        self._generation = 0  # bumped by every remote write that changes the firmware
        # The device replays the saved parameters through the veto, which applies the saved
        # settings to this firmware one by one, as a master's SDO writes would. A refused
        # file is ignored as a whole, so after a replay the firmware the node runs starts
        # afresh below and _initialise_objects gives it the saved set that was accepted.
        # Without one (no file, nothing saved: the veto never ran) this one is as fresh.
        self.firmware = Firmware(self.config)
        self._vetoed = 0  # writes the veto judged: during the constructor, the replay's
        self.device = CanopenDevice(bus, node_id, eds_path, clock=clock,
                                    parameter_file=parameter_file, write_veto=self._veto,
                                    serial_number=serial_number, lss_store=lss_store,
                                    use_notifier=use_notifier, autostart=autostart,
                                    sdo_timeout=sdo_timeout)
        self._filters = (ReceiveFilters(bus, self.device.listener) if receive_filters
                         else None)
        if self._vetoed:
            self.firmware = Firmware(self.config)
        # The node keeps the stroke history (0x2600) and the last stroke's torque against
        # angle (0x2601); the firmware only reports.
        self.strokes, self.signature = StrokeLog(), SignatureRecorder()
        self.firmware.stroke_listeners += (self.strokes.on_stroke, self.signature.on_stroke)
        self._write_stroke_log()  # an empty log, not the EDS's empty DOMAIN
        self.status: Status = self.firmware.boot(io.read())
        self.stats = LoopStats(period_us=round(self.firmware.dt * 1e6))
        dev = self.device
        self._writer = StatusWriter(
            self.status, get_value=self._get, set_value=self._set,
            set_live=lambda obj, reader: dev.set_live_value(obj.index, obj.subindex, reader),
            raise_error=dev.raise_error, clear_error=dev.clear_error,
            generation=lambda: dev.store_generation)
        self.device.add_batch_write_listener(self._on_rpdo_written)
        self.device.add_reset_hook(self._on_reset_node)
        # Set by the device's master consumer (0x2500) when the master is lost; the next
        # period reacts, from the loop, like a command from the bus.
        self._master_lost = threading.Event()
        self.device.add_master_loss_listener(lambda _node_id: self._master_lost.set())
        self._loop_thread: threading.Thread | None = None
        self._next_publish = -math.inf
        self._stop = threading.Event()
        self.failed = threading.Event()  # set when the application loop died (see error)
        self.error: BaseException | None = None
        self._initialise_objects()

    # ---- life cycle ----------------------------------------------------------------------
    def start(self, *, thread: bool = True) -> None:
        """Start the CANopen services (boot-up, PRE-OPERATIONAL) and the loop."""
        self._stop.clear()
        self.device.start()
        if self._filters is not None:
            # once the services have subscribed: attached before, every subscription of the
            # start set the bus's filters anew (about ten set_filters, each a hub message)
            self._filters.attach()
        self._publish(self.status)
        if thread:
            self._loop_thread = threading.Thread(target=self.run, name="sva-loop", daemon=True)
            self._loop_thread.start()

    def stop(self) -> None:
        """Stop the loop, then the CANopen services (no more heartbeat or EMCY)."""
        self._stop.set()
        if self._loop_thread is not None and self._loop_thread is not threading.current_thread():
            self._loop_thread.join(timeout=5.0)
        self._loop_thread = None
        if self._filters is not None:
            self._filters.detach()  # before the stop, whose clear() would set them again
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
        run_periods([self], self._clock, self._stop, self.max_lag, duration)

    def begin_run(self, start: float) -> None:
        """The loop starts at ``start``: the first step publishes (see :func:`run_periods`)."""
        self._next_publish = start

    @property
    def period(self) -> float:
        """Wall-clock seconds of one control period (the firmware's, scaled by ``speed``)."""
        return self.firmware.dt / self.speed

    def step(self, now: float | None = None) -> bool:
        """One control period at ``now`` (default: the node's clock): exchange with the I/O,
        step the firmware, publish (at most every ``publish_period``), run the device's timers.

        :meth:`run` calls it in real time; a test may call it directly, with a fake clock,
        to drive the node deterministically. Returns False if the application failed (the
        EMCY 0x6000 is sent and :attr:`failed` is set).
        """
        t0 = self._clock() if now is None else now
        if not self.device.program.started:  # bootloader mode: the firmware does not run
            return _step_bootloader(self, t0)
        try:
            if self._master_lost.is_set():  # the device's master consumer timed out
                self._master_lost.clear()
                self._react_to_master_loss()
            with self._lock:
                fw = self.firmware
                readings = self.io.exchange(fw.drive, fw.dt)
                _, status = fw.step(readings, fw.dt)
                self.status = status
                generation = self._generation
                self.strokes.observe_torque(status.torque)
                self.signature.observe(status.position, status.torque)
                if self.strokes.generation != self._strokes_written:
                    self._write_stroke_log()
            self.stats.steps += 1
            if t0 >= self._next_publish and self._publish(status, generation):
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
            self.device.raise_error(EmcyCode.DEVICE_SOFTWARE, ErrorRegister.GENERIC
                                    | ErrorRegister.MANUFACTURER, b"LOOP")
        except Exception:  # pragma: no cover - the device itself is broken
            logger.exception("could not send the EMCY")
        self.failed.set()

    # ---- object dictionary -----------------------------------------------------------------
    def _write_stroke_log(self) -> None:
        self._strokes_written = self.strokes.generation
        self._set(Sva.STROKE_LOG, self.strokes.encode())
        self._set(Sva.VALVE_SIGNATURE, self.signature.encode())  # same stroke end

    def _set(self, obj: Obj, value: Value) -> None:
        self.device.set_value(obj.index, obj.subindex, value)

    def _get(self, obj: Obj) -> Value:
        return self.device.get_value(obj.index, obj.subindex)

    def _initialise_objects(self) -> None:
        """Power-on values of the application settings.

        A setting saved with 0x1010 (already restored into the OD by the device) wins and is
        applied to the firmware; any other comes from the configuration file.
        """
        cfg = self.config
        configured = {s: s.to_object(getattr(getattr(cfg, s.section), s.key)) for s in SETTINGS}
        dev = self.device
        saved: dict[str, float] = {}
        for setting, value in configured.items():
            if dev.is_saved(*setting.obj.key):
                saved[setting.key] = setting.to_config(float(self._get(setting.obj)))
            else:
                self._set(setting.obj, value)
        if saved:
            try:
                with self._lock:
                    self.firmware.update_settings(**saved)
                logger.info("saved settings applied: %s", saved)
            except (ValueError, OverflowError) as exc:
                logger.warning("saved settings %s ignored (%s): using the configuration",
                               saved, exc)
                for setting, value in configured.items():
                    self._set(setting.obj, value)
        self._set(Sva.TARGET, self.firmware.target)
        self._set(Sva.TEST_MODE, 0)
        self._master_lost.clear()  # a loss before a reset node is not reacted to after it

    def _sensor_flags(self, s: Status) -> tuple[int, int]:
        """The firmware's flags, plus INJECTED where the I/O says a fault is injected."""
        pos, tq = s.position_flags, s.torque_flags
        if self.test_mode and isinstance(self.io, FaultInjector):
            if self.io.fault_injected(SensorId.POSITION):
                pos |= SensorFlags.INJECTED
            if self.io.fault_injected(SensorId.TORQUE):
                tq |= SensorFlags.INJECTED
        return int(pos), int(tq)

    def _publish(self, s: Status, generation: int | None = None) -> bool:
        """Write a status into the OD as one batch (TPDOs see all of it or none of it).

        ``generation`` is the command generation the status was computed at: if a remote
        write changed the firmware since (the veto runs under the device lock, which the batch
        holds), the status is stale and is dropped; the next period publishes a fresh one.
        """
        with self.device.batch():
            if generation is not None and generation != self._generation:
                return False
            self.stats.publishes += 1
            st = self.stats
            # in the order of publish.LOOP_VALUES
            loop = (st.period_us, st.steps, st.overruns, st.max_step_us, round(s.t * 1000))
            self._writer.write(s, *self._sensor_flags(s), loop)
        return True

    # ---- remote writes -------------------------------------------------------------------------
    def _veto(self, index: int, subindex: int, value: Value) -> int | None:
        """Check and apply application writes atomically; an abort code refuses the write."""
        self._vetoed += 1
        key = (index, subindex)
        if key == Sva.COMMAND.key:
            pending = self.device.pending_values()
            if pending:
                # Part of an RPDO: judge it with the frame's own target, apply it once the whole
                # frame is committed (all-or-nothing; see _on_rpdo_written).
                return self._check_command(int(value), pending)
            self._after_commit = None
            return self._apply_command(int(value))
        if index == Sva.TEST_MODE.index:
            return self._apply_fault_object(subindex, value)
        setting = _SETTING_OF.get(key)
        if setting is not None:
            with self._lock:
                try:
                    self.firmware.update_settings(**{setting.key: setting.to_config(
                        float(value))})
                except ValueError:
                    return AbortCode.INVALID_VALUE
        return None

    def _check_command(self, code: int, pending: dict[tuple[int, int], Value]) -> int | None:
        try:
            cmd = Command(code)
        except ValueError:
            return AbortCode.INVALID_VALUE
        target = float(pending.get(Sva.TARGET.key, self._get(Sva.TARGET)))
        with self._lock:
            refusal = self.firmware.check_command(cmd, target if cmd == Command.GOTO else None)
        if refusal != Refusal.NONE:
            self._set(Sva.REFUSAL, int(refusal))
            return AbortCode.DATA_DEVICE_STATE
        self._after_commit = (cmd, target)
        return None

    def _on_rpdo_written(self, writes: list[tuple[int, int, Value]]) -> None:
        """After an RPDO's objects are all stored: apply the command it carried."""
        deferred, self._after_commit = self._after_commit, None
        if deferred is None or not any((i, s) == Sva.COMMAND.key for i, s, _ in writes):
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
                self.firmware.last_refusal = Refusal.UNKNOWN_COMMAND
            self._set(Sva.REFUSAL, int(Refusal.UNKNOWN_COMMAND))
            return AbortCode.INVALID_VALUE
        refusal = self._execute(cmd, float(self._get(Sva.TARGET)))
        if refusal != Refusal.NONE:
            logger.info("command %s refused in %s: %s", cmd.name, self.firmware.state.name,
                        refusal.name)
            return AbortCode.DATA_DEVICE_STATE
        return None

    def _execute(self, cmd: Command, target: float) -> Refusal:
        """Apply a command to the firmware and show the outcome in the state objects."""
        with self._lock:
            refusal = self.firmware.command(cmd, target if cmd == Command.GOTO else None)
            state = self.firmware.state
            self._generation += 1
        self._set(Sva.REFUSAL, int(refusal))
        self._set(Sva.STATE, int(state))
        if refusal == Refusal.NONE:
            self._set(Sva.LAST_COMMAND, int(cmd))
        return refusal

    def _react_to_master_loss(self) -> None:
        """Give the firmware the command of the configured reaction to a master loss.

        Check and command under one hold of the application lock (a command from the bus
        cannot slip in between); the state objects are written afterwards (lock order).
        """
        raw = int(self._get(Sva.MASTER_LOSS_REACTION))
        try:
            reaction = MasterLossReaction(raw)
        except ValueError:  # the EDS limits make this unreachable; fail safe all the same
            reaction = MasterLossReaction.FAIL_SAFE
        applied = Command.NONE
        with self._lock:
            fw = self.firmware
            before = fw.state
            for cmd in _LOSS_COMMANDS[reaction]:
                refusal = fw.check_command(cmd)
                if refusal == Refusal.NONE:
                    fw.command(cmd)
                    applied = cmd
                    break
                if refusal not in _ESCALATE:
                    break
            state = fw.state
            if applied != Command.NONE:
                self._generation += 1
        if applied != Command.NONE:
            self._set(Sva.REFUSAL, int(Refusal.NONE))
            self._set(Sva.STATE, int(state))
            self._set(Sva.LAST_COMMAND, int(applied))
        self._set(Sva.MASTER_REACTION_COMMAND, int(applied))
        logger.warning("master lost: reaction %s, command %s (%s -> %s)", reaction.name,
                       applied.name, before.name, state.name)

    def _apply_fault_object(self, subindex: int, value: Value) -> int | None:
        if subindex == Sva.FAULT_VALUE.subindex and not math.isfinite(float(value)):
            return AbortCode.INVALID_VALUE
        if subindex == Sva.TEST_MODE.subindex:
            if int(value) and not (self.test_mode and isinstance(self.io, FaultInjector)):
                return AbortCode.DATA_LOCAL_CONTROL  # test mode only when the node allows it
            return None
        if subindex != Sva.FAULT_ACTION.subindex or int(value) == FaultAction.NONE:
            return None
        if not int(self._get(Sva.TEST_MODE)) or not isinstance(self.io, FaultInjector):
            return AbortCode.DATA_DEVICE_STATE
        try:
            sensor = SensorId(int(self._get(Sva.FAULT_SENSOR)))
            action = FaultAction(int(value))
        except ValueError:
            return AbortCode.INVALID_VALUE
        with self._lock:
            self._generation += 1
            if action == FaultAction.INJECT:
                kind = FaultKind(int(self._get(Sva.FAULT_KIND)))
                if kind == FaultKind.NONE:
                    return AbortCode.INVALID_VALUE
                self.io.inject_fault(sensor, kind, float(self._get(Sva.FAULT_VALUE)))
            else:
                self.io.clear_fault(sensor)
        return None

    def _on_reset_node(self) -> None:
        """NMT reset node: the firmware restarts from its power-on state and finds the valve
        where it is (the I/O, and the valve behind it, are not reset)."""
        with self._lock:
            self.firmware = Firmware(self.config)
            self.firmware.stroke_listeners += (self.strokes.on_stroke, self.signature.on_stroke)
            self.signature.abandon()  # the stroke in progress, if any, will not end
            self._write_stroke_log()  # the log outlives a reset node; the object is rewritten
            self.status = self.firmware.boot(self.io.read())
            self._generation += 1
        for code in list(self._writer.emcy_active):
            self.device.clear_error(code)
        self._writer.forget()
        self._initialise_objects()
        self._publish(self.status)
        logger.info("application reset: firmware booted in %s", self.firmware.state.name)


class _Stepped(Protocol):
    """What :func:`run_periods` steps: an :class:`ActuatorNode`."""

    @property
    def device(self) -> CanopenDevice: ...
    @property
    def stats(self) -> LoopStats: ...
    @property
    def period(self) -> float: ...
    def begin_run(self, start: float) -> None: ...
    def step(self, now: float | None = None) -> bool: ...


def run_periods(nodes: Sequence[_Stepped], clock: Callable[[], float], stop: threading.Event,
                max_lag: float, duration: float | None = None) -> None:
    """The real-time loop of one node or of a set of nodes sharing one thread.

    Every period each node runs one :meth:`ActuatorNode.step`, one after the other, in the
    order given (each step runs its device's timers); between periods every node's device
    timers run :data:`TIMER_INTERVAL` after the steps began, and then every interval, so no
    timer waits longer than that. Each
    node counts its own overruns (its step ended after the start of the next period), so the
    last nodes of a busy set show it first. Never skips a step: if the set falls more than
    ``max_lag`` behind, it logs, counts a lag reset on every node and carries on from now. A
    node whose step fails (see :meth:`ActuatorNode.step`) is stepped no more; the loop ends
    when none is left, at ``duration`` seconds or when ``stop`` is set.

    While the heap is held (:mod:`sva.node.heap`), the garbage collector runs in the idle
    time of a period (:func:`~sva.node.heap.collect_in_slack`), not in the middle of steps.
    """
    if not nodes:
        return
    period = nodes[0].period
    if any(abs(n.period - period) > 1e-12 for n in nodes):
        raise ValueError("the nodes of one loop need the same control period and speed")
    active = list(nodes)
    start = clock()
    deadline = start + period
    timers_due = start  # the device timers run again by then (a step runs them too)
    collect = False  # a garbage collection may run in this period's idle time
    for node in active:
        node.begin_run(start)
    while active and not stop.is_set():
        now = clock()
        if duration is not None and now - start >= duration:
            break
        if now < deadline:
            if now >= timers_due:
                for node in active:
                    node.device.process(now)
                timers_due = now + TIMER_INTERVAL
            elif collect:  # once a period, in the idle time before the next timers or step
                collect = False
                if heap.collect_in_slack(min(deadline, timers_due) - now) >= 0:
                    continue  # the collection took time: look at the clock again
            stop.wait(min(deadline, timers_due) - now)
            continue
        deadline += period
        collect = True
        # Each step runs its node's timers: the next sweep is due an interval after the
        # first of them (not right after the last step, which would run them twice).
        timers_due = now + TIMER_INTERVAL
        for node in list(active):
            t0 = clock()
            if not node.step(t0):
                active.remove(node)
                continue
            t1 = clock()
            st = node.stats
            st.max_step_us = max(st.max_step_us, round((t1 - t0) * 1e6))
            if t1 > deadline:
                st.overruns += 1
        late = clock() - deadline
        if late > max_lag:
            for node in active:
                node.stats.lag_resets += 1
            logger.warning("loop %.3f s behind real time: continuing from now", late)
            deadline += late
def _step_bootloader(node: ActuatorNode, t0: float) -> bool:
    """One period in bootloader mode: the I/O gets the holding drive, the firmware rests."""
    try:
        node.io.exchange(BOOTLOADER_DRIVE, node.firmware.dt)  # the valve is held
    except Exception as exc:
        node._fail(exc)
        return False
    node.stats.steps += 1
    node.device.process(t0)
    return True
