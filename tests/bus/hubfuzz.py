"""A seeded fuzzer of the hub's client protocol (binary and text/JSON forms).

One fuzzing client sends random messages and mutations of valid ones; observers (one per
protocol) record everything the hub relays; a well-behaved client sends numbered marker frames
between the fuzz. :func:`run_fuzz` returns figures and the problems found:

* an exception in any thread (``threading.excepthook``): no hub thread may die;
* a relayed frame that is not valid CAN (identifier range, DLC/data agreement);
* a marker frame missing, duplicated or out of order at an observer;
* an observer cut off, or the hub not serving a new client afterwards.

Used by tests/bus/test_hub_fuzz.py (short) and scripts/fuzz_hub.py (long runs).
"""

from __future__ import annotations

import json
import random
import struct
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import can

from sva.bus import Hub, open_bus

from .rawws import (
    BINARY,
    CLOSE,
    PING,
    TEXT,
    Closed,
    RawClient,
    binary_frame_message,
    ws_frame,
)

MARKER_ID = 0x7E0
MARKER_SIGNATURE = b"MRK!"
FD_LENGTHS = frozenset((*range(9), 12, 16, 20, 24, 32, 48, 64))
#: Values a mutated field takes: edges of every field's range, wrong types, huge numbers.
HOSTILE_VALUES: list[Any] = [
    None, True, False, -1, 0, 1, 7, 8, 9, 12, 15, 64, 65, 255, 256, 300, 4096, 0x7FF, 0x800,
    0x1FFFFFFF, 0x20000000, 2**31, 2**32, 2**63, 2**64, -(2**63), 10**30, 1.5, -0.0, 1e308,
    float("nan"), float("inf"), "", "x", "0x100", [], [1], [256], [-1], [1.5], ["a"],
    list(range(9)), [0] * 65, [0] * 4096, {}, {"a": 1}, [[1]],
]
FIELDS = [
    "timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame",
    "dlc", "data", "is_fd", "bitrate_switch", "error_state_indicator",
]


@dataclass
class FuzzReport:
    seed: int
    messages: int
    kinds: Counter[str] = field(default_factory=Counter)
    reconnects: int = 0
    error_replies: int = 0
    relayed: int = 0
    markers_sent: int = 0
    problems: list[str] = field(default_factory=list)
    hub_stats: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0

    def summary(self) -> str:
        kinds = ", ".join(f"{k} {n}" for k, n in sorted(self.kinds.items()))
        stats = ", ".join(f"{k} {v}" for k, v in self.hub_stats.items())
        return (
            f"seed {self.seed}: {self.messages} messages in {self.seconds:.1f} s ({kinds}); "
            f"fuzz client cut {self.reconnects} times, {self.error_replies} error replies; "
            f"{self.relayed} frames relayed "
            f"to observers, {self.markers_sent} markers; hub: {stats}; "
            f"problems: {len(self.problems)}"
        )


def valid_frame(rng: random.Random) -> dict[str, Any]:
    extended = rng.random() < 0.3
    remote = rng.random() < 0.1
    fd = not remote and rng.random() < 0.1
    n = rng.choice(sorted(FD_LENGTHS)) if fd else rng.randint(0, 8)
    payload: dict[str, Any] = {
        "timestamp": rng.random() * 1e9,
        "arbitration_id": rng.randint(0, 0x1FFFFFFF if extended else 0x7FF),
        "is_extended_id": extended,
        "is_remote_frame": remote,
        "is_error_frame": False,
        "dlc": n,
        "data": [] if remote else [rng.randint(0, 255) for _ in range(n)],
    }
    if payload["arbitration_id"] == MARKER_ID and not extended:
        payload["arbitration_id"] = 0x100  # the marker identifier is the good client's
    if fd:
        payload.update(is_fd=True, bitrate_switch=rng.random() < 0.5, error_state_indicator=False)
    return payload


