#!/usr/bin/env python3
"""Fuzz one CANopen node: seeded random frames on every COB-ID it listens to.

    PYTHONPATH=src .venv/bin/python scripts/fuzz_node.py [--frames 1000000] [--seed 443]

The frames (SDO requests, plausible and not, whole segmented transfers with right and wrong
sizes and toggles, PDO reconfigurations; RPDOs, NMT, SYNC, LSS 0x7E5/0x7E4, heartbeats of
other nodes and of itself, EMCY/TIME, remote and 29-bit frames) are fed straight into the
node's receive path (``CanopenDevice.listener``, no Notifier thread) with a fake clock that
jumps now and then, so that SDO and heartbeat timeouts fire; what the node sends is recorded.

After every frame the object dictionary is compared with the one before. Every change must be
explained by what the node answered:

* an SDO download the server acknowledged (expedited: the initiate response; segmented: the
  response to the last segment): the object holds exactly the bytes the client sent;
* a reset (the node sent its boot-up message after an NMT reset node / communication): the
  reset range is back at its defaults (the fuzzed node has no parameter file, so no save can
  be acknowledged, and none may be);
* an RPDO of the right length on a valid RPDO in OPERATIONAL (event-driven at once, synchronous
  at the next SYNC): its mapped objects hold the frame's bytes, all of them or none;
* 0x1001 / 0x1003 (the error register and history the EMCY producer maintains).

Anything else is a violation. A crash is an exception a handler logged (the dispatcher and
canopen's SDO server catch them, so they are counted from the log) or a handler error. At the
end the node is put into PRE-OPERATIONAL and must answer an SDO upload of 0x1000.
"""

from __future__ import annotations

import argparse
import logging
import random
import struct
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import can

from sva.node.device import CanopenDevice
from sva.node.od import default_eds_path
from sva.profile import NmtState, Sva

NODE_ID = 5
SDO_RX, SDO_TX, BOOT = 0x600 + NODE_ID, 0x580 + NODE_ID, 0x700 + NODE_ID
RPDO_COMM, RPDO_MAP = 0x1400, 0x1600
TPDO_COMM, TPDO_MAP = 0x1800, 0x1A00
#: What the EMCY producer writes by itself.
EMCY_INDICES = (0x1001, 0x1003)
#: Read-only status the device keeps by itself: the master supervision's state, losses and
#: reaction (0x2500 sub 4-6), which a valid write of sub 1/2 or time passing changes.
DEVICE_STATUS = frozenset((o.index, o.subindex) for o in (
    Sva.MASTER_STATE, Sva.MASTER_LOSSES, Sva.MASTER_REACTION_COMMAND))
SAVE, LOAD = 0x65766173, 0x64616F6C
F32_SPECIAL = [float("nan"), float("inf"), float("-inf"), 0.0, -0.0, 1e30, -1e30, 45.0, 90.0,
               5.0, 0.05, 3.0e-39]
RESTRICTED_IDS = [0x000, 0x001, 0x07F, 0x101, 0x180, 0x581, 0x5FF, 0x601, 0x67F, 0x6E0, 0x6FF,
                  0x701, 0x77F, 0x780, 0x7E4, 0x7E5, 0x7FF]
FREE_IDS = [0x080, 0x085, 0x0A0, 0x100, 0x185, 0x1A5, 0x205, 0x285, 0x305, 0x405, 0x505, 0x680]
U32_SPECIAL = [0, 1, 2, 0x7F, 0x80, 0xFF, 0x100, 0x7FF, 0x800, 0xFFFF, 0x10000, 0x7FFFFFFF,
               0x80000000, 0xFFFFFFFF, SAVE, LOAD, 0x40000080, 0x20000080, 0x1FFFF800]
OTHER_COBS = [0x080 + NODE_ID, 0x100, 0x180 + NODE_ID, 0x280 + NODE_ID, 0x600, 0x67F, 0x77F,
              0x700 + 0x20, 0x7FF, 0x581]

#: How long a stalled client stays silent: past the default SDO timeout (1 s).
STALL = 1.2

Key = tuple[int, int]


class RecordingBus(can.BusABC):
    """A bus that keeps what the node sends and never receives (frames go in directly)."""

    def __init__(self) -> None:
        super().__init__(channel="fuzz")
        self.sent: list[can.Message] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        return None, False


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


