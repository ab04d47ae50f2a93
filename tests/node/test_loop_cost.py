"""The mechanisms that make many nodes per process cheap (issue 10): the heap held frozen
while a node set runs (sva.node.heap), the device-timer sweeps of the shared loop
(sva.node.app.run_periods), the fast number codec of the dictionary's entries
(sva.node.od.Entry) and a TPDO payload read in one pass (ObjectStore.payload)."""

from __future__ import annotations

import gc
import itertools
import math
import struct
from collections.abc import Callable, Iterator

import can
import pytest
from canopen.objectdictionary import datatypes

from canutil import FakeClock
from sva.config.schema import ActuatorConfig
from sva.node import heap
from sva.node.app import TIMER_INTERVAL, ActuatorNode, LoopStats, run_periods
from sva.node.errors import ObjectDictionaryError, SdoAbort
from sva.node.field import NodeSet
from sva.node.objects import ObjectStore
from sva.node.od import Entry, load_object_dictionary
from sva.world import World

from .conftest import EDS


# -- the heap ----------------------------------------------------------------------------------
@pytest.fixture
def no_holders() -> Iterator[None]:
    assert heap.holders() == 0, "a node set of another test still holds the heap"
    yield
    while heap.holders():
        heap.release()
    gc.unfreeze()


def test_the_heap_is_frozen_while_held_and_unfrozen_by_the_last_release(
        no_holders: None) -> None:
    heap.hold()
    heap.hold()
    frozen = gc.get_freeze_count()
    assert frozen > 0 and heap.holders() == 2
    heap.release()
    assert gc.get_freeze_count() >= frozen and heap.holders() == 1  # one hold is left
    heap.release()
    assert gc.get_freeze_count() == 0 and heap.holders() == 0
    heap.release()  # one too many: changes nothing
    assert heap.holders() == 0


def test_hold_collects_the_garbage_left_before_it(no_holders: None) -> None:
    class Cycle:
        def __init__(self) -> None:
            self.me = self

    gc.disable()  # the garbage stays until hold() collects it
    try:
        for _ in range(100):
            Cycle()
        assert any(type(o) is Cycle for o in gc.get_objects())
        heap.hold()
        assert not any(type(o) is Cycle for o in gc.get_objects())
    finally:
        gc.enable()
        heap.release()


def _one_node_set(bus: can.BusABC, **kwargs: bool) -> NodeSet:
    field = NodeSet(bus, **kwargs)
    cfg = ActuatorConfig(seed=1)
    field.add(ActuatorNode(field.port(), 0x31, EDS, cfg, io=World(cfg), use_notifier=False))
    return field


def test_a_node_set_holds_the_heap_from_start_to_stop(
        no_holders: None, bus_factory: Callable[[], can.BusABC]) -> None:
    field = _one_node_set(bus_factory())
    field.start(thread=False)
    try:
        assert heap.holders() == 1 and gc.get_freeze_count() > 0
    finally:
        field.stop()
    assert heap.holders() == 0 and gc.get_freeze_count() == 0
    field.stop()  # twice: released once
    assert heap.holders() == 0


def test_a_node_set_may_leave_the_heap_alone(
        no_holders: None, bus_factory: Callable[[], can.BusABC]) -> None:
    field = _one_node_set(bus_factory(), freeze_heap=False)
    field.start(thread=False)
    try:
        assert heap.holders() == 0 and gc.get_freeze_count() == 0
    finally:
        field.stop()


# -- the device-timer sweeps of run_periods ----------------------------------------------------
class _WaitingClock(FakeClock):
    """A stop event whose wait moves the fake clock (the loop's only way to pass time)."""

    def __init__(self) -> None:
        super().__init__()
        self.waits: list[float] = []

    def is_set(self) -> bool:
        return False

    def wait(self, seconds: float) -> bool:
        self.waits.append(seconds)
        self.advance(max(seconds, 1e-4))
        return False


class _Device:
    def __init__(self) -> None:
        self.runs: list[float] = []

    def process(self, now: float) -> None:
        self.runs.append(now)


