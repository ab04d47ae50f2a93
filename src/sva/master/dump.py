"""Decoding CAN frames by COB-ID with the EDS's names, for ``svamaster dump`` (candump with
CANopen meaning): NMT, SYNC, EMCY, TIME, PDOs, SDO requests and responses, boot-up and
heartbeat, LSS.

PDOs of the EDS's node are decoded with the EDS's default mapping (what the device has unless
someone remapped it; ``svamaster status`` checks that, ``dump`` only listens); PDOs of other
node-IDs are shown as bytes. SDO frames name the object and, when expedited, decode the value
with the EDS's type.
"""

from __future__ import annotations

import contextlib
from collections.abc import Mapping
from dataclasses import dataclass, field

import can
from canopen.objectdictionary import ObjectDictionary, ODArray, ODRecord, ODVariable
from canopen.sdo.exceptions import SdoAbortedError

from sva.master.raw import decode_value
from sva.profile import Cia301, NmtCommand, NmtState, Refusal, State, Sva, emcy_description
from sva.profile.cob import (
    EMCY_BASE,
    HEARTBEAT_BASE,
    LSS_MASTER,
    LSS_SLAVE,
    NMT,
    RPDO_BASE,
    SDO_RX_BASE,
    SDO_TX_BASE,
    SYNC,
    TIME,
    TPDO_BASE,
)

__all__ = ["DecodedFrame", "FrameDecoder"]

_NMT_NAMES: dict[int, str] = {NmtCommand.START: "start", NmtCommand.STOP: "stop",
              NmtCommand.ENTER_PRE_OPERATIONAL: "preop", NmtCommand.RESET_NODE: "reset",
              NmtCommand.RESET_COMMUNICATION: "reset-comm"}
_STATE_NAMES: dict[int, str] = {NmtState.INITIALISING: "boot-up", NmtState.STOPPED: "STOPPED",
                NmtState.OPERATIONAL: "OPERATIONAL",
                NmtState.PRE_OPERATIONAL: "PRE-OPERATIONAL"}
#: SDO command specifiers (CiA 301): client -> server and server -> client.
_CCS = {0: "download segment", 1: "initiate download", 2: "initiate upload",
        3: "upload segment", 4: "abort", 5: "block upload", 6: "block download"}
_SCS = {0: "upload segment", 1: "download segment", 2: "upload response",
        3: "download response", 4: "abort", 5: "block download", 6: "block upload"}

Field = tuple[ODVariable, int]  # a mapped variable and its byte offset
#: Mapped objects whose value is shown by its enum name as well (``state=4 (S4_CLOSED)``).
_ENUMS: dict[tuple[int, int], type[State] | type[Refusal]] = {Sva.STATE.key: State,
                                                             Sva.REFUSAL.key: Refusal}


def _shown(var: ODVariable, value: object) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    enum = _ENUMS.get((var.index, var.subindex))
    if enum is not None and isinstance(value, int):
        try:
            return f"{value} ({enum(value).name})"
        except ValueError:
            pass  # a value the profile does not know: the number alone
    return value.hex(" ") if isinstance(value, bytes) else str(value)


@dataclass(frozen=True)
class DecodedFrame:
    """One frame with its CANopen meaning."""

    timestamp: float
    can_id: int
    data: bytes
    service: str
    node_id: int | None
    text: str
    values: dict[str, object] = field(default_factory=dict)

    def line(self) -> str:
        """A candump-like line: time, COB-ID, DLC, bytes, then the meaning."""
        raw = " ".join(f"{b:02X}" for b in self.data)
        return f"({self.timestamp:.6f}) {self.can_id:03X} [{len(self.data)}] {raw:<23}  " \
               f"{self.text}"

    def to_dict(self) -> dict[str, object]:
        return {"timestamp": self.timestamp, "can_id": self.can_id, "data": self.data.hex(),
                "service": self.service, "node_id": self.node_id, "text": self.text,
                "values": self.values}


def _json_value(value: object) -> object:
    return value.hex() if isinstance(value, bytes) else value