class _CrashLog(logging.Handler):
    """Counts records carrying an exception: the handlers' guards log every crash this way."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.crashes: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        if record.exc_info:
            self.crashes.append(f"{record.name}: {record.getMessage()} ({record.exc_info[1]!r})")


@dataclass
class Report:
    seed: int
    frames: int = 0
    seconds: float = 0.0
    accepted_writes: int = 0
    accepted_by_index: Counter[int] = field(default_factory=Counter)
    aborts: Counter[int] = field(default_factory=Counter)
    rpdos_applied: int = 0
    resets: int = 0
    sdo_timeouts: int = 0
    handler_errors: int = 0
    crashes: list[str] = field(default_factory=list)
    violations: list[str] = field(default_factory=list)
    answers_afterwards: bool = False

    @property
    def ok(self) -> bool:
        return (not self.crashes and not self.violations and self.handler_errors == 0
                and self.answers_afterwards)

    def lines(self) -> list[str]:
        rate = self.frames / self.seconds if self.seconds else 0.0
        aborts = ", ".join(f"0x{code:08X}: {n}" for code, n in sorted(self.aborts.items()))
        written = ", ".join(f"0x{i:04X}: {n}" for i, n in sorted(self.accepted_by_index.items()))
        return [
            f"seed {self.seed}: {self.frames} frames in {self.seconds:.1f} s ({rate:.0f} frames/s)",
            f"accepted SDO writes: {self.accepted_writes} ({written})",
            f"aborts by code: {aborts}",
            f"RPDOs applied: {self.rpdos_applied}, resets: {self.resets}, "
            f"SDO timeouts: {self.sdo_timeouts}",
            f"crashes: {len(self.crashes) + self.handler_errors} "
            f"(logged exceptions {len(self.crashes)}, handler errors {self.handler_errors})",
            f"unexplained object changes: {len(self.violations)}",
            f"answers an SDO upload afterwards: {self.answers_afterwards}",
            *[f"  crash: {c}" for c in self.crashes[:10]],
            *[f"  violation: {v}" for v in self.violations[:10]],
        ]


class FrameSource:
    """Seeded frames: mostly plausible requests on real objects, some garbage."""

    def __init__(self, rng: random.Random, device: CanopenDevice) -> None:
        self.rng = rng
        self.entries = list(device.dictionary.entries())
        self.writable = [e for e in self.entries if e.writable]
        self.mappable = [e for e in self.entries if e.mappable and e.size is not None]
        #: Frames of a sequence in progress; None: the client stalls (the clock jumps).
        self.queue: list[can.Message | None] = []

    def next(self) -> can.Message | None:
        rng = self.rng
        if self.queue and rng.random() < 0.8:
            return self.queue.pop(0)
        pick = rng.random()
        if pick < 0.40:
            return self._sdo()
        if pick < 0.55:
            return self._rpdo()
        if pick < 0.65:
            return self._nmt()
        if pick < 0.75:
            sync = rng.choice([0x080, 0x080, 0x0A0, 0x100])  # SYNC, moved SYNC, TIME
            return _msg(sync, rng.randbytes(rng.choice([0, 1, 1, 2])))
        if pick < 0.82:
            return _msg(rng.choice([0x7E5, 0x7E4]), rng.randbytes(rng.choice([8, 8, 8, 3])))
        if pick < 0.92:
            node = rng.choice([0x20, 0x21, NODE_ID, rng.randrange(1, 128)])
            return _msg(0x700 + node, bytes([rng.choice([0x00, 0x04, 0x05, 0x7F, 0xFF])]))
        if pick < 0.97:
            return _msg(rng.choice(OTHER_COBS), rng.randbytes(rng.randrange(0, 9)))
        return self._odd_frame()

    def _odd_frame(self) -> can.Message:
        rng = self.rng
        cob = rng.choice([SDO_RX, 0x000, 0x205, 0x080])
        if rng.random() < 0.5:
            return can.Message(arbitration_id=cob, is_remote_frame=True, dlc=rng.randrange(0, 9),
                               is_extended_id=False)
        return can.Message(arbitration_id=cob, is_extended_id=True, data=rng.randbytes(8))

    def _nmt(self) -> can.Message:
        rng = self.rng
        command = rng.choice([0x01, 0x01, 0x01, 0x02, 0x80, 0x80, 0x81, 0x82, rng.randrange(256)])
        target = rng.choice([0, NODE_ID, NODE_ID, 0x20])
        data = bytes([command, target])
        if rng.random() < 0.05:
            data = rng.randbytes(rng.randrange(0, 9))
        return _msg(0x000, data)

    def _rpdo(self) -> can.Message:
        rng = self.rng
        cob = rng.choice([0x205, 0x205, 0x305, 0x405, 0x505, 0x1A5, 0x285])
        if rng.random() < 0.6:
            data = bytes([rng.randrange(0, 10)]) + struct.pack("<f", rng.choice(F32_SPECIAL))
        else:
            data = rng.randbytes(rng.randrange(0, 9))
        return _msg(cob, data)

    def _value(self, size: int | None, is_float: bool) -> bytes:
        rng = self.rng
        if is_float and rng.random() < 0.7:
            return struct.pack("<f", rng.choice(F32_SPECIAL))
        if size == 4 and rng.random() < 0.6:
            choice = rng.random()
            if choice < 0.4:
                value = rng.choice(U32_SPECIAL)
            elif choice < 0.7:
                can_id = rng.choice(RESTRICTED_IDS + FREE_IDS)
                value = can_id | rng.choice([0, 0, 0x80000000])
            else:
                entry = rng.choice(self.mappable)
                value = (entry.index << 16) | (entry.subindex << 8) | entry.bit_length
            return struct.pack("<L", value)
        if size is not None and rng.random() < 0.8:
            return rng.randbytes(size)
        return rng.randbytes(rng.randrange(0, 12))

    def _sdo(self) -> can.Message | None:
        rng = self.rng
        pick = rng.random()
        entry = rng.choice(self.writable if rng.random() < 0.7 else self.entries)
        index, sub = entry.index, entry.subindex
        if rng.random() < 0.05:
            index, sub = rng.choice([(0x3000, 0), (0x1F00, 0), (index, rng.randrange(0, 0x30))])
        if pick < 0.45:
            data = self._value(entry.size, entry.is_float)
            if len(data) <= 4 and rng.random() < 0.7:
                command = 0x23 | ((4 - len(data)) << 2) if rng.random() < 0.9 else 0x22
                return _msg(SDO_RX, struct.pack("<BHB", command, index, sub) + data.ljust(4, b"\0"))
            self._queue_segmented(index, sub, data, entry.size)
            return self._sdo()  # the transfer's frames follow from the queue
        if pick < 0.55:
            self._queue_pdo_reconfiguration()
            return self._sdo()
        if pick < 0.75:
            return _msg(SDO_RX, struct.pack("<BHB", 0x40, index, sub) + bytes(4))
        if pick < 0.85:  # a lone segment, upload segment, abort or block request
            command = rng.choice([0x00, 0x10, 0x01, 0x0B, 0x60, 0x70, 0x80, 0xA0, 0xC0, 0xE0])
            return _msg(SDO_RX, bytes([command]) + rng.randbytes(7))
        data = rng.randbytes(rng.choice([8, 8, 8, 0, 3, 7]))
        return _msg(SDO_RX, data)

    def _queue_segmented(self, index: int, sub: int, data: bytes, size: int | None) -> None:
        """A whole segmented download, sometimes announcing or toggling wrongly."""
        rng = self.rng
        if size is not None and rng.random() < 0.2:  # the object's size, and other data
            announced, data = size, rng.randbytes(rng.choice([size - 1, size + 1, size + 7]))
        else:
            announced = len(data) + rng.choice([0, 0, 0, 0, 1, -1])
        sized = rng.random() < 0.8
        command = 0x21 if sized else 0x20
        frames = [struct.pack("<BHB", command, index, sub) + struct.pack("<L", max(0, announced))]
        toggle = 0
        chunks = [data[i:i + 7] for i in range(0, len(data), 7)] or [b""]
        for n, chunk in enumerate(chunks):
            last = n == len(chunks) - 1
            segment = toggle | ((7 - len(chunk)) << 1) | int(last)
            if rng.random() < 0.03:
                segment ^= 0x10  # wrong toggle
            frames.append(bytes([segment]) + chunk.ljust(7, b"\0"))
            toggle ^= 0x10
        queued: list[can.Message | None] = [_msg(SDO_RX, f) for f in frames]
        if rng.random() < 0.1:  # the client goes silent past the SDO timeout
            queued = [*queued[: rng.randrange(1, len(queued) + 1)], None]
        self.queue.extend(queued)

    def _queue_pdo_reconfiguration(self) -> None:
        """The writes a master makes to remap a PDO; sometimes out of order or with bad IDs."""
        rng = self.rng
        n = rng.randrange(4)
        comm, mapping = rng.choice([(RPDO_COMM + n, RPDO_MAP + n), (TPDO_COMM + n, TPDO_MAP + n)])
        can_id = rng.choice(FREE_IDS + RESTRICTED_IDS[:3] + [0x205 + 0x100 * n, 0x185 + 0x100 * n])
        count = rng.randrange(0, 3)
        entries = [rng.choice(self.mappable) for _ in range(count)]
        writes = [(comm, 1, 0x80000000 | can_id, 4), (mapping, 0, 0, 1)]
        writes += [(mapping, k + 1, (e.index << 16) | (e.subindex << 8) | e.bit_length, 4)
                   for k, e in enumerate(entries)]
        writes += [(mapping, 0, count, 1), (comm, 2, rng.choice([0, 1, 5, 254, 255, 241]), 1),
                   (comm, 1, can_id, 4)]
        if rng.random() < 0.2:
            rng.shuffle(writes)
        for index, sub, value, size in writes:
            command = 0x23 | ((4 - size) << 2)
            data = value.to_bytes(size, "little").ljust(4, b"\0")
            self.queue.append(_msg(SDO_RX, struct.pack("<BHB", command, index, sub) + data))


def _msg(can_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=can_id, is_extended_id=False, data=data)


class Oracle:
    """What the node's answers explain, and the check of the dictionary against it."""

    def __init__(self, device: CanopenDevice, report: Report) -> None:
        self.device = device
        self.report = report
        self.defaults = dict(device._store._data)
        self.transfer: tuple[Key, bytearray] | None = None  # the client's open download
        self.sync_frames: dict[int, bytes] = {}  # RPDO number -> last right-length frame

    def check(self, msg: can.Message, before: dict[Key, bytes], state: NmtState,
              answers: list[can.Message]) -> None:
        after = self.device._store._data
        changed = {k for k, v in after.items() if before[k] != v}
        expected: dict[Key, bytes] = {}
        reset_ranges: list[range] = []
        data = bytes(msg.data) if not msg.is_remote_frame else b""
        plain = not (msg.is_remote_frame or msg.is_extended_id)
        served = state in (NmtState.PRE_OPERATIONAL, NmtState.OPERATIONAL)
        if plain and served and msg.arbitration_id == SDO_RX and len(data) == 8:
            expected.update(self._sdo(data, answers))
            # As the device: any acknowledged write of an RPDO's parameters reloads that RPDO
            # and drops the frame it buffered for the next SYNC (changed or not).
            for n in {key[0] - RPDO_COMM for key in expected if key[0] - RPDO_COMM in range(4)} \
                    | {key[0] - RPDO_MAP for key in expected if key[0] - RPDO_MAP in range(4)}:
                self.sync_frames.pop(n, None)
        if (state == NmtState.OPERATIONAL) != (self.device.nmt_state == NmtState.OPERATIONAL):
            self.sync_frames.clear()  # entering or leaving OPERATIONAL drops buffered RPDOs
        self._aborts(answers)
        if any(a.arbitration_id == BOOT and bytes(a.data) == b"\x00" for a in answers):
            self.report.resets += 1
            self.transfer = None
            self.sync_frames.clear()
            whole = plain and msg.arbitration_id == 0 and data[:1] == b"\x81"
            reset_ranges = [range(0x1000, 0x2000)] + ([range(0x2000, 0xA000)] if whole else [])
        elif plain and state == NmtState.OPERATIONAL:
            expected.update(self._pdo(msg.arbitration_id, data, before, changed))
        for key, value in expected.items():
            if after[key] != value:
                self._violation(msg, key, before[key], after[key], f"expected {value.hex()}")
        for key in changed - set(expected):
            if key[0] in EMCY_INDICES or key in DEVICE_STATUS:
                continue
            if any(key[0] in r for r in reset_ranges) and after[key] == self.defaults[key]:
                continue
            self._violation(msg, key, before[key], after[key], "unexplained")

    def after_timers(self, before: dict[Key, bytes], answers: list[can.Message]) -> None:
        self._aborts(answers)
        after = self.device._store._data
        for key in (k for k, v in after.items() if before[k] != v):
            if key[0] not in EMCY_INDICES and key not in DEVICE_STATUS:
                self.report.violations.append(f"timers changed 0x{key[0]:04X}:{key[1]:02X}")

    def _violation(self, msg: can.Message, key: Key, old: bytes, new: bytes, why: str) -> None:
        self.report.violations.append(
            f"frame 0x{msg.arbitration_id:03X} {bytes(msg.data).hex()}: 0x{key[0]:04X}:"
            f"{key[1]:02X} {old.hex()} -> {new.hex()} ({why})")

    def _aborts(self, answers: list[can.Message]) -> None:
        for answer in answers:
            if answer.arbitration_id == SDO_TX and answer.data[0] == 0x80:
                self.report.aborts[struct.unpack_from("<L", answer.data, 4)[0]] += 1
                self.transfer = None

    def _sdo(self, request: bytes, answers: list[can.Message]) -> dict[Key, bytes]:
        """The write an acknowledged download made, from the client's side of the exchange."""
        replies = [bytes(a.data) for a in answers if a.arbitration_id == SDO_TX]
        reply = replies[0] if replies else b""
        command = request[0]
        ccs = command & 0xE0
        if ccs in (0x20, 0x40, 0xA0, 0xC0):
            self.transfer = None  # an initiate ends whatever was open
        if not reply or reply[0] == 0x80:
            return {}
        key = struct.unpack_from("<HB", request, 1)
        if ccs == 0x20 and reply[0] == 0x60:
            if not command & 0x02:
                self.transfer = ((key[0], key[1]), bytearray())
                return {}
            size = 4 - ((command >> 2) & 3) if command & 0x01 else self._own_size(key)
            return self._accepted((key[0], key[1]), request[4:4 + size])
        if ccs == 0x00 and reply[0] & 0xE0 == 0x20 and self.transfer is not None:
            target, buffer = self.transfer
            buffer.extend(request[1:8 - ((command >> 1) & 7)])
            if command & 0x01:
                self.transfer = None
                return self._accepted(target, bytes(buffer))
        return {}

    def _own_size(self, key: tuple[int, int]) -> int:
        size = self.device.dictionary.entry(*key).size
        return size if size is not None and size <= 4 else 4

    def _accepted(self, key: Key, data: bytes) -> dict[Key, bytes]:
        self.report.accepted_writes += 1
        self.report.accepted_by_index[key[0]] += 1
        if key[0] in (0x1010, 0x1011, *EMCY_INDICES):
            return {}  # commands: nothing stored (a save must have been refused: no file)
        return {key: data}

    def _pdo(self, cob: int, data: bytes, before: dict[Key, bytes],
             changed: set[Key]) -> dict[Key, bytes]:
        expected: dict[Key, bytes] = {}
        sync_cob = _u32(before[(0x1005, 0)]) & 0x7FF
        # As the device: one RPDO per CAN-ID, the highest-numbered of those sharing one.
        owner = {_u32(before[(RPDO_COMM + n, 1)]) & 0x7FF: n for n in range(4)
                 if not _u32(before[(RPDO_COMM + n, 1)]) & 0x80000000}
        valid = [n for n in range(4) if not _u32(before[(RPDO_COMM + n, 1)]) & 0x80000000]
        for n in valid:
            slices = _slices(before, n, data)
            synchronous = before[(RPDO_COMM + n, 2)][0] <= 240
            if owner.get(cob) == n and slices is not None:
                if synchronous:
                    self.sync_frames[n] = data
                else:
                    expected.update(self._applied(slices, changed))
            # A SYNC applies what every valid synchronous RPDO buffered, including one that
            # has since lost its CAN-ID to a higher-numbered RPDO (the frame was its own).
            if cob == sync_cob and len(data) <= 1 and synchronous and n in self.sync_frames:
                frame = self.sync_frames.pop(n)
                slices = _slices(before, n, frame)
                if slices is not None:
                    expected.update(self._applied(slices, changed))
        return expected

    def _applied(self, slices: dict[Key, bytes], changed: set[Key]) -> dict[Key, bytes]:
        """All or nothing: if the RPDO changed any object, all must hold the frame's bytes."""
        if changed & set(slices):
            self.report.rpdos_applied += 1
            return slices
        return {}