class _Node:
    """What run_periods steps: a step costs ``cost`` seconds of the clock and runs the
    device's timers, as ActuatorNode.step does."""

    period = 0.01

    def __init__(self, clock: FakeClock, cost: float) -> None:
        self.device = _Device()
        self.stats = LoopStats()
        self._clock, self._cost = clock, cost

    def begin_run(self, start: float) -> None:
        pass

    def step(self, now: float | None = None) -> bool:
        self.stats.steps += 1
        self.device.process(self._clock())
        self._clock.advance(self._cost)
        return True


@pytest.mark.parametrize("cost", [0.0002, 0.0008])
def test_device_timers_run_within_the_interval_and_once_between_periods(cost: float) -> None:
    clock = _WaitingClock()
    nodes = [_Node(clock, cost) for _ in range(4)]
    run_periods(nodes, clock, clock, max_lag=1.0, duration=0.5)  # type: ignore[arg-type]
    for node in nodes:
        runs = node.device.runs
        gaps = [b - a for a, b in itertools.pairwise(runs)]
        assert max(gaps) <= TIMER_INTERVAL + 1e-4 + len(nodes) * cost  # never longer
        # one run in the step and one between two steps: two per period, not three
        assert 2 * node.stats.steps - 2 <= len(runs) <= 2 * node.stats.steps + 2
    assert all(n.stats.overruns == 0 for n in nodes)
    assert 48 <= nodes[0].stats.steps <= 51


def test_a_loop_longer_than_the_interval_runs_the_timers_right_after_the_steps() -> None:
    clock = _WaitingClock()
    nodes = [_Node(clock, 0.0015) for _ in range(4)]  # 6 ms of steps in a 10 ms period
    run_periods(nodes, clock, clock, max_lag=1.0, duration=0.2)  # type: ignore[arg-type]
    runs = nodes[0].device.runs
    assert max(b - a for a, b in itertools.pairwise(runs)) <= TIMER_INTERVAL + 0.0015 * 4 + 1e-4
    assert len(runs) >= 2 * nodes[0].stats.steps - 2


# -- the number codec of an entry --------------------------------------------------------------
def _numbers() -> list[Entry]:
    dictionary = load_object_dictionary(EDS, 0x31)
    return [e for e in dictionary.entries() if e.data_type in datatypes.NUMBER_TYPES]


def _samples(entry: Entry) -> list[int | float]:
    if entry.is_float:
        return [0.0, -1.5, 3.25e6, 1e-3, math.inf, -math.inf]
    bits = entry.bit_length
    if entry.data_type in datatypes.SIGNED_TYPES:
        return [0, -1, 1, -(1 << (bits - 1)), (1 << (bits - 1)) - 1]
    return [0, 1, (1 << bits) - 1]


def test_every_number_of_the_eds_encodes_and_decodes_as_canopen_does() -> None:
    entries = _numbers()
    assert len(entries) > 100
    for entry in entries:
        for value in _samples(entry):
            assert entry.encode(value) == bytes(entry.var.encode_raw(value)), entry.name
            data = entry.encode(value)
            assert entry.decode(data) == entry.var.decode_raw(data), entry.name
        assert entry.encode(True) == bytes(entry.var.encode_raw(1))  # bool: as an int


def test_the_fast_codec_keeps_the_refusals() -> None:
    by_type = {e.data_type: e for e in _numbers()}
    u8 = by_type[datatypes.UNSIGNED8]
    with pytest.raises(ObjectDictionaryError):
        u8.encode(256)  # does not fit
    with pytest.raises(ObjectDictionaryError):
        u8.encode(1.5)  # not an integer
    assert u8.encode(2.0) == b"\x02"  # an integral float is taken
    with pytest.raises(SdoAbort):
        u8.decode(b"\x01\x02")  # the wrong length
    real = by_type[datatypes.REAL32]
    assert math.isnan(struct.unpack("<f", real.encode(math.nan))[0])
    assert real.encode(b"\x00\x00\x80\x3f") == b"\x00\x00\x80\x3f"  # raw data as it is


def test_a_payload_is_the_raw_data_of_its_entries_live_or_stored() -> None:
    store = ObjectStore(load_object_dictionary(EDS, 0x31))
    entries = [e for e in _numbers() if not e.writable and e.readable][:6]
    live = entries[0]
    store.set_live(live.index, live.subindex, lambda: 7)
    expected = b"".join(store.raw(e.index, e.subindex) for e in entries)
    assert store.payload(entries) == expected
    assert expected.startswith(live.encode(7))


