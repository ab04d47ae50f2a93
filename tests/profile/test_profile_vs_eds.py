"""The device profile (sva.profile) and eds/sva.eds describe the same device, both ways."""

from __future__ import annotations

from pathlib import Path

import canopen
import pytest
from canopen.objectdictionary import ODArray, ODRecord, ODVariable

from sva.profile import (
    CHANNELS,
    OBJECTS,
    Cia301,
    MasterLossReaction,
    MasterState,
    Obj,
    SensorId,
    Sva,
)
from sva.profile.objects import (
    CHANNEL_FIELDS,
    COMMUNICATION_INDICES,
    SETTINGS,
    channel_of,
    pdo_communication,
    pdo_mapping,
)

EDS = Path(__file__).resolve().parents[2] / "eds" / "sva.eds"


@pytest.fixture(scope="module")
def od() -> canopen.ObjectDictionary:
    return canopen.import_od(str(EDS), 0x20)


def _var(od: canopen.ObjectDictionary, index: int, sub: int) -> ODVariable:
    obj = od[index]
    if isinstance(obj, ODVariable):
        assert sub == 0, f"0x{index:04X} is a VAR: no sub-index {sub}"
        return obj
    assert sub in obj.subindices, f"0x{index:04X}:{sub:02X} not in the EDS"
    return obj.subindices[sub]


def _profile_objects() -> list[Obj]:
    objs = list(OBJECTS)
    for ch in CHANNELS:
        objs.extend(ch.fields())
    objs.extend(v for v in vars(Cia301).values() if isinstance(v, Obj))
    return objs


@pytest.mark.parametrize("obj", _profile_objects(), ids=str)
def test_every_profile_object_is_in_the_eds_with_its_type_and_access(
        od: canopen.ObjectDictionary, obj: Obj) -> None:
    var = _var(od, obj.index, obj.subindex)
    assert var.data_type == obj.data_type, f"{obj}: EDS type 0x{var.data_type:04X}"
    assert var.access_type == obj.access.value, f"{obj}: EDS access {var.access_type}"


def test_every_application_entry_of_the_eds_is_in_the_profile(
        od: canopen.ObjectDictionary) -> None:
    known = {o.key for o in _profile_objects()}
    missing = []
    for index in sorted(od.indices):
        if index < 0x2000:
            continue
        obj = od.indices[index]
        subs = [obj] if isinstance(obj, ODVariable) else [
            obj.subindices[s] for s in sorted(obj.subindices) if s > 0]
        missing += [f"0x{v.index:04X}:{v.subindex:02X} {v.name}" for v in subs
                    if (v.index, v.subindex) not in known]
    assert missing == []


def test_communication_indices_match_the_eds_both_ways(od: canopen.ObjectDictionary) -> None:
    in_eds = {i for i in od.indices if 0x1000 <= i < 0x2000}
    assert in_eds == set(COMMUNICATION_INDICES)
    for index in (Cia301.ERROR_HISTORY, Cia301.STORE_PARAMETERS, Cia301.HEARTBEAT_CONSUMER):
        assert isinstance(od[index], ODArray)
    assert isinstance(od[Cia301.IDENTITY], ODRecord)


def test_channel_names_follow_the_eds_parameter_names(od: canopen.ObjectDictionary) -> None:
    # The EDS names each channel's sub-objects "<channel> value", "<channel> status", ...
    for ch in CHANNELS:
        value_name = od[ch.index].subindices[ch.value.subindex].name
        status_name = od[ch.index].subindices[ch.status.subindex].name
        assert value_name.endswith(" value") and status_name.endswith(" status")
        assert value_name[: -len(" value")] == status_name[: -len(" status")]


def test_channel_of_inverts_the_layout() -> None:
    for ch in CHANNELS:
        for name in CHANNEL_FIELDS:
            obj = ch.field(name)
            assert channel_of(obj.index, obj.subindex) == (ch, name)
    assert channel_of(0x6103, 0) is None


def test_pdo_indices_are_in_range() -> None:
    assert pdo_communication("tpdo", 1) == Cia301.TPDO_COMMUNICATION
    assert pdo_mapping("rpdo", 4) == Cia301.RPDO_MAPPING + 3
    with pytest.raises(ValueError, match=r"1\.\.4"):
        pdo_mapping("tpdo", 5)


def test_settings_are_writable_objects() -> None:
    for s in SETTINGS:
        assert s.obj.access.value == "rw"
        assert s.to_config(s.to_object(2.0)) == pytest.approx(2.0)


def test_sensor_id_parses_names_and_numbers() -> None:
    assert SensorId.parse("Position") is SensorId.POSITION
    assert SensorId.parse(2) is SensorId.TORQUE
    with pytest.raises(ValueError, match="unknown sensor 'speed'"):
        SensorId.parse("speed")


def test_master_supervision_defaults_and_limits(od: canopen.ObjectDictionary) -> None:
    """No master consumer unless configured (the demo and HIL run without a master heartbeat);
    the documented default reaction; the limits cover exactly the reaction codes."""
    def var(o: Obj) -> ODVariable:
        return _var(od, o.index, o.subindex)

    assert var(Sva.MASTER_NODE_ID).default == 0
    assert var(Sva.MASTER_HEARTBEAT_MS).default == 0
    reaction = var(Sva.MASTER_LOSS_REACTION)
    assert reaction.default == MasterLossReaction.FAIL_SAFE
    assert (reaction.min, reaction.max) == (min(MasterLossReaction), max(MasterLossReaction))
    assert var(Sva.MASTER_NODE_ID).max == 127
    assert var(Sva.MASTER_STATE).default == MasterState.NOT_MONITORED
