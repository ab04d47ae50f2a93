"""Raw CANopen access for ``svamaster sdo``, ``scan`` and ``nmt --all``, as cocomm and
canopen users know it: any object by index and sub-index, typed with the EDS's type names.

Values are encoded and decoded by canopen's own codecs (:class:`canopen.objectdictionary.
ODVariable` ``encode_raw`` / ``decode_raw``): with a type name given, by an ad-hoc variable
of that type; without, by the EDS's entry (an object the EDS does not have is shown as hex).
"""

from __future__ import annotations

import logging
import struct
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import can
import canopen
from canopen.objectdictionary import ObjectDictionaryError, ODVariable, datatypes

from sva.master.connection import Connection
from sva.master.errors import MasterError, SdoError
from sva.master.sdo import SdoAccess, key_text
from sva.profile import Cia301
from sva.profile.cob import NMT, SDO_RX_BASE, SDO_TX_BASE

logger = logging.getLogger(__name__)

__all__ = ["TYPE_NAMES", "Identity", "RawSdo", "ScanResult", "decode_value", "encode_text",
           "nmt_broadcast", "parse_type", "scan"]

#: The EDS's data type names (CiA 306), as ``sdo read/write`` takes them.
TYPE_NAMES: Mapping[str, int] = {
    "BOOLEAN": datatypes.BOOLEAN,
    "INTEGER8": datatypes.INTEGER8, "INTEGER16": datatypes.INTEGER16,
    "INTEGER32": datatypes.INTEGER32, "INTEGER64": datatypes.INTEGER64,
    "UNSIGNED8": datatypes.UNSIGNED8, "UNSIGNED16": datatypes.UNSIGNED16,
    "UNSIGNED32": datatypes.UNSIGNED32, "UNSIGNED64": datatypes.UNSIGNED64,
    "REAL32": datatypes.REAL32, "REAL64": datatypes.REAL64,
    "VISIBLE_STRING": datatypes.VISIBLE_STRING, "OCTET_STRING": datatypes.OCTET_STRING,
    "UNICODE_STRING": datatypes.UNICODE_STRING, "DOMAIN": datatypes.DOMAIN,
}
_NAME_OF_TYPE = {code: name for name, code in TYPE_NAMES.items()}
#: Types whose text form is hex bytes.
_HEX_TYPES = frozenset({datatypes.DOMAIN, datatypes.OCTET_STRING})
_SCAN_INDEX = Cia301.DEVICE_TYPE.index  # every CANopen device has 0x1000


def parse_type(text: str) -> int:
    """A type name (case-insensitive; ``U8``/``I16``/``R32`` shorthands too) -> its code."""
    name = text.strip().upper()
    short = {"U": "UNSIGNED", "I": "INTEGER", "R": "REAL"}
    if len(name) >= 2 and name[0] in short and name[1:].isdigit():
        name = short[name[0]] + name[1:]
    if name not in TYPE_NAMES:
        raise ValueError(f"unknown type {text!r} (one of {', '.join(TYPE_NAMES)})")
    return TYPE_NAMES[name]


def _typed(index: int, subindex: int, data_type: int) -> ODVariable:
    var = ODVariable(_NAME_OF_TYPE[data_type], index, subindex)
    var.data_type = data_type
    return var


def encode_text(var: ODVariable, text: str) -> bytes:
    """A value given as text (``0x..`` and decimal integers, floats, strings, hex bytes for
    DOMAIN/OCTET_STRING) -> the bytes of ``var``'s type; ``ValueError`` when it does not fit."""
    data_type = var.data_type
    value: Any
    if data_type in _HEX_TYPES:
        try:
            value = bytes.fromhex(text.replace(" ", "").removeprefix("0x"))
        except ValueError:
            raise ValueError(f"not hex bytes: {text!r}") from None
    elif data_type in (datatypes.VISIBLE_STRING, datatypes.UNICODE_STRING):
        value = text
    elif data_type in datatypes.FLOAT_TYPES:
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"not a number: {text!r}") from None
    else:
        try:
            value = int(text, 0)
        except ValueError:
            raise ValueError(f"not an integer: {text!r}") from None
    try:
        return bytes(var.encode_raw(value))
    except (struct.error, OverflowError, TypeError, ValueError) as exc:
        raise ValueError(f"{text!r} does not fit {_type_name(var)}: "
                         f"{exc}") from None


