"""Raw CANopen access (sva.master.raw), the frame decoder of ``dump`` (sva.master.dump) and the
quick TPDO mapping check of the master (TpdoReceiver.matches_defaults), against the in-process
node of conftest where a device is needed."""

from __future__ import annotations

import struct
from collections.abc import Iterator

import can
import canopen
import pytest
from canopen.objectdictionary import ODVariable, datatypes

from sva.master import MasterError, SdoError, SvaMaster, TpdoConfig
from sva.master.connection import Connection
from sva.master.dump import FrameDecoder
from sva.master.raw import RawSdo, decode_value, encode_text, nmt_broadcast, parse_type, scan
from sva.node.app import ActuatorNode
from sva.node.od import default_eds_path
from sva.profile import Cia301, EmcyCode, NmtCommand, Sva, cob

from .conftest import NODE_ID, BusFactory, node_state

POSITION = Sva.POSITION.value.key
TORQUE = Sva.TORQUE.value.key


def _var(data_type: int) -> ODVariable:
    var = ODVariable("v", 0x2000, 0)
    var.data_type = data_type
    return var


# -- types and values ------------------------------------------------------------------------
@pytest.mark.parametrize(("text", "code"), [
    ("UNSIGNED8", datatypes.UNSIGNED8), ("unsigned32", datatypes.UNSIGNED32),
    ("u16", datatypes.UNSIGNED16), ("I8", datatypes.INTEGER8), ("r32", datatypes.REAL32),
    ("VISIBLE_STRING", datatypes.VISIBLE_STRING), ("DOMAIN", datatypes.DOMAIN)])
def test_type_names_as_in_the_eds(text: str, code: int) -> None:
    assert parse_type(text) == code


def test_unknown_type_names_the_known_ones() -> None:
    with pytest.raises(ValueError, match=r"UNSIGNED8.*DOMAIN"):
        parse_type("UINT8")


@pytest.mark.parametrize(("data_type", "text", "data"), [
    (datatypes.UNSIGNED8, "0x7F", b"\x7f"),
    (datatypes.UNSIGNED16, "1000", b"\xe8\x03"),
    (datatypes.INTEGER16, "-2", b"\xfe\xff"),
    (datatypes.UNSIGNED32, "0x12345678", b"\x78\x56\x34\x12"),
    (datatypes.REAL32, "1.5", struct.pack("<f", 1.5)),
    (datatypes.VISIBLE_STRING, "SVA", b"SVA"),
    (datatypes.DOMAIN, "de ad be ef", b"\xde\xad\xbe\xef"),
])
def test_encode_and_decode_round_trip(data_type: int, text: str, data: bytes) -> None:
    var = _var(data_type)
    assert encode_text(var, text) == data
    value = decode_value(var, data)
    if data_type == datatypes.DOMAIN:
        assert value == data
    elif data_type == datatypes.VISIBLE_STRING:
        assert value == text
    else:
        assert value == (float(text) if data_type == datatypes.REAL32 else int(text, 0))


@pytest.mark.parametrize(("data_type", "text"), [
    (datatypes.UNSIGNED8, "256"), (datatypes.UNSIGNED8, "-1"), (datatypes.UNSIGNED16, "ten"),
    (datatypes.REAL32, "fast"), (datatypes.DOMAIN, "xyz")])
def test_values_that_do_not_fit_are_refused(data_type: int, text: str) -> None:
    with pytest.raises(ValueError):
        encode_text(_var(data_type), text)


# -- the frame decoder -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def decoder() -> FrameDecoder:
    return FrameDecoder(canopen.import_od(str(default_eds_path()), NODE_ID), NODE_ID)


def _frame(can_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False, timestamp=1.5)


def test_nmt_broadcast_and_addressed(decoder: FrameDecoder) -> None:
    assert decoder.decode(_frame(cob.NMT, bytes([NmtCommand.START, 0]))).text == \
        "NMT start all nodes"
    frame = decoder.decode(_frame(cob.NMT, bytes([NmtCommand.RESET_NODE, NODE_ID])))
    assert frame.text == f"NMT reset node 0x{NODE_ID:02X}" and frame.node_id == NODE_ID


