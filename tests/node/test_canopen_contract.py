"""The canopen internals sva.node.sdo relies on, checked against the installed canopen.

sva.node.sdo subclasses canopen's SdoServer and LocalNode and reads and resets their private
transfer state. Nothing in canopen promises that state: this file states every assumption
once, so that a canopen upgrade that breaks one fails here, by name, instead of as a
confusing SDO test failure elsewhere. If one fails, adapt sva/node/sdo.py (the only module
that touches canopen internals) and this file together.
"""

from __future__ import annotations

import ast
import struct
from pathlib import Path
from typing import Any

import can
import canopen
import pytest
from canopen import LocalNode
from canopen.nmt import NmtSlave
from canopen.sdo import SdoAbortedError, SdoServer
from canopen.sdo import constants as sdo_constants

import sva.node.sdo as sdo_module
from sva.node.errors import SdoAbort

VERSION = canopen.__version__
#: canopen's private attributes sva.node.sdo reads or writes.
CANOPEN_PRIVATE = frozenset({"_node", "_buffer", "_toggle", "_index", "_subindex",
                             "_write_callbacks"})
#: Private attributes sva.node.sdo adds itself (they must not collide with canopen's).
OWN_PRIVATE = frozenset({"_device_node", "_downloading", "_server", "_is_served", "_clock",
                         "_timeout", "_announced", "_deadline", "_block", "_continues",
                         "_send_all", "_initiate_block"})
TX_COBID = 0x585
RX_COBID = 0x605


def contract(condition: object, assumption: str) -> None:
    assert condition, (
        f"canopen {VERSION}: sva.node.sdo assumes that {assumption}; it no longer holds: "
        "adapt src/sva/node/sdo.py"
    )


class FakeNetwork:
    def __init__(self) -> None:
        self.sent: list[tuple[int, bytes]] = []

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        self.sent.append((can_id, bytes(data)))


class FakeNode:
    """What SdoServer needs of its node: an object dictionary, get_data and set_data."""

    def __init__(self, upload: bytes = b"") -> None:
        self.object_dictionary = canopen.ObjectDictionary()
        self.upload = upload
        self.reads: list[tuple[int, int, bool]] = []
        self.writes: list[tuple[int, int, bytes, bool]] = []

    def get_data(self, index: int, subindex: int, check_readable: bool = False) -> bytes:
        self.reads.append((index, subindex, check_readable))
        return self.upload

    def set_data(self, index: int, subindex: int, data: bytes,
                 check_writable: bool = False) -> None:
        self.writes.append((index, subindex, bytes(data), check_writable))


def _server(node: FakeNode | None = None) -> tuple[SdoServer, FakeNetwork]:
    server = SdoServer(RX_COBID, TX_COBID, node or FakeNode())  # type: ignore[arg-type]
    network = FakeNetwork()
    server.network = network  # type: ignore[assignment]
    return server, network


def _frame(command: int, index: int = 0x2000, subindex: int = 0, data: bytes = b"") -> bytearray:
    return bytearray(struct.pack("<BHB", command, index, subindex) + data.ljust(4, b"\x00"))


# -- the names sdo.py uses ---------------------------------------------------------------------
def test_sdo_module_uses_no_private_name_the_contract_does_not_list() -> None:
    tree = ast.parse(Path(sdo_module.__file__).read_text(encoding="utf-8"))
    used = {node.attr for node in ast.walk(tree) if isinstance(node, ast.Attribute)
            and node.attr.startswith("_") and not node.attr.startswith("__")}
    # Not a canopen assumption: keeps this file complete when sdo.py changes.
    assert used == CANOPEN_PRIVATE | OWN_PRIVATE, (
        "sva.node.sdo uses private attributes this contract does not list: "
        f"{sorted(used - CANOPEN_PRIVATE - OWN_PRIVATE)}; unused entries: "
        f"{sorted(CANOPEN_PRIVATE | OWN_PRIVATE - used)}")


def test_sdo_server_construction_sets_the_transfer_state_sdo_py_resets() -> None:
    node = FakeNode()
    server, _ = _server(node)
    contract(getattr(server, "_node", None) is node, "SdoServer.__init__ keeps its node in _node")
    for name, value in (("_buffer", None), ("_toggle", 0), ("_index", None), ("_subindex", None)):
        contract(hasattr(server, name) and getattr(server, name) == value,
                 f"SdoServer.__init__ sets {name} = {value!r}")
    for name in OWN_PRIVATE:
        contract(not hasattr(server, name), f"SdoServer has no attribute {name} of its own")