def _binary(payload: dict[str, Any]) -> bytes:
    flags = (
        (1 if payload["is_extended_id"] else 0)
        | (2 if payload["is_remote_frame"] else 0)
        | (8 if payload.get("is_fd") else 0)
        | (0x10 if payload.get("bitrate_switch") else 0)
    )
    return binary_frame_message(
        payload["arbitration_id"], bytes(payload["data"]), dlc=payload["dlc"], flags=flags
    )


def _mutate_fields(rng: random.Random, payload: dict[str, Any]) -> dict[str, Any]:
    out = dict(payload)
    for _ in range(rng.randint(1, 3)):
        roll = rng.random()
        if roll < 0.1:
            out.pop(rng.choice(FIELDS), None)
        elif roll < 0.2:
            out[rng.choice(["channel", "check", "is_rx", "x"])] = rng.choice(HOSTILE_VALUES)
        else:
            out[rng.choice(FIELDS)] = rng.choice(HOSTILE_VALUES)
    return out


def _mutate_bytes(rng: random.Random, data: bytes) -> bytes:
    buf = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        roll = rng.random()
        if roll < 0.5 and buf:
            buf[rng.randrange(len(buf))] = rng.randrange(256)
        elif roll < 0.7:
            del buf[rng.randrange(len(buf) + 1) :]
        else:
            buf += bytes(rng.randrange(256) for _ in range(rng.randint(1, 80)))
    return bytes(buf)


def _random_text(rng: random.Random) -> str:
    tokens = ['{', '}', '[', ']', ':', ',', '"type"', '"message"', '"payload"', '"data"',
              '"arbitration_id"', "1", "-1", "1e400", "null", "true", '"x"', "NaN", "\\u0000"]
    return "".join(rng.choice(tokens) for _ in range(rng.randint(0, 30)))


def fuzz_message(rng: random.Random) -> tuple[str, int, bytes]:
    """``(kind, opcode, payload)`` of one message for the hub, or a broken frame (opcode -1:
    the payload is raw bytes for the socket)."""
    roll = rng.random()
    frame = valid_frame(rng)
    if roll < 0.15:
        return "valid-json", TEXT, json.dumps({"type": "message", "payload": frame}).encode()
    if roll < 0.25:
        return "valid-binary", BINARY, _binary(frame)
    if roll < 0.50:
        event = {"type": "message", "payload": _mutate_fields(rng, frame)}
        return "mutated-json", TEXT, json.dumps(event).encode()
    if roll < 0.68:
        return "mutated-binary", BINARY, _mutate_bytes(rng, _binary(frame))
    if roll < 0.76:
        data = bytes(rng.randrange(256) for _ in range(rng.randint(0, 40)))
        return "random-binary", BINARY, data
    if roll < 0.84:
        return "random-text", TEXT, _random_text(rng).encode()
    if roll < 0.93:
        return "event", TEXT, json.dumps(_event(rng, frame)).encode()
    if roll < 0.97:
        text = json.dumps({"type": "message", "payload": frame}).encode()
        return "mutated-json-bytes", TEXT, _mutate_bytes(rng, text)
    return "broken-framing", -1, _broken_framing(rng)


def _event(rng: random.Random, frame: dict[str, Any]) -> dict[str, Any]:
    kind = rng.choice(["periodic_start", "periodic_stop", "bus_request", "error", "nonsense",
                       "set_filters"])
    if kind == "set_filters":  # the hub's extension (sva.bus.wire.parse_filters)
        good = {"can_id": frame["arbitration_id"], "can_mask": rng.choice([0, 0x7FF, 1 << 29])}
        filters = rng.choice([None, [], [good], [_mutate_fields(rng, good)],
                              [good] * rng.choice([1, 64, 65, 1000]), *HOSTILE_VALUES])
        return {"type": kind, "payload": rng.choice([{"can_filters": filters}, filters])}
    if kind == "periodic_start":
        msg = _mutate_fields(rng, frame) if rng.random() < 0.5 else frame
        period = rng.choice([0, 0.001, 0.01, 0.05, 0.5, -1, "x", None, 1e9, float("nan")])
        duration = rng.choice([None, 0.05, 0.2, -1, "x", 1e12])
        payload: Any = {"msg": msg, "period": period, "duration": duration}
        if rng.random() < 0.2:
            payload = rng.choice(HOSTILE_VALUES)
        return {"type": kind, "payload": payload}
    if kind == "periodic_stop":
        return {"type": kind, "payload": rng.choice([frame["arbitration_id"], *HOSTILE_VALUES])}
    return {"type": kind, "payload": rng.choice(HOSTILE_VALUES)}


