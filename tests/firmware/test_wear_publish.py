"""0x2201 on the bus: the node writes the wear fields and raises EMCY 0xFF01 while a step in a
pump efficiency is flagged (and clears it when the flag drops)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from sva.firmware import Firmware
from sva.firmware.status import Status
from sva.node.od import Value
from sva.node.publish import StatusWriter
from sva.profile import EmcyCode, Obj, Sva, WearFlags
from sva.world import World


def _status(**wear: Any) -> Status:
    return Firmware().boot(World().read())._replace(**wear)


def test_wear_fields_reach_their_objects_and_a_step_raises_emcy_ff01() -> None:
    values: dict[Obj, Value] = {}
    live: dict[Obj, Callable[[], Value]] = {}
    raised: list[tuple[int, bytes]] = []
    cleared: list[int] = []

    def set_value(obj: Obj, value: Value) -> None:
        values[obj] = value

    def raise_error(code: int, reg: int, data: bytes) -> bool:
        raised.append((code, data))
        return True

    def clear_error(code: int) -> bool:
        cleared.append(code)
        return True

    s = _status(eta_open_trend=-0.25, coulomb_trend=1.5, open_steps=1, last_open_step=-0.05,
                wear_flags=int(WearFlags.OPEN_STEP), seat_torque=74.0)
    # the wear fields are served live: read from the last status written
    writer = StatusWriter(_status(), get_value=lambda obj: values.get(obj, 0),
                          set_value=set_value, set_live=live.__setitem__,
                          raise_error=raise_error, clear_error=clear_error)
    writer.write(s, 0, 0)
    assert live[Sva.ETA_OPEN_TREND]() == -0.25 and live[Sva.COULOMB_TREND]() == 1.5
    assert live[Sva.OPEN_STEPS]() == 1 and live[Sva.LAST_OPEN_STEP]() == -0.05
    assert live[Sva.WEAR_FLAGS]() == WearFlags.OPEN_STEP and live[Sva.SEAT_FRICTION]() == 74.0
    assert [c for c, _ in raised] == [EmcyCode.EFFICIENCY_STEP]
    assert raised[0][1][1] == WearFlags.OPEN_STEP  # manufacturer byte 1: the wear flags
    writer.write(s._replace(wear_flags=0), 0, 0)
    assert cleared == [EmcyCode.EFFICIENCY_STEP]
    assert live[Sva.WEAR_FLAGS]() == 0
