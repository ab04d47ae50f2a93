"""A raw WebSocket client for hub tests: it sends whatever bytes a test wants (hostile clients),
and reads the hub's messages without python-can in the way.

Used by tests/bus/test_hub_hardening.py, tests/bus/test_hub_fuzz.py and scripts/fuzz_hub.py.
"""

from __future__ import annotations

import contextlib
import json
import select
import socket
import struct
import time
from typing import Any

from can_remote.protocol import BINARY_MSG_STRUCT, IS_EXTENDED_ID, IS_REMOTE_FRAME

TEXT, BINARY, CLOSE, PING, PONG = 0x1, 0x2, 0x8, 0x9, 0xA
#: The mask of every frame sent (a fixed one keeps runs reproducible; the hub must not care).
MASK = b"\x37\xfa\x21\x3d"


class Closed(Exception):
    """The hub closed the connection; ``code`` is its close code (1006: no close frame)."""

    def __init__(self, code: int, reason: str = "") -> None:
        super().__init__(f"closed {code} {reason}")
        self.code = code
        self.reason = reason


def ws_frame(
    opcode: int,
    payload: bytes,
    *,
    fin: bool = True,
    masked: bool = True,
    length: int | None = None,
    rsv: int = 0,
) -> bytes:
    """One client frame; ``length`` overrides the length the header announces."""
    n = len(payload) if length is None else length
    head = bytearray([(0x80 if fin else 0) | (rsv & 0x7) << 4 | opcode])
    mask_bit = 0x80 if masked else 0
    if n <= 125:
        head.append(mask_bit | n)
    elif n <= 0xFFFF:
        head.append(mask_bit | 126)
        head += struct.pack(">H", n)
    else:
        head.append(mask_bit | 127)
        head += struct.pack(">Q", n)
    if not masked:
        return bytes(head) + payload
    body = bytes(b ^ MASK[i % 4] for i, b in enumerate(payload))
    return bytes(head) + MASK + body


def binary_frame_message(
    arbitration_id: int,
    data: bytes = b"",
    *,
    dlc: int | None = None,
    flags: int = 0,
    timestamp: float = 0.0,
) -> bytes:
    """python-can-remote's binary frame message (type 1), fields packed as given."""
    length = len(data) if dlc is None else dlc
    return bytes([1]) + BINARY_MSG_STRUCT.pack(timestamp, arbitration_id, length, flags) + data


def json_frame_message(arbitration_id: int, data: list[int], **fields: Any) -> str:
    """python-can-remote's JSON frame message (as its clients' ``send_msg``)."""
    payload: dict[str, Any] = {
        "timestamp": 0.0,
        "arbitration_id": arbitration_id,
        "is_extended_id": False,
        "is_remote_frame": False,
        "is_error_frame": False,
        "dlc": len(data),
        "data": data,
    }
    payload.update(fields)
    return json.dumps({"type": "message", "payload": payload})


