"""Fuzz of the hub's client protocol (seeded, bounded): random messages and mutations of valid
ones, binary and text forms. The hub must not crash, no thread may die, the observers must get
every marker of a well-behaved client in order, and no invalid frame may be relayed.
The long run is scripts/fuzz_hub.py."""

from __future__ import annotations

import pytest

from sva.bus import Hub

from .hubfuzz import frame_problem, fuzz_message, run_fuzz


@pytest.mark.parametrize("seed", [1, 2])
def test_fuzzed_messages_cost_only_themselves(seed: int) -> None:
    with Hub(close_timeout=0.2) as hub:
        report = run_fuzz(hub, seed, 4000)
    assert report.problems == [], report.summary()
    # The run did exercise both ways out: refused messages and cut connections.
    assert report.hub_stats["bad_messages"] > 1000
    assert report.error_replies == report.hub_stats["bad_messages"]
    assert report.reconnects > 50
    assert report.hub_stats["frames_in"] > 500
    # Each observer got at least every frame the fuzz client had accepted.
    assert report.relayed >= 2 * report.hub_stats["frames_in"]


def test_fuzz_is_reproducible() -> None:
    import random

    first = [fuzz_message(random.Random(7)) for _ in range(1)]
    rng_a, rng_b = random.Random(7), random.Random(7)
    assert [fuzz_message(rng_a) for _ in range(200)] == [fuzz_message(rng_b) for _ in range(200)]
    assert first[0] == fuzz_message(random.Random(7))


def test_the_relay_oracle_catches_bad_frames() -> None:
    assert frame_problem((0x800, False, False, 0, b"")) is not None
    assert frame_problem((2**32 - 1, True, False, 0, b"")) is not None
    assert frame_problem((0x100, False, False, 3, b"\x01")) is not None
    assert frame_problem((0x100, False, True, 9, b"")) is not None
    assert frame_problem((0x100, False, False, 9, bytes(9))) is not None
    assert frame_problem((0x100, False, False, 2, b"\x01\x02")) is None
    assert frame_problem((0x1FFFFFFF, True, True, 8, b"")) is None
