"""The master's view of the node's heartbeat (sva.master.watch.HeartbeatWatch)."""

from __future__ import annotations

from sva.master.watch import HeartbeatWatch

BOOT_UP, PRE_OPERATIONAL, OPERATIONAL = 0x00, 0x7F, 0x05


def test_a_boot_up_followed_at_once_by_a_heartbeat_is_still_seen() -> None:
    # The waiter of an NMT reset may wake only after the next heartbeat (a node on a fast
    # clock, a loaded machine): it must still find the boot-up it waited for.
    boots: list[None] = []
    watch = HeartbeatWatch(0x20, lambda: boots.append(None))
    mark = watch.seq
    watch.on_heartbeat(BOOT_UP)
    watch.on_heartbeat(PRE_OPERATIONAL)
    assert watch.wait_state(mark, BOOT_UP, timeout=0.0)
    assert watch.wait_state(mark, PRE_OPERATIONAL, timeout=0.0)
    assert len(boots) == 1


def test_only_heartbeats_after_the_mark_count() -> None:
    watch = HeartbeatWatch(0x20, lambda: None)
    watch.on_heartbeat(OPERATIONAL)
    mark = watch.seq
    assert not watch.wait_state(mark, OPERATIONAL, timeout=0.0)  # an old one
    watch.on_heartbeat(PRE_OPERATIONAL)
    assert not watch.wait_state(mark, OPERATIONAL, timeout=0.0)
    watch.on_heartbeat(OPERATIONAL)
    assert watch.wait_state(mark, OPERATIONAL, timeout=0.0)