class RawClient:
    """A WebSocket connection to a hub, hand-shake and (optionally) bus request done.

    :param protocol: ``can.binary+json.v1`` (frames come as binary messages) or
        ``can.json.v1`` (frames come as JSON).
    """

    def __init__(
        self,
        port: int,
        protocol: str = "can.binary+json.v1",
        *,
        bus_request: bool = True,
        rcvbuf: int | None = None,
        timeout: float = 5.0,
    ) -> None:
        self.protocol = protocol
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if rcvbuf is not None:  # before connect, so the window is small from the start
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.sock.settimeout(timeout)
        self.sock.connect(("127.0.0.1", port))
        # Back-to-back small frames (a message, then a ping) must not wait for delayed ACKs.
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._buf = bytearray()
        request = (
            "GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
            f"Sec-WebSocket-Protocol: {protocol}\r\n\r\n"
        )
        self.sock.sendall(request.encode())
        while b"\r\n\r\n" not in self._buf:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise Closed(1006, "no hand-shake answer")
            self._buf += chunk
        head, _, rest = bytes(self._buf).partition(b"\r\n\r\n")
        self._buf = bytearray(rest)
        status = head.split(b"\r\n", 1)[0]
        assert b" 101 " in status + b" ", f"hand-shake refused: {status!r}"
        if bus_request:
            self.send_text(json.dumps({"type": "bus_request", "payload": {"config": {}}}))
            answer = self.recv_message(timeout)
            assert answer is not None and answer[0] == TEXT, answer
            assert json.loads(answer[1])["type"] == "bus_response"

    # -- sending ---------------------------------------------------------------------------

    def send_raw(self, data: bytes) -> None:
        self.sock.sendall(data)

    def send_text(self, text: str) -> None:
        self.sock.sendall(ws_frame(TEXT, text.encode()))

    def send_binary(self, data: bytes) -> None:
        self.sock.sendall(ws_frame(BINARY, data))

    # -- receiving -------------------------------------------------------------------------

    def _fill(self, n: int, deadline: float) -> bool:
        while len(self._buf) < n:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self.sock], [], [], left)[0]:
                return False
            try:
                chunk = self.sock.recv(65536)
            except ConnectionResetError:
                chunk = b""
            if not chunk:
                raise Closed(1006, "connection ended without a close frame")
            self._buf += chunk
        return True

    def recv_message(self, timeout: float = 5.0) -> tuple[int, bytes] | None:
        """``(opcode, payload)`` of the next data frame, ``None`` on timeout.

        Pings are answered; a close frame raises :class:`Closed` with its code.
        """
        deadline = time.monotonic() + timeout
        while True:
            if not self._fill(2, deadline):
                return None
            opcode, length = self._buf[0] & 0x0F, self._buf[1] & 0x7F
            offset = 2
            if length == 126:
                if not self._fill(4, deadline):
                    return None
                (length,) = struct.unpack_from(">H", self._buf, 2)
                offset = 4
            elif length == 127:
                if not self._fill(10, deadline):
                    return None
                (length,) = struct.unpack_from(">Q", self._buf, 2)
                offset = 10
            if not self._fill(offset + length, deadline):
                return None
            payload = bytes(self._buf[offset : offset + length])
            del self._buf[: offset + length]
            if opcode == CLOSE:
                code = struct.unpack_from(">H", payload)[0] if len(payload) >= 2 else 1005
                raise Closed(code, payload[2:].decode("utf-8", "replace"))
            if opcode == PING:
                self.sock.sendall(ws_frame(PONG, payload))
                continue
            if opcode == PONG:
                continue
            return opcode, payload

    def sync(self, token: bytes, timeout: float = 5.0) -> list[tuple[int, bytes]]:
        """Ping with ``token`` and read until its pong: the hub has handled everything sent
        before. Returns the data messages read meanwhile (error replies, frames)."""
        self.sock.sendall(ws_frame(PING, token))
        deadline = time.monotonic() + timeout
        got = []
        while True:
            if not self._fill(2, deadline):
                raise AssertionError(f"no pong from the hub within {timeout} s")
            n = 2 + len(token)
            is_pong = self._buf[0] & 0x0F == PONG and self._buf[1] & 0x7F == len(token)
            if is_pong and self._fill(n, deadline) and self._buf[2:n] == token:
                del self._buf[:n]
                return got
            message = self.recv_message(max(0.0, deadline - time.monotonic()))
            if message is not None:
                got.append(message)

    def recv_frames(self, timeout: float = 0.3) -> list[tuple[int, bytes]]:
        """Every data message arriving until ``timeout`` s pass without one."""
        got = []
        while (message := self.recv_message(timeout)) is not None:
            got.append(message)
        return got

    def wait_closed(self, timeout: float = 5.0) -> int:
        """Read until the hub closes; its close code (fails if it does not within timeout)."""
        deadline = time.monotonic() + timeout
        try:
            while time.monotonic() < deadline:
                self.recv_message(max(0.0, deadline - time.monotonic()))
        except Closed as closed:
            return closed.code
        raise AssertionError(f"the hub did not close the connection within {timeout} s")

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.sendall(ws_frame(CLOSE, struct.pack(">H", 1000)))
        self.sock.close()


def decode_frame(message: tuple[int, bytes]) -> tuple[int, bool, bool, bytes]:
    """``(arbitration_id, extended, remote, data)`` of a frame message of either protocol."""
    opcode, payload = message
    if opcode == BINARY:
        _, arbitration_id, _dlc, flags = BINARY_MSG_STRUCT.unpack_from(payload, 1)
        data = payload[1 + BINARY_MSG_STRUCT.size :]
        return arbitration_id, bool(flags & IS_EXTENDED_ID), bool(flags & IS_REMOTE_FRAME), data
    event = json.loads(payload)
    assert event["type"] == "message", event
    p = event["payload"]
    return p["arbitration_id"], p["is_extended_id"], p["is_remote_frame"], bytes(p["data"])


def is_valid_frame(arbitration_id: int, extended: bool, remote: bool, data: bytes) -> bool:
    """Whether a relayed frame is valid classic CAN (what the fuzz checks of every relay)."""
    limit = 0x1FFFFFFF if extended else 0x7FF
    return 0 <= arbitration_id <= limit and len(data) <= 64 and not (remote and data)