def _u32(data: bytes) -> int:
    return int.from_bytes(data, "little")


def _slices(od: dict[Key, bytes], n: int, data: bytes) -> dict[Key, bytes] | None:
    """The objects RPDO n+1 maps and the frame's bytes for them (None: wrong length)."""
    slices: dict[Key, bytes] = {}
    offset = 0
    for sub in range(1, od[(RPDO_MAP + n, 0)][0] + 1):
        mapping = _u32(od[(RPDO_MAP + n, sub)])
        size = (mapping & 0xFF) // 8
        slices[(mapping >> 16, (mapping >> 8) & 0xFF)] = data[offset:offset + size]
        offset += size
    return slices if offset == len(data) and slices else None


def run(frames: int, seed: int, eds: str | Path | None = None) -> Report:
    """Fuzz one node with ``frames`` frames; the report of what it did."""
    report = Report(seed)
    crash_log = _CrashLog()
    root = logging.getLogger()
    level = root.level
    root.setLevel(logging.ERROR)  # the node logs every refusal: only errors are of interest
    root.addHandler(crash_log)
    bus = RecordingBus()
    clock = Clock()
    device = CanopenDevice(bus, NODE_ID, eds or default_eds_path(), clock=clock,
                           use_notifier=False)
    try:
        device.start()
        _drive(device, bus, clock, frames, seed, report)
        report.answers_afterwards = _answers(device, bus)
        stats = device.stats
        report.handler_errors = stats.handler_errors
        report.sdo_timeouts = stats.sdo_timeouts
    finally:
        device.stop()
        bus.shutdown()
        root.removeHandler(crash_log)
        root.setLevel(level)
    report.crashes = crash_log.crashes
    return report