def decode_value(var: ODVariable, data: bytes) -> int | float | str | bytes:
    """Bytes -> the value of ``var``'s type; ``ValueError`` when they do not fit it (a
    number of another size, a string that is not UTF-8/ASCII)."""
    if var.data_type in _HEX_TYPES:
        return bytes(data)
    try:
        value = var.decode_raw(data)
    except (struct.error, ValueError, UnicodeDecodeError, ObjectDictionaryError):
        size = f" takes {len(var) // 8} bytes" if len(var) else " does not fit them"
        raise ValueError(f"{len(data)} byte(s) {data.hex(' ')}: {_type_name(var)}{size}") \
            from None
    return value if isinstance(value, int | float | str) else bytes(value)


@dataclass(frozen=True)
class SdoResult:
    """One object read or written by ``sdo``."""

    index: int
    subindex: int
    name: str | None
    type_name: str | None
    data: bytes
    value: int | float | str | bytes

    def value_text(self) -> str:
        value = self.value
        if isinstance(value, bytes):
            return value.hex(" ") if value else "(empty)"
        if isinstance(value, bool) or not isinstance(value, int):
            return str(value)
        width = max(2, 2 * len(self.data))
        return f"{value} (0x{value & (1 << 8 * max(len(self.data), 1)) - 1:0{width}X})"

    def to_dict(self) -> dict[str, object]:
        value = self.value.hex() if isinstance(self.value, bytes) else self.value
        return {"index": self.index, "subindex": self.subindex, "name": self.name,
                "type": self.type_name, "value": value, "data": self.data.hex()}


class RawSdo:
    """SDO upload/download of any object of the connection's node."""

    def __init__(self, connection: Connection) -> None:
        self._connection = connection
        self._sdo = SdoAccess(connection)

    def _variable(self, index: int, subindex: int, data_type: int | None) -> ODVariable | None:
        if data_type is not None:
            return _typed(index, subindex, data_type)
        od = self._connection.node.object_dictionary
        try:
            obj = od[index]
            var = obj if isinstance(obj, ODVariable) else obj[subindex]
        except KeyError:
            return None
        return var if isinstance(var, ODVariable) else None

    def read(self, index: int, subindex: int, data_type: int | None = None) -> SdoResult:
        var = self._variable(index, subindex, data_type)
        with self._sdo.mapped_errors("upload", index, subindex):
            data = bytes(self._connection.node.sdo.upload(index, subindex))
        if var is None:
            return SdoResult(index, subindex, None, None, data, data)
        try:
            value = decode_value(var, data)
        except ValueError as exc:
            raise MasterError(f"{key_text((index, subindex))} read, but {exc}") from None
        return SdoResult(index, subindex, _name(var, data_type), _type_name(var), data, value)

    def write(self, index: int, subindex: int, text: str,
              data_type: int | None = None) -> SdoResult:
        var = self._variable(index, subindex, data_type)
        if var is None:
            raise SdoError(f"{key_text((index, subindex))} is not in the EDS: give its type",
                           None, index, subindex)
        data = encode_text(var, text)
        with self._sdo.mapped_errors("download", index, subindex):
            self._connection.node.sdo.download(index, subindex, data)
        return SdoResult(index, subindex, _name(var, data_type), _type_name(var), data,
                         decode_value(var, data))


def _name(var: ODVariable, data_type: int | None) -> str | None:
    return None if data_type is not None else var.qualname


def _type_name(var: ODVariable) -> str | None:
    return None if var.data_type is None else _NAME_OF_TYPE.get(var.data_type)