class FrameDecoder:
    """Decodes frames; ``od`` is the EDS of node ``node_id`` (names, types, PDO mapping)."""

    def __init__(self, od: ObjectDictionary, node_id: int) -> None:
        self._od = od
        self._node_id = node_id
        self._pdos: dict[int, tuple[str, tuple[Field, ...] | None]] = {}
        for kind, bases, mapping in (("TPDO", TPDO_BASE, Cia301.TPDO_MAPPING),
                                     ("RPDO", RPDO_BASE, Cia301.RPDO_MAPPING)):
            for n, base in enumerate(bases):
                self._pdos[base + node_id] = (f"{kind}{n + 1}", self._mapping(mapping + n))

    def _mapping(self, index: int) -> tuple[Field, ...] | None:
        """The default mapping of one PDO from the EDS; None when it has none or it is not
        byte-aligned (then the PDO is shown as bytes)."""
        try:
            record = self._od[index]
            if not isinstance(record, ODRecord | ODArray):
                return None
            count = int(record[0].default or 0)
            entries = [int(record[sub].default or 0) for sub in range(1, count + 1)]
        except (KeyError, TypeError, ValueError):
            return None
        fields: list[Field] = []
        offset = 0
        for entry in entries:
            bits = entry & 0xFF
            var = self._variable(entry >> 16, (entry >> 8) & 0xFF)
            if var is None or bits % 8 or offset % 8:
                return None
            fields.append((var, offset // 8))
            offset += bits
        return tuple(fields)

    def _variable(self, index: int, subindex: int) -> ODVariable | None:
        try:
            obj = self._od[index]
            var = obj if isinstance(obj, ODVariable) else obj[subindex]
        except KeyError:
            return None
        return var if isinstance(var, ODVariable) else None

    def _name(self, index: int, subindex: int) -> str:
        var = self._variable(index, subindex)
        where = f"0x{index:04X}:{subindex:02X}"
        return where if var is None else f"{where} {var.qualname}"

    # -- by service ----------------------------------------------------------------------
    def decode(self, msg: can.Message) -> DecodedFrame:
        can_id, data = msg.arbitration_id, bytes(msg.data)
        service, node_id, text, values = self._decode(can_id, data, msg)
        return DecodedFrame(msg.timestamp, can_id, data, service, node_id, text,
                            {k: _json_value(v) for k, v in values.items()})

    def _decode(self, can_id: int, data: bytes, msg: can.Message
                ) -> tuple[str, int | None, str, dict[str, object]]:
        if msg.is_extended_id or msg.is_error_frame:
            return "other", None, "error frame" if msg.is_error_frame else "29-bit frame", {}
        if msg.is_remote_frame:
            return "rtr", None, f"remote request of 0x{can_id:03X}", {}
        if can_id == NMT:
            return self._nmt(data)
        if can_id == SYNC:
            return "SYNC", None, "SYNC" + (f" counter {data[0]}" if data else ""), {}
        if EMCY_BASE < can_id <= EMCY_BASE + 127:
            return self._emcy(can_id - EMCY_BASE, data)
        if can_id == TIME:
            return "TIME", None, "TIME", {}
        if can_id in self._pdos:
            return self._pdo(can_id, data)
        if TPDO_BASE[0] < can_id < SDO_TX_BASE:
            kind = "TPDO" if (can_id - TPDO_BASE[0]) % 0x100 < 0x80 else "RPDO"
            number = (can_id - TPDO_BASE[0]) // 0x100 + 1
            return "PDO", can_id & 0x7F, f"{kind}{number} node 0x{can_id & 0x7F:02X}", {}
        if SDO_TX_BASE < can_id <= SDO_TX_BASE + 127:
            return self._sdo(can_id - SDO_TX_BASE, data, response=True)
        if SDO_RX_BASE < can_id <= SDO_RX_BASE + 127:
            return self._sdo(can_id - SDO_RX_BASE, data, response=False)
        if HEARTBEAT_BASE < can_id <= HEARTBEAT_BASE + 127:
            return self._heartbeat(can_id - HEARTBEAT_BASE, data)
        if can_id in (LSS_MASTER, LSS_SLAVE):
            who = "master" if can_id == LSS_MASTER else "slave"
            cs = f" cs 0x{data[0]:02X}" if data else ""
            return "LSS", None, f"LSS {who}{cs}", {}
        return "other", None, "", {}

    @staticmethod
    def _nmt(data: bytes) -> tuple[str, int | None, str, dict[str, object]]:
        if len(data) < 2:
            return "NMT", None, f"NMT (bad length {len(data)})", {}
        command = _NMT_NAMES.get(data[0], f"0x{data[0]:02X}")
        target = "all nodes" if data[1] == 0 else f"node 0x{data[1]:02X}"
        return "NMT", data[1] or None, f"NMT {command} {target}", {"command": command}

    @staticmethod
    def _emcy(node_id: int, data: bytes) -> tuple[str, int | None, str, dict[str, object]]:
        if len(data) < 3:
            return "EMCY", node_id, f"EMCY node 0x{node_id:02X} (bad length {len(data)})", {}
        code = int.from_bytes(data[0:2], "little")
        text = (f"EMCY node 0x{node_id:02X} code 0x{code:04X} ({emcy_description(code)}) "
                f"register 0x{data[2]:02X}")
        return "EMCY", node_id, text, {"code": code, "register": data[2]}

    @staticmethod
    def _heartbeat(node_id: int, data: bytes) -> tuple[str, int | None, str, dict[str, object]]:
        if len(data) != 1:
            return "heartbeat", node_id, f"heartbeat node 0x{node_id:02X} (bad length)", {}
        state = data[0] & 0x7F  # bit 7 is the node-guarding toggle bit
        name = _STATE_NAMES.get(state, f"0x{state:02X}")
        service = "boot-up" if state == NmtState.INITIALISING else "heartbeat"
        return service, node_id, f"{service} node 0x{node_id:02X}" + \
            ("" if service == "boot-up" else f" {name}"), {"state": name}

    def _pdo(self, can_id: int, data: bytes) -> tuple[str, int | None, str, dict[str, object]]:
        name, fields = self._pdos[can_id]
        head = f"{name} node 0x{self._node_id:02X}"
        if fields is None:
            return "PDO", self._node_id, head, {}
        values: dict[str, object] = {}
        parts = []
        for var, offset in fields:
            size = len(var) // 8
            if offset + size > len(data):
                return "PDO", self._node_id, f"{head} (short: {len(data)} bytes)", {}
            try:
                value = decode_value(var, data[offset:offset + size])
            except ValueError:
                value = data[offset:offset + size]
            values[var.name] = value
            parts.append(f"{var.name}={_shown(var, value)}")
        return "PDO", self._node_id, f"{head}: {', '.join(parts)}", values

    def _sdo(self, node_id: int, data: bytes, *, response: bool
             ) -> tuple[str, int | None, str, dict[str, object]]:
        direction = "SDO response" if response else "SDO request"
        head = f"{direction} node 0x{node_id:02X}"
        if len(data) != 8:
            return "SDO", node_id, f"{head} (bad length {len(data)})", {}
        spec = data[0] >> 5
        word = (_SCS if response else _CCS).get(spec, f"cs {spec}")
        if spec in (0, 3) if not response else spec in (0, 1):
            return "SDO", node_id, f"{head} {word}", {}
        index, subindex = int.from_bytes(data[1:3], "little"), data[3]
        text = f"{head} {word} {self._name(index, subindex)}"
        values: dict[str, object] = {"index": index, "subindex": subindex}
        if spec == 4:
            code = int.from_bytes(data[4:8], "little")
            reason = SdoAbortedError.CODES.get(code, "unknown")
            values["abort_code"] = code
            return "SDO", node_id, f"{text} abort 0x{code:08X} ({reason})", values
        expedited = data[0] & 0x02
        carries = (spec == 1 and not response) or (spec == 2 and response)
        if carries and expedited:
            size = 4 - ((data[0] >> 2) & 0x03) if data[0] & 0x01 else 4
            payload = data[4:4 + size]
            var = self._variable(index, subindex) if node_id == self._node_id else None
            value: object = payload
            if var is not None:
                with contextlib.suppress(ValueError):  # another size: shown as bytes
                    value = decode_value(var, payload)
            values["value"] = value
            shown = value.hex(" ") if isinstance(value, bytes) else (
                f"{value:.6g}" if isinstance(value, float) else str(value))
            text += f" = {shown}"
        return "SDO", node_id, text, values


def known_services() -> Mapping[str, str]:
    """What ``dump`` decodes, for the help text."""
    return {"NMT": "0x000", "SYNC": "0x080", "EMCY": "0x081-0x0FF", "TIME": "0x100",
            "PDO": "0x180-0x57F", "SDO": "0x581-0x67F", "heartbeat/boot-up": "0x701-0x77F",
            "LSS": "0x7E4/0x7E5"}