def test_sync_heartbeat_and_boot_up(decoder: FrameDecoder) -> None:
    assert decoder.decode(_frame(cob.SYNC, b"")).service == "SYNC"
    assert decoder.decode(_frame(cob.heartbeat(NODE_ID), b"\x05")).text == \
        "heartbeat node 0x20 OPERATIONAL"
    boot = decoder.decode(_frame(cob.heartbeat(NODE_ID), b"\x00"))
    assert boot.service == "boot-up" and boot.text == "boot-up node 0x20"


def test_emcy_names_the_code(decoder: FrameDecoder) -> None:
    code = int(EmcyCode.POSITION_SENSOR)
    frame = decoder.decode(_frame(cob.emcy(NODE_ID), code.to_bytes(2, "little") + bytes(6)))
    assert frame.service == "EMCY" and f"code 0x{code:04X}" in frame.text
    assert "position sensor" in frame.text and frame.values["code"] == code


def test_tpdo1_decoded_with_the_eds_names_and_default_mapping(decoder: FrameDecoder) -> None:
    data = struct.pack("<ff", 12.5, -40.0)
    frame = decoder.decode(_frame(cob.TPDO_BASE[0] + NODE_ID, data))
    assert frame.text.startswith("TPDO1 node 0x20: ")
    assert frame.values == {"Reported position value": 12.5, "Reported torque value": -40.0}
    short = decoder.decode(_frame(cob.TPDO_BASE[0] + NODE_ID, data[:5]))
    assert "short" in short.text and short.values == {}


def test_sdo_request_response_and_abort(decoder: FrameDecoder) -> None:
    index, sub = Cia301.HEARTBEAT_PRODUCER.index, Cia301.HEARTBEAT_PRODUCER.subindex
    head = bytes([index & 0xFF, index >> 8, sub])
    request = decoder.decode(_frame(cob.sdo_rx(NODE_ID), bytes([0x40]) + head + bytes(4)))
    assert request.text == "SDO request node 0x20 initiate upload 0x1017:00 " \
        "Producer heartbeat time"
    response = decoder.decode(_frame(cob.sdo_tx(NODE_ID),
                                     bytes([0x4B]) + head + b"\xf4\x01\x00\x00"))
    assert response.text.endswith("upload response 0x1017:00 Producer heartbeat time = 500")
    assert response.values["value"] == 500
    abort = decoder.decode(_frame(cob.sdo_tx(NODE_ID),
                                  bytes([0x80]) + head + (0x06010002).to_bytes(4, "little")))
    assert "abort 0x06010002" in abort.text and abort.values["abort_code"] == 0x06010002


def test_other_nodes_pdos_are_bytes_and_lines_look_like_candump(decoder: FrameDecoder) -> None:
    frame = decoder.decode(_frame(cob.TPDO_BASE[0] + 0x21, b"\x01\x02"))
    assert frame.text == "TPDO1 node 0x21" and frame.values == {}
    assert frame.line() == "(1.500000) 1A1 [2] 01 02                    TPDO1 node 0x21"
    assert frame.to_dict()["data"] == "0102"


# -- against the node ------------------------------------------------------------------------
@pytest.fixture
def connection(buses: BusFactory, node: ActuatorNode) -> Iterator[Connection]:
    conn = Connection(buses(), NODE_ID, default_eds_path(), sdo_timeout=1.0,
                      notifier_cycle=0.05)
    conn.open()
    try:
        yield conn
    finally:
        conn.close()


def test_raw_sdo_read_and_write(connection: Connection, node: ActuatorNode) -> None:
    raw = RawSdo(connection)
    obj = Cia301.HEARTBEAT_PRODUCER
    by_eds = raw.write(obj.index, obj.subindex, "750")
    assert by_eds.type_name == "UNSIGNED16" and by_eds.name == "Producer heartbeat time"
    assert int(node.device.get_value(obj.index, obj.subindex)) == 750
    typed = raw.read(obj.index, obj.subindex, parse_type("DOMAIN"))
    assert typed.value == (750).to_bytes(2, "little") and typed.name is None
    name = raw.read(Cia301.DEVICE_NAME.index, 0)
    assert isinstance(name.value, str) and name.value.startswith("SVA")