# -- garbage collection in the idle time of a period ---------------------------------------------
def test_a_hold_raises_the_automatic_threshold_and_the_last_release_restores_it(
        no_holders: None) -> None:
    before = gc.get_threshold()
    heap.hold()
    heap.hold()
    assert gc.get_threshold() == (before[0] * heap.BACKSTOP, *before[1:])
    heap.release()
    assert gc.get_threshold()[0] == before[0] * heap.BACKSTOP  # one hold is left
    heap.release()
    assert gc.get_threshold() == before


def test_collect_in_slack_runs_the_generation_the_usual_thresholds_call_for(
        no_holders: None) -> None:
    assert heap.collect_in_slack() == -1  # not held: the collector runs by itself
    heap.hold()
    try:
        assert gc.get_count()[0] < gc.get_threshold()[0]  # the backstop did not trip
        assert heap.collect_in_slack() == -1  # nothing allocated since the hold's collection
        t0 = heap._thresholds[0]
        keep = [[] for _ in range(t0 + 10)]  # young containers past the usual threshold
        passes = gc.get_stats()[0]["collections"]
        generation = heap.collect_in_slack()
        assert generation >= 0 and gc.get_stats()[generation]["collections"] >= 1
        assert gc.get_count()[0] < t0 and (generation > 0 or
                                           gc.get_stats()[0]["collections"] == passes + 1)
        assert heap.collect_in_slack() == -1  # collected: nothing is due now
        del keep
    finally:
        heap.release()


def test_collect_in_slack_runs_no_pass_the_idle_time_cannot_hold(no_holders: None) -> None:
    heap.hold()
    try:
        keep = [[] for _ in range(heap._thresholds[0] + 10)]
        assert heap.collect_in_slack(heap.SLACK_NEEDED[0] / 2) == -1  # due, but no time for it
        assert gc.get_count()[0] >= heap._thresholds[0]
        assert heap.collect_in_slack(heap.SLACK_NEEDED[0]) == 0  # time for a young pass only
        del keep
    finally:
        heap.release()


def test_a_threshold_of_zero_stays_off_and_nothing_is_collected_in_slack(
        no_holders: None) -> None:
    before = gc.get_threshold()
    gc.set_threshold(0)  # automatic collection off (gc.isenabled() still says True)
    try:
        heap.hold()
        assert gc.get_threshold()[0] == 0
        keep = [[] for _ in range(1000)]
        assert heap.collect_in_slack() == -1  # or every call would collect: the loop would spin
        del keep
        heap.release()
        assert gc.get_threshold()[0] == 0
    finally:
        gc.set_threshold(*before)


def test_the_loop_collects_in_a_periods_idle_time_not_in_its_steps(
        no_holders: None, monkeypatch: pytest.MonkeyPatch) -> None:
    clock = _WaitingClock()
    events: list[str] = []
    nodes = [_Node(clock, 0.001) for _ in range(3)]
    for node in nodes:  # a step records itself
        step = node.step
        node.step = lambda now, step=step: events.append("step") or step(now)  # type: ignore
    slacks: list[float] = []

    def collect(slack: float) -> int:  # always something to collect, at no cost of time
        events.append("gc")
        slacks.append(slack)
        return 0

    monkeypatch.setattr(heap, "collect_in_slack", collect)
    run_periods(nodes, clock, clock, max_lag=1.0, duration=0.05)  # type: ignore[arg-type]
    periods = "".join("s" if e == "step" else "g" for e in events).split("g")
    # one collection after every period's three steps (however often it says it collected:
    # the loop does not spin on it), never between two steps of a period
    assert len(periods) >= 4 and all(p == "sss" for p in periods[:-1])
    assert all(n.stats.overruns == 0 for n in nodes)
    # the idle time it is given ends at the next timer sweep (an interval after the steps
    # began) or the next period, whichever comes first: 5 - 3 ms of steps
    assert all(abs(s - (TIMER_INTERVAL - 0.003)) < 2e-4 for s in slacks)
