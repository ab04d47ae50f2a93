"""CiA 443 change of state: a mapped channel value is worth a TPDO only when it moved by more
than its channel's value / negative / positive difference since the last transmission."""

from __future__ import annotations

from sva.profile import Sva

from .conftest import Rig
from .test_pdo import TPDO1, TPDO2, barrier, f32, operational


def _no_timers(rig: Rig, event_timer_ms: int = 0) -> None:
    """TPDO1 without inhibit time, and without event timer unless given: only change of
    state (and that timer) sends it."""
    cob = 0x180 + rig.device.node_id
    assert rig.write_u32(0x1800, 1, cob | 0x80000000) is None
    assert rig.download(0x1800, 3, (0).to_bytes(2, "little")) is None
    assert rig.download(0x1800, 5, event_timer_ms.to_bytes(2, "little")) is None
    assert rig.write_u32(0x1800, 1, cob) is None


def _difference(rig: Rig, obj_key: tuple[int, int], value: float) -> None:
    assert rig.download(*obj_key, f32(value)) is None


def _position(rig: Rig, value: float) -> None:
    rig.device.publish_channel(Sva.POSITION.index, Sva.POSITION.number, value)
    barrier(rig)


def test_value_difference_holds_back_small_moves(rig: Rig) -> None:
    _no_timers(rig)
    _difference(rig, Sva.POSITION.value_difference.key, 1.0)
    operational(rig)
    assert rig.log.data(TPDO1) == [f32(0.0, 0.0)]
    for small in (0.5, 0.9, -0.9, 1.0):  # within 1.0 of the last transmitted 0.0
        _position(rig, small)
    assert len(rig.log.frames(TPDO1)) == 1
    _position(rig, 1.5)
    _position(rig, 2.0)  # 0.5 since the last transmission (1.5)
    _position(rig, 2.6)  # 1.1 since 1.5
    assert rig.log.data(TPDO1)[1:] == [f32(1.5, 0.0), f32(2.6, 0.0)]


def test_a_drift_adds_up_since_the_last_transmission(rig: Rig) -> None:
    _no_timers(rig)
    _difference(rig, Sva.POSITION.value_difference.key, 1.0)
    operational(rig)
    for k in range(1, 12):  # 0.1 per update: each below the difference, together above it
        _position(rig, 0.1 * k)
    assert [round(v, 5) for v in _positions(rig)] == [0.0, 1.1]


def _positions(rig: Rig) -> list[float]:
    import struct

    return [struct.unpack("<2f", d)[0] for d in rig.log.data(TPDO1)]


def test_negative_and_positive_differences_by_direction(rig: Rig) -> None:
    _no_timers(rig)
    ch = Sva.POSITION
    _difference(rig, ch.value_difference.key, 10.0)
    _difference(rig, ch.positive_difference.key, 2.0)
    _difference(rig, ch.negative_difference.key, 0.5)
    operational(rig)
    _position(rig, 1.5)  # a rise within the positive difference
    assert len(rig.log.frames(TPDO1)) == 1
    _position(rig, 2.5)  # a rise above it
    _position(rig, 2.1)  # a fall within the negative difference
    _position(rig, 1.9)  # a fall above it (0.6 since 2.5)
    assert [round(v, 5) for v in _positions(rig)] == [0.0, 2.5, 1.9]


def test_zero_difference_sends_any_change_and_other_objects_always_count(rig: Rig) -> None:
    _no_timers(rig)
    _difference(rig, Sva.POSITION.value_difference.key, 100.0)
    _difference(rig, Sva.TORQUE.value_difference.key, 0.0)
    operational(rig)
    tpdo2_before = len(rig.log.frames(TPDO2))
    # substituted: the status byte (TPDO2) changes, the value (TPDO1) within its difference
    rig.device.publish_channel(Sva.POSITION.index, Sva.POSITION.number, 3.0, substituted=True)
    rig.tick(0.05)  # TPDO2's inhibit time
    barrier(rig)
    assert len(rig.log.frames(TPDO1)) == 1
    assert len(rig.log.wait_count(TPDO2, tpdo2_before + 1)) == tpdo2_before + 1
    # the torque channel keeps difference 0: any change of it sends TPDO1, with the
    # position as it is now (the payload is the present one)
    rig.device.publish_channel(Sva.TORQUE.index, Sva.TORQUE.number, 0.25)
    assert rig.log.wait_count(TPDO1, 2)[1] == f32(3.0, 0.25)


def test_the_event_timer_sends_whatever_the_difference(rig: Rig) -> None:
    _no_timers(rig, event_timer_ms=100)
    _difference(rig, Sva.POSITION.value_difference.key, 5.0)
    operational(rig)
    _position(rig, 0.5)
    assert len(rig.log.frames(TPDO1)) == 1
    rig.tick(0.1)
    assert rig.log.wait_count(TPDO1, 2)[1] == f32(0.5, 0.0)


def test_a_difference_written_while_operational_counts_from_the_next_comparison(
        rig: Rig) -> None:
    """The difference objects' values are kept between comparisons (they are read on every
    one): a write must reach the next comparison all the same."""
    _no_timers(rig)
    _difference(rig, Sva.POSITION.value_difference.key, 1.0)
    operational(rig)
    _position(rig, 0.5)  # held back by 1.0
    assert len(rig.log.frames(TPDO1)) == 1
    _difference(rig, Sva.POSITION.value_difference.key, 0.1)
    _position(rig, 0.7)  # 0.7 since the last transmission: more than 0.1
    assert [round(v, 5) for v in _positions(rig)] == [0.0, 0.7]
