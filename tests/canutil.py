"""CAN helpers shared by the test packages (tests/ is on sys.path: pytest rootdir insertion)."""

from __future__ import annotations

import os
import random
import socket
import struct
import threading
from collections.abc import Callable, Sequence

import can


def vcan_available(name: str) -> bool:
    """True where the SocketCAN interface exists and a raw CAN socket can bind to it."""
    if not os.path.exists(f"/sys/class/net/{name}") or not hasattr(socket, "AF_CAN"):
        return False
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as sock:
            sock.bind((name,))
    except OSError:
        return False
    return True


def random_frame(rng: random.Random, node_id: int, indices: Sequence[int], *,
                 cobs: Sequence[int], sdo_commands: Sequence[int]) -> can.Message:
    """A seeded random frame on one of ``cobs``: mostly garbage, sometimes a plausible SDO
    request on a real object (``indices``) or a real NMT command, now and then a remote or a
    29-bit frame."""
    cob = rng.choice(list(cobs))
    if cob == 0x600 + node_id and rng.random() < 0.7:
        index = rng.choice(list(indices))
        command = rng.choice(list(sdo_commands))
        data = struct.pack("<BHB", command, index, rng.randrange(0, 0x30)) + rng.randbytes(4)
    elif cob == 0x000 and rng.random() < 0.3:
        data = bytes([rng.choice([0x01, 0x02, 0x80, 0x81, 0x82]), rng.choice([0, node_id])])
    else:
        data = rng.randbytes(rng.randrange(0, 9))
    remote = rng.random() < 0.02
    return can.Message(
        arbitration_id=cob,
        is_extended_id=rng.random() < 0.01,
        is_remote_frame=remote,
        dlc=rng.randrange(0, 9) if remote else len(data),
        data=None if remote else data,
    )


class FrameLog(can.Listener):
    """Every frame a master receives, with waits on a condition (never sleeps)."""

    def __init__(self, timeout: float = 3.0) -> None:
        self._frames: list[can.Message] = []
        self._cond = threading.Condition()
        self.timeout = timeout  # default for the waits

    def on_message_received(self, msg: can.Message) -> None:
        with self._cond:
            self._frames.append(msg)
            self._cond.notify_all()

    def mark(self) -> int:
        """Position in the log, to look only at frames received after it."""
        with self._cond:
            return len(self._frames)

    def frames(self, can_id: int | None = None, since: int = 0) -> list[can.Message]:
        with self._cond:
            return [m for m in self._frames[since:] if can_id is None or m.arbitration_id == can_id]

    def data(self, can_id: int, since: int = 0) -> list[bytes]:
        return [bytes(m.data) for m in self.frames(can_id, since)]

    def clear(self) -> None:
        with self._cond:
            self._frames.clear()

    def wait_for(self, predicate: Callable[[list[can.Message]], bool],
                 timeout: float | None = None) -> list[can.Message]:
        timeout = self.timeout if timeout is None else timeout
        with self._cond:
            if not self._cond.wait_for(lambda: predicate(self._frames), timeout):
                ids = [hex(m.arbitration_id) for m in self._frames]
                raise AssertionError(f"condition not met within {timeout} s; frames: {ids}")
            return list(self._frames)

    def wait_data(self, can_id: int, predicate: Callable[[bytes], bool],
                  timeout: float | None = None, since: int = 0) -> bytes:
        """The first frame on ``can_id`` (after ``since``) whose data matches ``predicate``."""
        return self.wait_frame(can_id, predicate, timeout, since)[1]

    def wait_frame(self, can_id: int, predicate: Callable[[bytes], bool],
                   timeout: float | None = None, since: int = 0) -> tuple[int, bytes]:
        """Like :meth:`wait_data`, with the frame's position in the log."""
        timeout = self.timeout if timeout is None else timeout

        def find() -> tuple[int, bytes] | None:
            for i in range(since, len(self._frames)):
                m = self._frames[i]
                if m.arbitration_id == can_id and predicate(bytes(m.data)):
                    return i, bytes(m.data)
            return None

        with self._cond:
            found = self._cond.wait_for(find, timeout)
            if found is None:
                seen = [bytes(m.data).hex() for m in self._frames[since:]
                        if m.arbitration_id == can_id][-10:]
                raise AssertionError(
                    f"no matching frame on 0x{can_id:03X} within {timeout:.1f} s; last: {seen}")
            return found

    def wait_count(self, can_id: int, count: int, timeout: float | None = None,
                   since: int = 0) -> list[bytes]:
        timeout = self.timeout if timeout is None else timeout
        with self._cond:
            ok = self._cond.wait_for(
                lambda: sum(m.arbitration_id == can_id for m in self._frames[since:]) >= count,
                timeout)
        if not ok:
            got = len(self.frames(can_id, since))
            raise AssertionError(f"{got} of {count} frames on 0x{can_id:03X} in {timeout:.1f} s")
        return self.data(can_id, since)



def wait_until(condition: Callable[[], bool], timeout: float, interval: float = 0.002) -> None:
    """Poll ``condition`` (waiting on an Event, not sleeping) until true, or fail after
    ``timeout`` s of waits (counted, so a loaded machine waits longer, never shorter)."""
    event = threading.Event()
    waited = 0.0
    while not condition():
        if waited >= timeout:
            raise AssertionError(f"condition not met within {timeout} s")
        event.wait(interval)
        waited += interval


class FakeClock:
    """A monotonic clock the test (or a test's driver thread) moves by hand."""

    def __init__(self, start: float = 1000.0) -> None:
        self.now = start
        self._lock = threading.Lock()

    def __call__(self) -> float:
        with self._lock:
            return self.now

    def advance(self, seconds: float) -> float:
        with self._lock:
            self.now += seconds
            return self.now