def _broken_framing(rng: random.Random) -> bytes:
    choice = rng.randrange(6)
    if choice == 0:
        return ws_frame(BINARY, b"\x01", masked=False)
    if choice == 1:
        return ws_frame(BINARY, b"", length=rng.choice([2**20, 2**31, 2**63]))
    if choice == 2:
        return ws_frame(TEXT, b"\xc3\x28")
    if choice == 3:
        return ws_frame(PING, bytes(126))
    if choice == 4:
        return ws_frame(rng.choice([0x3, 0x7, 0xB, 0xF]), b"x")
    return ws_frame(CLOSE, struct.pack(">H", rng.randrange(65536)))


class Observer:
    """A raw client recording every frame the hub relays to it, in a thread."""

    def __init__(self, port: int, protocol: str) -> None:
        self.client = RawClient(port, protocol)
        self.frames: list[tuple[int, bool, bool, int, bytes]] = []
        self.closed: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                message = self.client.recv_message(0.05)
                if message is not None:
                    self.frames.append(decode_full(message))
        except Closed as exc:
            self.closed = f"closed {exc.code} {exc.reason}"
        except Exception as exc:  # recorded: a decoding failure means a bad relay
            self.closed = f"{type(exc).__name__}: {exc}"

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.client.close()


def decode_full(message: tuple[int, bytes]) -> tuple[int, bool, bool, int, bytes]:
    """``(id, extended, remote, dlc, data)`` of a relayed frame of either protocol."""
    opcode, payload = message
    if opcode == BINARY:
        from can_remote.protocol import BINARY_MSG_STRUCT

        _, arbitration_id, dlc, flags = BINARY_MSG_STRUCT.unpack_from(payload, 1)
        data = payload[1 + BINARY_MSG_STRUCT.size :]
        return arbitration_id, bool(flags & 1), bool(flags & 2), dlc, data
    event = json.loads(payload)
    if event["type"] != "message":
        raise AssertionError(f"observer got a {event['type']!r} event: {event}")
    p = event["payload"]
    return p["arbitration_id"], p["is_extended_id"], p["is_remote_frame"], p["dlc"], bytes(
        p["data"]
    )


def frame_problem(f: tuple[int, bool, bool, int, bytes]) -> str | None:
    """Why a relayed frame is not valid CAN, or ``None`` (independent of the hub's checks)."""
    arbitration_id, extended, remote, dlc, data = f
    if not 0 <= arbitration_id <= (0x1FFFFFFF if extended else 0x7FF):
        return f"identifier {arbitration_id:#x} (extended={extended})"
    if remote:
        return None if not data and 0 <= dlc <= 8 else f"remote frame dlc {dlc} data {data!r}"
    if dlc != len(data) or len(data) not in FD_LENGTHS:
        return f"dlc {dlc} with {len(data)} data bytes"
    return None


def _send_fuzz(client: RawClient, opcode: int, payload: bytes, token: bytes) -> int:
    """Send one fuzz message and wait until the hub handled it (a ping's pong comes after
    it); the number of error replies it got."""
    if opcode < 0:
        client.send_raw(payload)
    elif opcode == TEXT:
        client.send_raw(ws_frame(TEXT, payload))
    else:
        client.send_binary(payload)
    replies = client.sync(token)
    return sum(1 for op, data in replies if op == TEXT and b'"error"' in data)