# -- scan ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Identity:
    """The identity object 0x1018 (``None`` where the node did not answer the sub-index)."""

    vendor_id: int | None
    product_code: int | None
    revision: int | None
    serial_number: int | None


@dataclass(frozen=True)
class ScanResult:
    node_id: int
    device_type: int | None
    identity: Identity

    def to_dict(self) -> dict[str, object]:
        return {"node_id": self.node_id, "device_type": self.device_type,
                "vendor_id": self.identity.vendor_id,
                "product_code": self.identity.product_code,
                "revision": self.identity.revision,
                "serial_number": self.identity.serial_number}


class _Answers(can.Listener):
    """Collects the node-IDs whose SDO server answered (any 0x580+n frame)."""

    def __init__(self) -> None:
        self.found: dict[int, int | None] = {}
        self.lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        node_id = msg.arbitration_id - SDO_TX_BASE
        if msg.is_extended_id or not 1 <= node_id <= 127:
            return
        device_type = None
        if len(msg.data) == 8 and msg.data[0] & 0xE0 == 0x40:  # expedited upload response
            device_type = int.from_bytes(msg.data[4:8], "little")
        with self.lock:
            self.found.setdefault(node_id, device_type)


def scan(bus: can.BusABC, timeout: float, *, sdo_timeout: float = 0.5,
         node_ids: range = range(1, 128)) -> list[ScanResult]:
    """Ask every node-ID for 0x1000 (one SDO upload request each, sent at once), collect
    the answers for ``timeout`` s, then read 0x1018 sub 1-4 of each node that answered."""
    answers = _Answers()
    notifier = can.Notifier(bus, [answers], timeout=0.05)
    try:
        request = bytes([0x40, _SCAN_INDEX & 0xFF, _SCAN_INDEX >> 8, 0, 0, 0, 0, 0])
        for node_id in node_ids:
            bus.send(can.Message(arbitration_id=SDO_RX_BASE + node_id, data=request,
                                 is_extended_id=False))
        threading.Event().wait(timeout)  # the answer window itself, not a synchronisation
    finally:
        notifier.stop()
    with answers.lock:
        found = dict(sorted(answers.found.items()))
    network = canopen.Network(bus)
    network.NOTIFIER_CYCLE = 0.05
    results = []
    nodes = {}
    for node_id in found:  # an empty dictionary: raw uploads of 0x1018, any device
        node = canopen.RemoteNode(node_id, canopen.ObjectDictionary())
        node.sdo.RESPONSE_TIMEOUT = sdo_timeout
        nodes[node_id] = network.add_node(node)
    network.connect()  # with a bus given, canopen only starts its notifier on it
    try:
        for node_id, device_type in found.items():
            results.append(ScanResult(node_id, device_type, _identity(nodes[node_id])))
    finally:
        if network.notifier is not None:
            network.notifier.stop(1.0)
        network.bus = None  # the caller's bus: not shut down here
    return results


def _identity(node: canopen.RemoteNode) -> Identity:
    values: list[int | None] = []
    for obj in (Cia301.VENDOR_ID, Cia301.PRODUCT_CODE, Cia301.REVISION,
                Cia301.SERIAL_NUMBER):
        try:
            data = node.sdo.upload(obj.index, obj.subindex)
            values.append(int.from_bytes(data[:4], "little"))
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError) as exc:
            logger.info("node 0x%02X: no identity %s: %s", node.id,
                        key_text((obj.index, obj.subindex)), exc)
            values.append(None)
    return Identity(*values)


# -- NMT broadcast -----------------------------------------------------------------------------
def nmt_broadcast(bus: can.BusABC, code: int) -> None:
    """Send an NMT command to every node (node-ID 0, CiA 301)."""
    if not 0 <= code <= 0xFF:
        raise MasterError(f"not an NMT command specifier: {code}")
    bus.send(can.Message(arbitration_id=NMT, data=bytes([code, 0]), is_extended_id=False))
    logger.info("NMT 0x%02X to all nodes", code)

