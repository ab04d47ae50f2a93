"""What the CAN hub accepts from a client: its limits, WebSocket framing and frame validation.

The hub takes python-can-remote's protocol (``can.binary+json.v1`` / ``can.json.v1``) from
processes it does not control, so nothing a client sends is trusted:

* :class:`HubLimits`: the bounds the hub enforces (message size, queue, periodic tasks,
  clients), all options of ``svahub``;
* :class:`LimitedWebSocket`: python-can-remote's server-side WebSocket with the length of every
  frame checked *before* its buffer is allocated (python-can-remote 0.3.0 allocates whatever a
  header claims, up to 2**63 bytes), strict RFC 6455 framing (masked client frames, control
  frames of at most 125 bytes, fragmented messages reassembled within the size limit, valid
  UTF-8 text) and a fast unmasking;
* :func:`parse_binary_frame` / :func:`parse_json_frame`: a frame message turned into a
  :class:`can.Message` only if every field is valid CAN (python-can-remote builds a
  ``Message`` from any field values, and one frame whose identifier does not fit 32 bits then
  kills the sender thread of every binary-protocol receiver).
* :func:`parse_filters` / :func:`parse_filters_message`: a client's receive filters, in its
  bus request or in ``set_filters``, the hub's one extension of the protocol (docs/hub.md).

A message that breaks the framing ends that client's connection (:class:`ProtocolViolation`,
with the RFC 6455 close code); a well-framed message with bad content is refused on its own
(:class:`BadMessage`) and the connection goes on.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass
from typing import Any, TypeGuard

import can
from can_remote.protocol import (
    BINARY_MESSAGE_TYPE,
    BINARY_MSG_STRUCT,
    IS_BRS,
    IS_ERROR_FRAME,
    IS_ESI,
    IS_EXTENDED_ID,
    IS_FD,
    IS_REMOTE_FRAME,
)
from can_remote.websocket import BINARY, CLOSE, PING, PONG, STREAM, TEXT, WebSocket, WebsocketClosed

__all__ = [
    "FILTERS_MESSAGE",
    "MAX_FILTERS",
    "BadMessage",
    "HubLimits",
    "LimitedWebSocket",
    "ProtocolViolation",
    "parse_binary_frame",
    "parse_filters",
    "parse_json_frame",
]

#: CAN FD data lengths (ISO 11898-1: DLC 9..15 code 12..64 bytes).
FD_LENGTHS = frozenset((*range(9), 12, 16, 20, 24, 32, 48, 64))
_KNOWN_FLAGS = IS_EXTENDED_ID | IS_REMOTE_FRAME | IS_ERROR_FRAME | IS_FD | IS_BRS | IS_ESI
#: The fields python-can-remote's clients put in a JSON frame (``send_msg``).
_JSON_FIELDS = frozenset(
    {
        "timestamp",
        "arbitration_id",
        "is_extended_id",
        "is_remote_frame",
        "is_error_frame",
        "dlc",
        "data",
        "is_fd",
        "bitrate_switch",
        "error_state_indicator",
    }
)
_FLAG_FIELDS = (
    "is_extended_id",
    "is_remote_frame",
    "is_error_frame",
    "is_fd",
    "bitrate_switch",
    "error_state_indicator",
)
#: The hub's extension of python-can-remote's protocol: a client changes the filters of its
#: open session (``{"type": "set_filters", "payload": {"can_filters": [...] | null}}``); the
#: hub answers ``{"type": "filters_set", "payload": {"count": N}}``, or an ``error`` event and
#: keeps the filters it had. A stock python-can-remote server ignores the message (its reader
#: has no branch for an unknown type), so a client that sends it keeps filtering itself too.
FILTERS_MESSAGE = "set_filters"
FILTERS_ANSWER = "filters_set"
#: Filters one session may hold (``HubLimits.max_filters``' default; a client with more sends
#: none and filters itself). A CANopen node subscribes some 10 to 20 CAN-IDs.
MAX_FILTERS = 64
_FILTER_FIELDS = frozenset({"can_id", "can_mask", "extended"})
# RFC 6455 close codes used by the hub.
CLOSE_PROTOCOL_ERROR = 1002
CLOSE_INVALID_DATA = 1007
CLOSE_TOO_BIG = 1009


@dataclass(frozen=True)
class HubLimits:
    """Bounds the hub enforces per client (``svahub`` options of the same names, but one).

    :ivar max_message: bytes in one WebSocket message (after reassembly); a frame header
        announcing more ends the connection (close 1009) before anything is allocated. A CAN
        frame message is under 300 bytes; the bus request carries the client's filters.
    :ivar queue_size: frames queued for one client; a client whose queue is full (it reads
        slower than the bus runs, or not at all) is disconnected, the others go on.
    :ivar max_periodic: periodic tasks (``periodic_start``) one client may run on the hub.
    :ivar min_period: shortest period of such a task, in seconds.
    :ivar max_clients: connections served at once; more are refused (close 1013).
    :ivar max_filters: receive filters one client may hold (bus request or ``set_filters``);
        not an ``svahub`` option: :class:`~sva.bus.remote.HubClientBus` sends at most
        :data:`MAX_FILTERS` (and none, filtering itself, when it has more), so a hub that held
        fewer would refuse what a client counts on.
    :ivar send_buffer: kernel send buffer of each client socket, in bytes (``SO_SNDBUF``; Linux
        doubles it). Bounded so that a client that stops reading fills its queue, and is
        dropped, after this much rather than after the megabytes TCP autotuning allows.
    """

    max_message: int = 65536
    queue_size: int = 10000
    max_periodic: int = 16
    min_period: float = 0.01
    max_clients: int = 64
    send_buffer: int = 65536
    max_filters: int = MAX_FILTERS

    def __post_init__(self) -> None:
        for name in ("max_message", "queue_size", "max_periodic", "max_clients", "send_buffer",
                     "max_filters"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.max_message < 1024:
            raise ValueError(f"max_message must be at least 1024 bytes, got {self.max_message}")
        period = self.min_period
        if isinstance(period, bool) or not isinstance(period, (int, float)):
            raise ValueError(f"min_period must be a number of seconds, got {period!r}")
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"min_period must be a positive number of seconds, got {period!r}")


class ProtocolViolation(Exception):
    """The client broke the WebSocket framing: its connection ends with ``code``."""

    def __init__(self, code: int, reason: str) -> None:
        super().__init__(reason)
        self.code = code
        self.reason = reason


class BadMessage(ValueError):
    """A well-framed message whose content is not acceptable; only this message is refused."""


class LimitedWebSocket(WebSocket):
    """Server side of a WebSocket (a socket after the hand-shake) that bounds what it reads."""

    def __init__(self, sock: Any, protocol: str, max_message: int) -> None:
        super().__init__(None, protocol, sock=sock)
        self.max_message = max_message

    def read_frame(self) -> tuple[int, bytearray]:
        """One frame: ``(opcode | 0x80 if FIN, payload)``, its length checked first."""
        b1, b2 = self._read_exactly(2)
        if b1 & 0x70:
            raise ProtocolViolation(CLOSE_PROTOCOL_ERROR, "reserved bits set in a frame")
        opcode, fin = b1 & 0x0F, b1 & 0x80
        length = b2 & 0x7F
        if length == 126:
            (length,) = struct.unpack(">H", self._read_exactly(2))
        elif length == 127:
            (length,) = struct.unpack(">Q", self._read_exactly(8))
        if opcode & 0x08 and (length > 125 or not fin):
            raise ProtocolViolation(CLOSE_PROTOCOL_ERROR, "control frame over 125 bytes or split")
        if length > self.max_message:
            raise ProtocolViolation(
                CLOSE_TOO_BIG,
                f"message of {length} bytes over the hub's limit of {self.max_message} bytes",
            )
        if not b2 & 0x80:
            raise ProtocolViolation(CLOSE_PROTOCOL_ERROR, "client frames must be masked")
        mask = bytes(self._read_exactly(4))
        data = self._read_exactly(length) if length else bytearray()
        return opcode | fin, unmask(data, mask)

    def read(self) -> str | bytearray:
        """The next text (``str``) or binary (``bytearray``) message; answers pings.

        :raises ProtocolViolation: on a framing error (the caller closes with its code).
        :raises WebsocketClosed: when the client closed the connection (the close is answered).
        """
        parts: list[bytearray] = []
        kind = size = 0
        while True:
            header, data = self.read_frame()
            opcode, fin = header & 0x0F, bool(header & 0x80)
            if opcode in (TEXT, BINARY, STREAM):
                if (opcode == STREAM) != bool(parts):
                    raise ProtocolViolation(
                        CLOSE_PROTOCOL_ERROR, "continuation frame out of sequence"
                    )
                kind = kind or opcode
                size += len(data)
                if size > self.max_message:
                    raise ProtocolViolation(
                        CLOSE_TOO_BIG, f"message over the hub's limit of {self.max_message} bytes"
                    )
                parts.append(data)
                if fin:
                    return self._message(kind, parts)
            elif opcode == PING:
                self.send_frame(PONG, data)
            elif opcode == CLOSE:
                self._closed_by_client(data)
            elif opcode != PONG:
                raise ProtocolViolation(CLOSE_PROTOCOL_ERROR, f"unknown opcode {opcode:#x}")

    @staticmethod
    def _message(kind: int, parts: list[bytearray]) -> str | bytearray:
        data = parts[0] if len(parts) == 1 else bytearray().join(parts)
        if kind == BINARY:
            return data
        try:
            return data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ProtocolViolation(CLOSE_INVALID_DATA, "text message is not UTF-8") from exc

    def _closed_by_client(self, data: bytearray) -> None:
        status, reason = 1000, ""
        if len(data) >= 2:
            (status,) = struct.unpack_from(">H", data)
            reason = bytes(data[2:]).decode("utf-8", "replace")
        # Answer with a normal closure: echoing a client's status may send a reserved code.
        self.close(1000, "")
        raise WebsocketClosed(status, reason)


def unmask(data: bytearray, mask: bytes) -> bytearray:
    """XOR ``data`` with the repeated 4-byte ``mask`` (one big-integer XOR, not a byte loop)."""
    n = len(data)
    if not n:
        return data
    key = (mask * (n // 4 + 1))[:n]
    value = int.from_bytes(data, "big") ^ int.from_bytes(key, "big")
    return bytearray(value.to_bytes(n, "big"))


def check_frame(msg: can.Message) -> can.Message:
    """``msg`` if it is a valid CAN (FD) frame, else :class:`BadMessage` naming why."""
    limit = 0x1FFFFFFF if msg.is_extended_id else 0x7FF
    if not 0 <= msg.arbitration_id <= limit:
        kind = "extended" if msg.is_extended_id else "standard"
        raise BadMessage(f"{kind} identifier {msg.arbitration_id:#x} out of range 0..{limit:#x}")
    if msg.is_fd:
        if msg.is_remote_frame:
            raise BadMessage("CAN FD has no remote frames")
        if msg.dlc not in FD_LENGTHS:
            raise BadMessage(f"CAN FD frame length {msg.dlc} is not one of {sorted(FD_LENGTHS)}")
    else:
        if not 0 <= msg.dlc <= 8:
            raise BadMessage(f"DLC {msg.dlc} out of range 0..8")
        if msg.bitrate_switch or msg.error_state_indicator:
            raise BadMessage("bit rate switch / error state indicator need a CAN FD frame")
    if msg.is_remote_frame:
        if msg.is_error_frame:
            raise BadMessage("a frame cannot be both a remote and an error frame")
        if msg.data:
            raise BadMessage("remote frames carry no data")
    elif len(msg.data) != msg.dlc:
        raise BadMessage(f"DLC {msg.dlc} does not match {len(msg.data)} data bytes")
    return msg


def parse_binary_frame(data: bytearray) -> can.Message:
    """A binary protocol message (type 1: timestamp, id, DLC, flags, data) as a frame."""
    if not data or data[0] != BINARY_MESSAGE_TYPE:
        raise BadMessage(f"unknown binary message type {data[0] if data else None!r}")
    if len(data) < 1 + BINARY_MSG_STRUCT.size:
        raise BadMessage(f"binary frame message of {len(data)} bytes is too short")
    timestamp, arbitration_id, dlc, flags = BINARY_MSG_STRUCT.unpack_from(data, 1)
    if flags & ~_KNOWN_FLAGS:
        raise BadMessage(f"unknown flags {flags:#04x} in a binary frame message")
    payload = data[1 + BINARY_MSG_STRUCT.size :]
    _check_data(payload, bool(flags & IS_REMOTE_FRAME))
    msg = can.Message(
        timestamp=_finite(timestamp),
        arbitration_id=arbitration_id,
        dlc=dlc,
        is_extended_id=bool(flags & IS_EXTENDED_ID),
        is_remote_frame=bool(flags & IS_REMOTE_FRAME),
        is_error_frame=bool(flags & IS_ERROR_FRAME),
        is_fd=bool(flags & IS_FD),
        bitrate_switch=bool(flags & IS_BRS),
        error_state_indicator=bool(flags & IS_ESI),
        data=payload,
    )
    return check_frame(msg)


def parse_json_frame(payload: object) -> can.Message:
    """The ``payload`` of a JSON ``message`` event as a frame; every field is type-checked."""
    if not isinstance(payload, dict):
        raise BadMessage("frame payload is not an object")
    unknown = set(payload) - _JSON_FIELDS
    if unknown:
        raise BadMessage(f"unknown frame fields {sorted(map(str, unknown))}")
    arbitration_id = payload.get("arbitration_id")
    if not _is_int(arbitration_id):
        raise BadMessage(f"arbitration_id must be an integer, got {arbitration_id!r:.40}")
    flags = {}
    for name in _FLAG_FIELDS:
        value = payload.get(name, False)
        if not isinstance(value, bool):
            raise BadMessage(f"{name} must be true or false, got {value!r:.40}")
        flags[name] = value
    data = payload.get("data", [])
    if not isinstance(data, list) or len(data) > 64:
        raise BadMessage("data must be a list of at most 64 bytes")
    if not all(_is_int(b) and 0 <= b <= 255 for b in data):
        raise BadMessage("data must hold integers 0..255")
    _check_data(data, flags["is_remote_frame"])
    dlc = payload.get("dlc", 0 if flags["is_remote_frame"] else len(data))
    if not _is_int(dlc):
        raise BadMessage(f"dlc must be an integer, got {dlc!r:.40}")
    timestamp = payload.get("timestamp", 0.0)
    if isinstance(timestamp, bool) or not isinstance(timestamp, (int, float)):
        raise BadMessage(f"timestamp must be a number, got {timestamp!r:.40}")
    msg = can.Message(
        timestamp=_finite(timestamp),
        arbitration_id=arbitration_id,
        dlc=dlc,
        data=bytearray(data),
        **flags,
    )
    return check_frame(msg)


def parse_filters(value: object, limit: int = MAX_FILTERS) -> list[dict[str, Any]] | None:
    """A client's receive filters (python-can's ``can_filters``) checked field by field.

    ``None`` (or an empty list, as python-can reads it) means no filter: every frame. Each
    filter is an object with integer ``can_id`` and ``can_mask`` (0..0x1FFFFFFF) and an
    optional boolean ``extended``; no other field. At most ``limit`` filters.

    :raises BadMessage: naming the first thing wrong; nothing is applied.
    """
    if value is None:
        return None
    if not isinstance(value, list):
        raise BadMessage(f"can_filters must be a list or null, got {type(value).__name__}")
    if len(value) > limit:
        raise BadMessage(f"{len(value)} filters: at most {limit} per client")
    out: list[dict[str, Any]] = []
    for n, item in enumerate(value):
        if not isinstance(item, dict):
            raise BadMessage(f"filter {n} is not an object")
        unknown = set(item) - _FILTER_FIELDS
        if unknown:
            raise BadMessage(f"filter {n}: unknown fields {sorted(map(str, unknown))}")
        checked: dict[str, Any] = {}
        for key in ("can_id", "can_mask"):
            field = item.get(key)
            if not (_is_int(field) and 0 <= field <= 0x1FFFFFFF):
                raise BadMessage(f"filter {n}: {key} must be an integer 0..0x1FFFFFFF, "
                                 f"got {field!r:.40}")
            checked[key] = field
        if "extended" in item:
            if not isinstance(item["extended"], bool):
                raise BadMessage(f"filter {n}: extended must be true or false")
            checked["extended"] = item["extended"]
        out.append(checked)
    return out or None


def parse_filters_message(payload: object, limit: int = MAX_FILTERS) -> list[dict[str, Any]] | None:
    """The payload of a ``set_filters`` message: ``{"can_filters": [...] | null}``."""
    if not isinstance(payload, dict) or set(payload) != {"can_filters"}:
        raise BadMessage("set_filters payload must be an object with 'can_filters' only")
    return parse_filters(payload["can_filters"], limit)


def parse_json_event(text: str) -> dict[str, Any]:
    """A JSON event ``{"type": ..., "payload": ...}`` (any payload; the caller checks it)."""
    try:
        event = json.loads(text)
    except (ValueError, RecursionError) as exc:  # RecursionError: absurdly deep nesting
        raise BadMessage(f"not JSON: {str(exc)[:80]}") from None
    if not isinstance(event, dict) or not isinstance(event.get("type"), str):
        raise BadMessage("a JSON message must be an object with a string 'type'")
    return event


def _check_data(data: bytearray | list[int], remote: bool) -> None:
    # Before can.Message(), which silently drops the data of a remote frame.
    if len(data) > 64:
        raise BadMessage(f"{len(data)} data bytes is more than a CAN frame carries")
    if remote and data:
        raise BadMessage("remote frames carry no data")


def _finite(value: float) -> float:
    """The client's timestamp, or 0.0 where it is no finite float (the hub stamps frames)."""
    try:
        result = float(value)
    except OverflowError:  # an integer of hundreds of digits
        return 0.0
    return result if math.isfinite(result) else 0.0


def _is_int(value: object) -> TypeGuard[int]:
    return isinstance(value, int) and not isinstance(value, bool)
