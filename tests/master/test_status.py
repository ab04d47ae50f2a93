"""The fast status of sva.master.status and the EDS mapping checked by the frames
(sva.master.pdo.TpdoReceiver.assume_defaults), against the in-process node of conftest: how
many SDO requests the status makes (counted on the bus by the FrameSpy), and that a device
with another mapping is noticed and read."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from sva.master import SvaMaster, TpdoConfig
from sva.master import status as status_module
from sva.master.pdo import ProcessImage, TpdoLayout
from sva.master.records import KEY_STATE, KEY_TWIN_POSITION
from sva.node.app import ActuatorNode
from sva.profile import Sva, cob

from .conftest import NODE_ID, TIMEOUT, BusFactory, FrameSpy, NodeDriver, node_state

SDO_REQUEST = cob.sdo_rx(NODE_ID)
POSITION = Sva.POSITION.value.key
TORQUE = Sva.TORQUE.value.key
#: SDO requests of a status when every TPDO came: error register and 0x1003:00.
STATUS_READS = 2
#: ... plus, at most, the objects of TPDO2 (6) and TPDO3 (2) when they did not come.
STATUS_READS_MAX = STATUS_READS + 8
#: The target of issue 8 (item 3) for a status at rest: "a few SDO reads".
STATUS_READS_AT_REST = 4
ESTIMATE_READS = 9


@pytest.fixture
def fast(buses: BusFactory, node: ActuatorNode) -> Iterator[SvaMaster]:
    """A master as ``svamaster status`` makes it: the EDS's mapping, checked by the frames."""
    master = SvaMaster(buses(), NODE_ID, pdo_mapping="eds")
    master.connect()
    try:
        yield master
    finally:
        master.close()


def _requests(spy: FrameSpy) -> int:
    spy.sync()
    return spy.count(SDO_REQUEST)


def test_the_mapping_costs_no_sdo_read(fast: SvaMaster, spy: FrameSpy) -> None:
    before = _requests(spy)
    fast.nmt("start")
    fast.wait_for_process_data(TIMEOUT)
    assert _requests(spy) == before
    assert fast.pdo_mapping_assumed and fast.pdo_mapping_mismatch is None
    assert fast.tpdo_mapping[1] == (POSITION, TORQUE)


def test_status_makes_two_sdo_reads_once_the_tpdos_came(fast: SvaMaster, node: ActuatorNode,
                                                        spy: FrameSpy) -> None:
    fast.nmt("start")
    fast.wait_for_process_data(TIMEOUT)
    before = _requests(spy)
    st = fast.status(estimates=False, pdo_window=TIMEOUT)
    assert _requests(spy) - before == STATUS_READS
    assert st.read_by_sdo == () and st.estimates is None
    assert st.state == node_state(node) and st.error_register == 0
    assert st.position is not None and st.twin_via == "tpdo"
    before = _requests(spy)
    st = fast.status(estimates=True, pdo_window=TIMEOUT)
    assert _requests(spy) - before == STATUS_READS + ESTIMATE_READS
    assert st.estimates is not None and 0.0 < st.estimates.eta_open.value <= 1.0


def test_status_right_after_the_start_stays_within_its_reads(fast: SvaMaster,
                                                             spy: FrameSpy) -> None:
    # no wait for the TPDOs: those that did not come are read by SDO, never more than that
    before = _requests(spy)
    fast.nmt("start")
    st = fast.status(estimates=False, pdo_window=0.0)
    assert _requests(spy) - before <= STATUS_READS_MAX
    assert st.state is not None


def test_a_tpdo_of_another_length_makes_the_master_read_the_mapping(
        buses: BusFactory, master: SvaMaster, node: ActuatorNode) -> None:
    master.configure_pdos({1: TpdoConfig((POSITION,))})  # 4 bytes instead of the EDS's 8
    with SvaMaster(buses(), NODE_ID, pdo_mapping="eds") as fast:
        fast.nmt("start")
        st = fast.status(estimates=False, pdo_window=TIMEOUT)
        assert fast.pdo_mapping_mismatch is not None and "TPDO1" in fast.pdo_mapping_mismatch
        assert not fast.pdo_mapping_assumed
        assert fast.tpdo_mapping[1] == (POSITION,)  # the device's, read by SDO
        assert st.position is not None and abs(st.position) < 1.0
        assert st.torque is None  # not mapped any more: never polled


def test_a_tpdo_the_eds_disables_makes_the_master_read_the_mapping(
        buses: BusFactory, master: SvaMaster, node: ActuatorNode) -> None:
    eta = (Sva.ETA_OPEN.key, Sva.ETA_CLOSE.key)
    master.configure_pdos({4: TpdoConfig(eta, event_timer=20)})
    with SvaMaster(buses(), NODE_ID, pdo_mapping="eds") as fast:
        fast.nmt("start")
        st = fast.status(estimates=True, pdo_window=TIMEOUT)
        assert fast.pdo_mapping_mismatch is not None and "0x4A0" in fast.pdo_mapping_mismatch
        assert fast.tpdo_mapping[4] == eta
        assert st.estimates is not None and 0.0 < st.estimates.eta_open.value <= 1.0


def test_a_remapping_of_the_same_length_needs_the_full_check(
        buses: BusFactory, master: SvaMaster, node: ActuatorNode) -> None:
    # what the frames cannot see (documented): the same COB-ID and length, swapped objects
    master.configure_pdos({1: TpdoConfig((TORQUE, POSITION))})
    with SvaMaster(buses(), NODE_ID, pdo_mapping="eds") as fast:
        assert fast.pdo_mapping_assumed
        assert not fast.verify_pdo_mapping()  # svamaster status --check-mapping
        assert fast.tpdo_mapping[1] == (TORQUE, POSITION) and not fast.pdo_mapping_assumed


