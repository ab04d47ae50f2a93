"""The node fuzzer (scripts/fuzz_node.py), seeded and bounded: no crash, no change of the object
dictionary its answers do not explain, and it still answers an SDO afterwards."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

from .conftest import EDS

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "fuzz_node.py"
FRAMES = 10_000
SEEDS = [443, 2026]


def _load() -> ModuleType:
    spec = importlib.util.spec_from_file_location("fuzz_node", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


fuzz_node = _load()


@pytest.mark.parametrize("seed", SEEDS)
def test_fuzzed_node_survives_and_changes_only_what_it_acknowledged(seed: int) -> None:
    report = fuzz_node.run(FRAMES, seed, EDS)
    assert report.crashes == [] and report.handler_errors == 0
    assert report.violations == []
    assert report.answers_afterwards
    # the storm reached deep enough to mean something
    assert report.accepted_writes > FRAMES // 20
    assert len(report.accepted_by_index) > 15
    assert {0x05040000, 0x05040001, 0x06070010, 0x06070012, 0x06090030, 0x08000020} \
        <= set(report.aborts)
    assert report.rpdos_applied > 0 and report.resets > 0 and report.sdo_timeouts > 0
    assert report.ok


def test_the_oracle_sees_a_change_nobody_acknowledged(monkeypatch: pytest.MonkeyPatch) -> None:
    """A node that changes an object behind the client's back (here: on every LSS frame) fails."""
    real = fuzz_node.CanopenDevice

    def rogue(*args: object, **kwargs: object) -> object:
        device = real(*args, **kwargs)
        store = device._store

        def tamper(can_id: int, data: bytes, timestamp: float) -> None:
            store._data[(0x2300, 1)] = bytes([data[0] if data else 1, 0x0F])

        original_start = device.start

        def start() -> None:
            original_start()
            device._dispatcher.subscribe(0x7E5, tamper)

        device.start = start
        return device

    monkeypatch.setattr(fuzz_node, "CanopenDevice", rogue)
    report = fuzz_node.run(2000, 1, EDS)
    assert any("0x2300:01" in v and "unexplained" in v for v in report.violations)
    assert not report.ok


def test_the_script_prints_its_report(capsys: pytest.CaptureFixture[str]) -> None:
    assert fuzz_node.main(["--frames", "500", "--seed", "7"]) == 0
    out = capsys.readouterr().out
    for text in ("frames/s", "accepted SDO writes:", "aborts by code:", "crashes: 0",
                 "unexplained object changes: 0"):
        assert text in out