def _drive(device: CanopenDevice, bus: RecordingBus, clock: Clock, frames: int, seed: int,
           report: Report) -> None:
    rng = random.Random(seed)
    source = FrameSource(rng, device)
    oracle = Oracle(device, report)
    receive = device.listener.on_message_received
    data = device._store._data
    started = time.perf_counter()
    for n in range(frames):
        if n % 20 == 0:  # the device's timers, after a time step that is sometimes long
            clock.now += rng.choice([0.01, 0.01, 0.05, 0.2, 0.6, 1.5])
            before, mark = dict(data), len(bus.sent)
            device.process(clock.now)
            oracle.after_timers(before, bus.sent[mark:])
        msg = source.next()
        if msg is None:  # a stalled client: time passes beyond the SDO timeout
            clock.now += STALL
            before, mark = dict(data), len(bus.sent)
            device.process(clock.now)
            oracle.after_timers(before, bus.sent[mark:])
            continue
        before, mark, state = dict(data), len(bus.sent), device.nmt_state
        receive(msg)
        oracle.check(msg, before, state, bus.sent[mark:])
        if len(bus.sent) > 10_000:
            del bus.sent[:]
    report.seconds = time.perf_counter() - started
    report.frames = frames


def _answers(device: CanopenDevice, bus: RecordingBus) -> bool:
    """PRE-OPERATIONAL (the storm may have left it STOPPED), then an SDO upload of 0x1000."""
    device.listener.on_message_received(_msg(0x000, bytes([0x80, NODE_ID])))
    mark = len(bus.sent)
    device.listener.on_message_received(_msg(SDO_RX, bytes([0x40, 0x00, 0x10, 0, 0, 0, 0, 0])))
    answers = [bytes(m.data) for m in bus.sent[mark:] if m.arbitration_id == SDO_TX]
    return answers == [bytes([0x43, 0x00, 0x10, 0x00, 0xBB, 0x01, 0x00, 0x00])]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=1_000_000)
    parser.add_argument("--seed", type=int, default=443)
    args = parser.parse_args(argv)
    report = run(args.frames, args.seed)
    for line in report.lines():
        print(line)
    return 0 if report.ok else 1


if __name__ == "__main__":
    sys.exit(main())