def test_objects_of_a_missing_tpdo_come_by_sdo_and_say_so(fast: SvaMaster,
                                                          node: ActuatorNode) -> None:
    # --no-start on a PRE-OPERATIONAL node: no TPDO at all, the status objects by SDO
    st = fast.status(estimates=False, pdo_window=0.0)
    assert KEY_STATE in st.read_by_sdo and KEY_TWIN_POSITION in st.read_by_sdo
    assert st.state == node_state(node) and st.twin_via == "sdo"
    assert st.position is None and st.pdo_age is None  # position is never polled


@pytest.fixture
def frozen(master: SvaMaster, driver: NodeDriver, monkeypatch: pytest.MonkeyPatch
           ) -> Iterator[NodeDriver]:
    """The node frozen in simulated time (no TPDO at all but the answers to remote requests),
    with no inhibit time, so that it answers each request at once (the inhibit time's delay
    is the node's tests' matter), and an RTR window long enough for a loaded machine (the
    status returns as soon as every TPDO came)."""
    mapping = master.read_pdo_configuration()
    master.configure_pdos({n: TpdoConfig(mapping[n], inhibit_time=0) for n in (1, 2, 3)})
    master.ensure_operational()
    master.wait_for_process_data(TIMEOUT)
    hold = driver.hold_at(lambda node: True)
    monkeypatch.setattr(status_module, "RTR_WINDOW", TIMEOUT)
    try:
        hold.wait_reached()
        yield driver
    finally:
        hold.release()


def _remote_requests(spy: FrameSpy, since: int = 0) -> list[int]:
    spy.sync()
    return [m.arbitration_id for m in spy.frames[since:] if m.is_remote_frame]


def test_a_status_at_rest_asks_for_the_tpdos_it_did_not_see(
        buses: BusFactory, frozen: NodeDriver, spy: FrameSpy) -> None:
    # a window shorter than every event timer (TPDO1's 100 ms): all asked for at once
    with SvaMaster(buses(), NODE_ID, pdo_mapping="eds") as fast:
        before, frames = _requests(spy), len(spy.frames)
        st = fast.status(estimates=False, pdo_window=0.05)
        assert _requests(spy) - before <= STATUS_READS_AT_REST
        assert _requests(spy) - before == STATUS_READS  # every TPDO answered
        assert st.read_by_sdo == () and st.twin_via == "tpdo"
        assert st.state == node_state(frozen.node)
        asked = sorted(_remote_requests(spy, frames))
        assert asked == [0x180 + NODE_ID, 0x280 + NODE_ID, 0x380 + NODE_ID]


def test_the_slow_tpdos_are_asked_for_first(buses: BusFactory, frozen: NodeDriver,
                                            spy: FrameSpy) -> None:
    # TPDO2 and TPDO3 (1 s event timers) at once; TPDO1 (100 ms, within the window) is
    # waited for, and asked for when the window ended without it (the node is frozen)
    with SvaMaster(buses(), NODE_ID, pdo_mapping="eds") as fast:
        before, frames = _requests(spy), len(spy.frames)
        st = fast.status(estimates=False, pdo_window=0.3)
        asked = _remote_requests(spy, frames)
        assert sorted(asked[:2]) == [0x280 + NODE_ID, 0x380 + NODE_ID]
        assert asked[2:] == [0x180 + NODE_ID]
        assert _requests(spy) - before == STATUS_READS and st.read_by_sdo == ()
        assert st.position is not None and st.twin_via == "tpdo"


def test_a_status_asks_for_no_tpdo_that_came(fast: SvaMaster, spy: FrameSpy) -> None:
    fast.nmt("start")  # entering OPERATIONAL, the node sends every TPDO
    fast.status(estimates=False, pdo_window=TIMEOUT)  # and they are in
    frames = len(spy.frames)
    st = fast.status(estimates=False, pdo_window=TIMEOUT)
    assert _remote_requests(spy, frames) == [] and st.read_by_sdo == ()


@pytest.mark.parametrize(("trans_type", "event_timer", "window", "waited"), [
    (255, 100, 0.1, True),    # TPDO1 at svamaster status's default window
    (255, 1000, 0.1, False),  # TPDO2, TPDO3 at rest
    (255, 1000, 1.1, True),   # --pdo-window 1.1
    (254, 100, 0.05, False),  # a window shorter than the timer
    (255, 0, 1.0, False),     # no event timer: only a change sends it
    (1, 100, 1.0, False),     # synchronous: the timer does not send it
    (None, 100, 0.1, True),   # type unknown: by the timer
])
def test_which_tpdos_are_waited_for(trans_type: int | None, event_timer: int, window: float,
                                    waited: bool) -> None:
    layout = TpdoLayout(1, 0x180 + NODE_ID, None, (), trans_type,  # type: ignore[arg-type]
                        event_timer)
    assert status_module._comes_within(layout, window) is waited


def test_no_remote_request_with_an_rtr_window_of_0(fast: SvaMaster, spy: FrameSpy) -> None:
    # an image that receives nothing: every TPDO missing, none asked for, all read by SDO
    reader = status_module.StatusReader(fast._sdo, fast._receiver, ProcessImage())
    frames = len(spy.frames)
    st = reader.status(NODE_ID, "OPERATIONAL", (), parameters=False, pdo_window=0.0,
                       rtr_window=0.0)
    assert _remote_requests(spy, frames) == []
    assert KEY_STATE in st.read_by_sdo and KEY_TWIN_POSITION in st.read_by_sdo