def run_fuzz(hub: Hub, seed: int, messages: int, *, marker_every: int = 200) -> FuzzReport:
    """Fuzz a running hub; see the module documentation for what is checked."""
    rng = random.Random(seed)
    report = FuzzReport(seed, messages)
    thread_errors: list[str] = []
    old_hook = threading.excepthook

    def hook(args: threading.ExceptHookArgs) -> None:
        thread_errors.append(f"{args.thread.name if args.thread else '?'}: {args.exc_value!r}")
        old_hook(args)

    threading.excepthook = hook
    started = time.monotonic()
    observers = [Observer(hub.port, p) for p in ("can.binary+json.v1", "can.json.v1")]
    good = open_bus(hub.url)
    fuzzer: RawClient | None = None
    try:
        for i in range(messages):
            if fuzzer is None:
                fuzzer = RawClient(hub.port, rng.choice(["can.binary+json.v1", "can.json.v1"]))
            kind, opcode, payload = fuzz_message(rng)
            report.kinds[kind] += 1
            try:
                report.error_replies += _send_fuzz(fuzzer, opcode, payload, b"%d" % i)
            except (Closed, OSError):
                fuzzer.sock.close()
                fuzzer = None
                report.reconnects += 1
            if i % marker_every == 0:
                good.send(_marker(report.markers_sent))
                report.markers_sent += 1
        if fuzzer is not None:
            fuzzer.close()
            fuzzer = None
        # The fuzz client's periodic tasks end with it; then the last markers.
        for _ in range(3):
            good.send(_marker(report.markers_sent))
            report.markers_sent += 1
        _check_markers(observers, report)
        _check_hub_alive(hub, report)
    finally:
        if fuzzer is not None:
            fuzzer.sock.close()
        good.shutdown()
        for observer in observers:
            observer.stop()
        threading.excepthook = old_hook
    for observer in observers:
        report.relayed += len(observer.frames)
        if observer.closed:
            report.problems.append(f"observer {observer.client.protocol} {observer.closed}")
        for f in observer.frames:
            problem = frame_problem(f)
            if problem:
                report.problems.append(f"relayed an invalid frame: {problem}")
    report.problems.extend(f"thread died: {e}" for e in thread_errors)
    stats = hub.stats
    report.hub_stats = {k: getattr(stats, k) for k in vars(stats)}
    report.seconds = time.monotonic() - started
    return report


def _marker(n: int) -> can.Message:
    # The signature keeps a fuzz frame that happens to get the marker's identifier (a mutated
    # byte) from counting as a marker.
    data = MARKER_SIGNATURE + n.to_bytes(4, "big")
    return can.Message(arbitration_id=MARKER_ID, data=data, is_extended_id=False)


def _marker_number(f: tuple[int, bool, bool, int, bytes]) -> int | None:
    if f[0] != MARKER_ID or f[1] or len(f[4]) != 8 or f[4][:4] != MARKER_SIGNATURE:
        return None
    return int.from_bytes(f[4][4:], "big")


def _check_markers(observers: list[Observer], report: FuzzReport) -> None:
    want = list(range(report.markers_sent))
    for observer in observers:
        deadline = time.monotonic() + 10
        while True:
            numbers = (_marker_number(f) for f in list(observer.frames))
            got = [n for n in numbers if n is not None]
            if got == want or time.monotonic() > deadline or observer.closed:
                break
            time.sleep(0.02)  # polling the observer thread's list, bounded by the deadline
        if got != want:
            report.problems.append(
                f"observer {observer.client.protocol}: markers {got[:5]}..{got[-5:]} "
                f"({len(got)}), want 0..{len(want) - 1}"
            )


def _check_hub_alive(hub: Hub, report: FuzzReport) -> None:
    if not hub.running or hub._thread is None or not hub._thread.is_alive():
        report.problems.append("the hub's server thread is gone")
        return
    with open_bus(hub.url) as a, open_bus(hub.url) as b:
        a.send(can.Message(arbitration_id=0x123, data=b"ok", is_extended_id=False))
        deadline = time.monotonic() + 5
        while (msg := b.recv(1)) is not None and msg.arbitration_id != 0x123:
            if time.monotonic() > deadline:
                break
        if msg is None or msg.arbitration_id != 0x123:
            report.problems.append("a new client pair cannot exchange frames after the fuzz")