def test_sdo_constants_have_their_cia301_values() -> None:
    expected = {"EXPEDITED": 0x02, "SIZE_SPECIFIED": 0x01, "TOGGLE_BIT": 0x10,
                "NO_MORE_DATA": 0x01, "RESPONSE_ABORTED": 0x80,
                "RESPONSE_SEGMENT_DOWNLOAD": 0x20,
                # block transfer (sva.node.sdo_block)
                "REQUEST_ABORTED": 0x80, "REQUEST_BLOCK_UPLOAD": 0xA0,
                "REQUEST_BLOCK_DOWNLOAD": 0xC0, "RESPONSE_BLOCK_UPLOAD": 0xC0,
                "RESPONSE_BLOCK_DOWNLOAD": 0xA0, "INITIATE_BLOCK_TRANSFER": 0,
                "END_BLOCK_TRANSFER": 1, "BLOCK_TRANSFER_RESPONSE": 2, "START_BLOCK_UPLOAD": 3,
                "BLOCK_SIZE_SPECIFIED": 0x02, "CRC_SUPPORTED": 0x04, "NO_MORE_BLOCKS": 0x80}
    for name, value in expected.items():
        contract(getattr(sdo_constants, name, None) == value,
                 f"canopen.sdo.constants.{name} == 0x{value:02X}")
    contract(sdo_constants.SDO_STRUCT.format == "<BHB",
             "canopen.sdo.constants.SDO_STRUCT unpacks (command, index, subindex)")


# -- SdoServer.on_request ----------------------------------------------------------------------
class RecordingServer(SdoServer):
    """Records which handler on_request chose, with what arguments."""

    def __init__(self) -> None:
        super().__init__(RX_COBID, TX_COBID, FakeNode())  # type: ignore[arg-type]
        self.calls: list[tuple[Any, ...]] = []
        self.network = FakeNetwork()  # type: ignore[assignment]

    def init_upload(self, request: bytearray) -> None:
        self.calls.append(("init_upload", bytes(request)))

    def segmented_upload(self, command: int) -> None:
        self.calls.append(("segmented_upload", command))

    def init_download(self, request: bytearray) -> None:
        self.calls.append(("init_download", bytes(request)))

    def segmented_download(self, command: int, request: bytearray) -> None:
        self.calls.append(("segmented_download", command, bytes(request)))

    def block_upload(self, data: bytearray) -> None:
        self.calls.append(("block_upload", bytes(data)))

    def block_download(self, data: bytearray) -> None:
        self.calls.append(("block_download", bytes(data)))

    def request_aborted(self, data: bytearray) -> None:
        self.calls.append(("request_aborted", bytes(data)))

    def abort(self, abort_code: int = 0x08000000) -> None:
        self.calls.append(("abort", abort_code))


@pytest.mark.parametrize(("command", "expected"), [
    (0x40, ("init_upload", "frame")),
    (0x70, ("segmented_upload", 0x70)),
    (0x23, ("init_download", "frame")),
    (0x21, ("init_download", "frame")),
    (0x1B, ("segmented_download", 0x1B, "frame")),
    (0xA4, ("block_upload", "frame")),
    (0xC6, ("block_download", "frame")),
    (0x80, ("request_aborted", "frame")),
    (0xE0, ("abort", 0x05040001)),
])
def test_on_request_dispatches_by_command_specifier(command: int,
                                                    expected: tuple[Any, ...]) -> None:
    server = RecordingServer()
    frame = _frame(command, 0x1018, 1)
    server.on_request(RX_COBID, frame, 0.0)
    call = tuple(bytes(frame) if part == "frame" else part for part in expected)
    contract(server.calls == [call],
             f"SdoServer.on_request(command 0x{command:02X}) calls {expected[0]} "
             f"(got {server.calls})")