def test_raw_sdo_errors_change_nothing(connection: Connection, node: ActuatorNode) -> None:
    raw = RawSdo(connection)
    obj = Cia301.HEARTBEAT_PRODUCER
    before = int(node.device.get_value(obj.index, obj.subindex))
    with pytest.raises(ValueError):
        raw.write(obj.index, obj.subindex, "70000")  # > UNSIGNED16
    with pytest.raises(SdoError) as info:
        raw.write(Cia301.DEVICE_TYPE.index, 0, "1")
    assert info.value.code == 0x06010002  # read-only
    with pytest.raises(SdoError, match="give its type"):
        raw.write(0x5FFF, 0, "1")
    assert int(node.device.get_value(obj.index, obj.subindex)) == before


def test_scan_finds_the_node_with_its_identity(buses: BusFactory, node: ActuatorNode) -> None:
    found = scan(buses(), 0.3, node_ids=range(0x1E, 0x23))
    assert [r.node_id for r in found] == [NODE_ID]
    identity = found[0].identity
    assert identity.product_code == int(node.device.get_value(*Cia301.PRODUCT_CODE.key))
    assert found[0].device_type == int(node.device.get_value(*Cia301.DEVICE_TYPE.key))


def test_nmt_broadcast_starts_the_node(buses: BusFactory, master: SvaMaster) -> None:
    nmt_broadcast(buses(), NmtCommand.START)
    master.wait_for_process_data()
    assert master.nmt_state == "OPERATIONAL"
    with pytest.raises(MasterError, match="NMT"):
        nmt_broadcast(buses(), 0x100)


# -- the quick mapping check -----------------------------------------------------------------
def test_quick_check_takes_the_eds_mapping_only_while_the_device_has_it(
        operational: SvaMaster, node: ActuatorNode) -> None:
    receiver = operational._receiver
    assert receiver.matches_defaults()
    default = operational.tpdo_mapping[1]
    # the same number and length of objects, swapped: the check must see it
    operational.configure_pdos({1: TpdoConfig((TORQUE, POSITION))})
    assert not receiver.matches_defaults()
    receiver.mark_stale()
    receiver.refresh()
    assert operational.tpdo_mapping[1] == (TORQUE, POSITION) != default


def test_tpdo2_shows_the_state_by_name(decoder: FrameDecoder) -> None:
    frame = decoder.decode(_frame(cob.TPDO_BASE[1] + NODE_ID, bytes([4, 0, 0, 0, 0, 0])))
    assert "Actuator state=4 (S4_CLOSED)" in frame.text
    assert "Last refusal reason=0 (NONE)" in frame.text and frame.values["Actuator state"] == 4


def test_status_reads_the_objects_of_a_tpdo_that_did_not_come(operational: SvaMaster,
                                                               node: ActuatorNode) -> None:
    # a process image that received nothing: as if no TPDO came within the window
    from sva.master.pdo import ProcessImage
    from sva.master.records import KEY_POSITION, KEY_STATE, KEY_TWIN_POSITION
    from sva.master.status import StatusReader

    reader = StatusReader(operational._sdo, operational._receiver, ProcessImage())
    waited = reader.status(NODE_ID, "OPERATIONAL", (), parameters=False, pdo_window=0.0)
    assert KEY_STATE in waited.read_by_sdo and KEY_TWIN_POSITION in waited.read_by_sdo
    assert waited.state == node_state(node) and waited.twin_via == "sdo"
    assert KEY_POSITION not in waited.read_by_sdo and waited.position is None  # never polled
    plain = reader.status(NODE_ID, "OPERATIONAL", (), parameters=False)
    assert plain.read_by_sdo == () and plain.state is None
