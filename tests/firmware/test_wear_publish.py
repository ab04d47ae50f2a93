"""0x2201 on the bus: the node writes the wear fields and raises EMCY 0xFF01 while a step in a
pump efficiency is flagged (and clears it when the flag drops)."""

from __future__ import annotations

from typing import Any

from sva.firmware import Firmware
from sva.firmware.status import Status
from sva.node.publish import StatusWriter
from sva.profile import EmcyCode, Obj, Sva, WearFlags
from sva.world import World


def _status(**wear: Any) -> Status:
    return Firmware().boot(World().read())._replace(**wear)


def test_wear_fields_reach_their_objects_and_a_step_raises_emcy_ff01() -> None:
    values: dict[Obj, float | int] = {}
    raised: list[tuple[int, bytes]] = []
    cleared: list[int] = []

    def set_value(obj: Obj, value: float | int) -> None:
        values[obj] = value

    def raise_error(code: int, reg: int, data: bytes) -> bool:
        raised.append((code, data))
        return True

    def clear_error(code: int) -> bool:
        cleared.append(code)
        return True

    writer = StatusWriter(set_value, lambda *a, **k: 0, raise_error, clear_error)
    s = _status(eta_open_trend=-0.25, coulomb_trend=1.5, open_steps=1, last_open_step=-0.05,
                wear_flags=int(WearFlags.OPEN_STEP), seat_torque=74.0)
    writer.write(s, 0, 0)
    assert values[Sva.ETA_OPEN_TREND] == -0.25 and values[Sva.COULOMB_TREND] == 1.5
    assert values[Sva.OPEN_STEPS] == 1 and values[Sva.LAST_OPEN_STEP] == -0.05
    assert values[Sva.WEAR_FLAGS] == WearFlags.OPEN_STEP and values[Sva.SEAT_FRICTION] == 74.0
    assert [c for c, _ in raised] == [EmcyCode.EFFICIENCY_STEP]
    assert raised[0][1][1] == WearFlags.OPEN_STEP  # manufacturer byte 1: the wear flags
    writer.write(s._replace(wear_flags=0), 0, 0)
    assert cleared == [EmcyCode.EFFICIENCY_STEP]