def test_on_request_answers_an_sdo_aborted_error_with_its_code() -> None:
    class Raising(RecordingServer):
        def init_download(self, request: bytearray) -> None:
            raise SdoAbort(0x08000022)

        def init_upload(self, request: bytearray) -> None:
            raise RuntimeError("unexpected")

    server = Raising()
    server.on_request(RX_COBID, _frame(0x23), 0.0)
    contract(server.calls == [("abort", 0x08000022)],
             "an SdoAbortedError (our SdoAbort) raised by a handler becomes abort(exc.code)")
    server.calls.clear()
    server.on_request(RX_COBID, _frame(0x40), 0.0)
    contract(server.calls == [("abort", 0x08000000)],
             "any other exception raised by a handler becomes abort() (general error)")
    contract(issubclass(SdoAbort, SdoAbortedError) and SdoAbortedError(0x06020000).code
             == 0x06020000, "SdoAbortedError(code).code is the abort code")


# -- transfer state ----------------------------------------------------------------------------
def test_segmented_upload_consumes_the_buffer_and_alternates_the_toggle() -> None:
    node = FakeNode(upload=b"0123456789")  # 10 bytes: two segments
    server, network = _server(node)
    server.init_upload(_frame(0x40, 0x1008, 0))
    contract(node.reads == [(0x1008, 0, True)],
             "init_upload reads through node.get_data(index, subindex, check_readable=True)")
    contract(server._buffer == bytearray(b"0123456789") and server._toggle == 0,
             "init_upload of more than 4 bytes leaves the data in _buffer, _toggle = 0")
    server.segmented_upload(0x60)
    contract(server._toggle == 0x10 and server._buffer == bytearray(b"789"),
             "segmented_upload removes the sent 7 bytes from _buffer and flips _toggle")
    server.segmented_upload(0x70)
    contract(not server._buffer, "after the last segment _buffer is empty (falsy)")
    contract([frame[0] for _, frame in network.sent] == [0x41, 0x00, 0x19],
             "send_response sends the initiate and segment responses on the network")
    contract(all(cob == TX_COBID for cob, _ in network.sent),
             "send_response sends on tx_cobid")


def test_init_download_stores_expedited_data_and_opens_a_segmented_buffer() -> None:
    node = FakeNode()
    server, network = _server(node)
    server.init_download(_frame(0x2B, 0x1017, 0, b"\xe8\x03"))  # 2 bytes indicated
    contract(node.writes == [(0x1017, 0, b"\xe8\x03", True)],
             "an expedited init_download with size indicated writes that many bytes through "
             "node.set_data(index, subindex, data, check_writable=True)")
    contract(network.sent and network.sent[-1][1][0] == 0x60,
             "init_download answers the initiate download response itself")
    server.init_download(_frame(0x21, 0x1008, 0, struct.pack("<L", 9)))
    contract(server._buffer == bytearray() and server._toggle == 0
             and (server._index, server._subindex) == (0x1008, 0),
             "a segmented init_download sets _index, _subindex, _buffer = bytearray(), "
             "_toggle = 0")


def test_request_aborted_sends_nothing() -> None:
    server, network = _server()
    server.request_aborted(_frame(0x80, 0x2000, 0, struct.pack("<L", 0x05040000)))
    contract(network.sent == [], "request_aborted (a client abort) sends no answer")


# -- LocalNode ---------------------------------------------------------------------------------
def test_local_node_registers_only_its_nmt_write_callback() -> None:
    node = LocalNode(5, canopen.ObjectDictionary())
    contract(isinstance(node.nmt, NmtSlave), "LocalNode has an NmtSlave in .nmt")
    contract(getattr(node, "_write_callbacks", None) == [node.nmt.on_write],
             "LocalNode.__init__ registers exactly one write callback, its NmtSlave's "
             "on_write (which starts canopen's own heartbeat on 0x1017 writes); "
             "DeviceNode clears _write_callbacks")
    contract(isinstance(node.sdo, SdoServer) and node.sdo.rx_cobid == RX_COBID,
             "LocalNode.__init__ creates the SdoServer in .sdo that DeviceNode replaces")


def test_network_built_on_a_bus_does_not_listen_until_connected() -> None:
    # The device sends through a canopen Network but receives through its own dispatcher:
    # if the Network listened too, LocalNode's subscriptions would answer every SDO twice.
    bus = can.Bus(interface="virtual", channel="canopen-contract")
    try:
        network = canopen.Network(bus)
        node = LocalNode(5, canopen.ObjectDictionary())
        node.associate_network(network)
        contract(network.notifier is None,
                 "canopen.Network(bus) starts no Notifier before connect()")
    finally:
        bus.shutdown()
