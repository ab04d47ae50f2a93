#!/usr/bin/env python3
"""Benchmarks of the CANopen node (not tests): all figures measured in one run.

    .venv/bin/python scripts/bench_node.py [--sdo 500] [--heartbeats 50] [--seconds 20]

1. SDO expedited upload round trip (0x1000) through ``ActuatorNode`` (actuator loop running at
   real time) versus a bare ``canopen.LocalNode`` with the same EDS, on python-can's virtual
   interface, same master code, interleaved in the same run: median / p99 and the ratio.
2. Heartbeat period error with 0x1017 = 100 ms: intervals seen by a listener on the bus.
3. Loop overruns and the worst step time at 1x and at 10x speed (object 0x2010).
4. CPU per node: ``svanode`` as a separate process on a loopback hub for ``--seconds`` wall
   seconds at 1x (operational, default TPDOs), CPU time from the child's rusage.
5. Cost of a control period, before / after the live status: a node stepped on a fake clock
   (operational, opening), once publishing as before (every status object written into the
   dictionary every period: emulated by writing them on top of the live ones) and once as now,
   interleaved in chunks; CPU time per period and what it makes of one core at 1x.
6. Frames per node with the default PDO configuration, at rest, during a full opening
   stroke and during an ESD (the spring closing the valve), counted on a virtual bus in
   simulated time (fake clock, so the rates are per simulated second and do not depend on
   the machine), with their bit lengths (:func:`sva.bus.bitrate.frame_bits`: exact stuffing
   and worst case) and the load of a 12-node line at 50 kbit/s.
"""

from __future__ import annotations

import argparse
import itertools
import os
import statistics
import subprocess
import sys
import threading
import time
import uuid

import can
import canopen

from sva.bus import Hub
from sva.bus.bitrate import frame_bits
from sva.firmware import Status
from sva.node.app import ActuatorNode
from sva.node.od import default_eds_path
from sva.node.publish import CHANNEL_VALUES, LOOP_VALUES, PLAIN_VALUES
from sva.profile import Command, State, Sva
from sva.world import World

EDS = str(default_eds_path())
#: The SIIS line the bus-load figures are for.
LINE_BITRATE = 50_000


def _master(channel: str, node_id: int) -> tuple[can.BusABC, canopen.Network, canopen.RemoteNode]:
    bus = can.Bus(interface="virtual", channel=channel)
    net = canopen.Network(bus)
    net.notifier = can.Notifier(bus, net.listeners, 0.1)
    node = canopen.RemoteNode(node_id, EDS)
    net.add_node(node)
    return bus, net, node


def _close(bus: can.BusABC, net: canopen.Network) -> None:
    if net.notifier is not None:
        net.notifier.stop()
    bus.shutdown()


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


def bench_sdo(n: int) -> dict[str, float]:
    ch_a, ch_b = f"bench-{uuid.uuid4().hex}", f"bench-{uuid.uuid4().hex}"
    node_bus = can.Bus(interface="virtual", channel=ch_a)
    sva = ActuatorNode(node_bus, 0x20, EDS, io=World())
    sva.start()
    bare_bus = can.Bus(interface="virtual", channel=ch_b)
    bare_net = canopen.Network(bare_bus)
    bare_net.notifier = can.Notifier(bare_bus, bare_net.listeners, 0.1)
    bare = canopen.LocalNode(0x20, EDS)
    bare_net.add_node(bare)
    ma = _master(ch_a, 0x20)
    mb = _master(ch_b, 0x20)
    times: dict[str, list[float]] = {"svanode": [], "localnode": []}
    try:
        for _ in range(20):  # warm up
            assert ma[2].sdo[0x1000].raw == mb[2].sdo[0x1000].raw
        for _ in range(n):
            for name, m in (("svanode", ma), ("localnode", mb)):
                t0 = time.perf_counter()
                value = m[2].sdo[0x1000].raw
                times[name].append(time.perf_counter() - t0)
                assert value == 0x1BB, value
    finally:
        _close(*ma[:2])
        _close(*mb[:2])
        sva.stop()
        node_bus.shutdown()
        _close(bare_bus, bare_net)
    out = {}
    for name, ts in times.items():
        out[f"{name}_median_us"] = 1e6 * statistics.median(ts)
        out[f"{name}_p99_us"] = 1e6 * _pct(ts, 0.99)
    out["ratio_median"] = out["svanode_median_us"] / out["localnode_median_us"]
    return out


def bench_heartbeat(count: int, period_ms: int = 100) -> dict[str, float]:
    ch = f"bench-{uuid.uuid4().hex}"
    node_bus = can.Bus(interface="virtual", channel=ch)
    sva = ActuatorNode(node_bus, 0x20, EDS, io=World())
    sva.start()
    bus, net, node = _master(ch, 0x20)
    stamps: list[float] = []
    done = threading.Event()

    def on_heartbeat(_cob: int, _data: bytearray, _ts: float) -> None:
        stamps.append(time.perf_counter())  # receive time on the master's Notifier thread
        if len(stamps) > count + 1:
            done.set()

    try:
        node.sdo[0x1017].raw = period_ms
        net.subscribe(0x720, on_heartbeat)
        done.wait(count * period_ms / 1000 * 2 + 5)
    finally:
        _close(bus, net)
        sva.stop()
        node_bus.shutdown()
    intervals = [1000 * (b - a) for a, b in itertools.pairwise(stamps)][1:]
    err = [abs(i - period_ms) for i in intervals]
    return {"period_ms": period_ms, "intervals": len(intervals),
            "mean_interval_ms": statistics.mean(intervals),
            "mean_abs_error_ms": statistics.mean(err), "max_abs_error_ms": max(err),
            "std_ms": statistics.pstdev(intervals)}


def bench_overruns(seconds: float, speed: float) -> dict[str, float]:
    ch = f"bench-{uuid.uuid4().hex}"
    node_bus = can.Bus(interface="virtual", channel=ch)
    sva = ActuatorNode(node_bus, 0x20, EDS, io=World(), speed=speed)
    sva.start()
    bus, net, node = _master(ch, 0x20)
    try:
        node.nmt.state = "OPERATIONAL"
        node.sdo[0x2000].raw = 1  # open, so the plant moves
        time.sleep(seconds)  # the benchmark's measuring interval, not synchronisation
        stats = {k: node.sdo[0x2010][i].raw for i, k in
                 ((2, "steps"), (3, "overruns"), (4, "max_step_us"), (5, "sim_ms"))}
    finally:
        _close(bus, net)
        sva.stop()
        node_bus.shutdown()
    stats["speed"] = speed
    stats["overrun_pct"] = 100.0 * stats["overruns"] / max(stats["steps"], 1)
    return stats


def bench_cpu(seconds: float) -> dict[str, float]:
    with Hub() as hub:
        url = hub.url
        proc = subprocess.Popen(
            [sys.executable, "-m", "sva.cli.svanode", "--bus", url, "--node-id", "0x20",
             "--duration", str(seconds + 10), "-q"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        bus = hub.open_local_bus()
        net = canopen.Network(bus)
        net.notifier = can.Notifier(bus, net.listeners, 0.1)
        node = canopen.RemoteNode(0x20, EDS)
        net.add_node(node)
        frames = [0]

        class Count(can.Listener):
            def on_message_received(self, msg: can.Message) -> None:
                frames[0] += 1

        net.notifier.add_listener(Count())
        try:
            node.nmt.wait_for_bootup(15)
            node.nmt.state = "OPERATIONAL"
            node.sdo[0x2000].raw = 1  # open: the plant moves, TPDOs flow
            time.sleep(1.0)  # settle after start-up (imports, boot-up), then measure
            cpu0, f0, t0 = _proc_cpu(proc.pid), frames[0], time.monotonic()
            time.sleep(seconds)  # the measuring interval
            cpu, nframes, wall = _proc_cpu(proc.pid) - cpu0, frames[0] - f0, time.monotonic() - t0
            _, status, usage = os.wait4(proc.pid, 0)  # until svanode's --duration ends
        finally:
            if net.notifier is not None:
                net.notifier.stop()
            bus.shutdown()
            if proc.poll() is None:
                proc.kill()
    return {"wall_s": wall, "cpu_s": cpu, "cpu_pct_of_one_core": 100 * cpu / wall,
            "frames_seen": nframes, "exit_status": os.waitstatus_to_exitcode(status),
            "cpu_total_incl_startup_s": usage.ru_utime + usage.ru_stime}


class _Clock:
    """A settable clock for nodes stepped as fast as they go (simulated time)."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


class _LegacyPublishNode(ActuatorNode):
    """Publishes as before the live status: every status object written every period."""

    def _publish(self, s: Status, generation: int | None = None) -> bool:
        dev = self.device
        with dev.batch():
            if not super()._publish(s, generation):
                return False
            for obj, get in PLAIN_VALUES:
                dev.set_value(obj.index, obj.subindex, get(s))
            for ch, get in CHANNEL_VALUES:
                dev.publish_channel(ch.index, ch.number, get(s))
            pos, tq = self._sensor_flags(s)
            dev.set_value(*Sva.POSITION_FLAGS.key, pos)
            dev.set_value(*Sva.TORQUE_FLAGS.key, tq)
            st = self.stats
            for obj, value in zip(LOOP_VALUES, (st.period_us, st.steps, st.overruns,
                                                st.max_step_us, round(s.t * 1000)), strict=True):
                dev.set_value(obj.index, obj.subindex, value & 0xFFFFFFFF)
        return True


def _stepped_node(kind: type[ActuatorNode], *, opening: bool = True
                  ) -> tuple[ActuatorNode, _Clock, list[can.BusABC]]:
    """A node on a virtual bus of its own, OPERATIONAL, opening (or at rest, closed);
    stepped by the caller."""
    ch = f"bench-{uuid.uuid4().hex}"
    clock = _Clock()
    node_bus, master_bus = (can.Bus(interface="virtual", channel=ch) for _ in range(2))
    node = kind(node_bus, 0x20, EDS, io=World(), clock=clock)
    node.device.start()
    master_bus.send(can.Message(arbitration_id=0, data=[0x01, 0x20], is_extended_id=False))
    _until(lambda: node.device.nmt_state.name == "OPERATIONAL")
    if opening:
        assert node._veto(*Sva.COMMAND.key, int(Command.OPEN)) is None  # as an SDO write
    return node, clock, [node_bus, master_bus]


def _until(condition: object, timeout: float = 5.0) -> None:
    event = threading.Event()
    deadline = time.monotonic() + timeout
    while not condition():  # type: ignore[operator]
        if time.monotonic() > deadline:
            raise RuntimeError("condition not met")
        event.wait(0.002)


def _step(node: ActuatorNode, clock: _Clock, n: int) -> None:
    dt = node.firmware.dt
    for _ in range(n):
        clock.now += dt
        node.step(clock.now)


def bench_period_cost(chunks: int = 20, chunk: int = 100) -> dict[str, float]:
    """CPU time per control period, legacy publish against live, interleaved."""
    nodes = {"before": _stepped_node(_LegacyPublishNode), "after": _stepped_node(ActuatorNode)}
    per_step: dict[str, list[float]] = {k: [] for k in nodes}
    try:
        for _ in range(chunks):
            for name, (node, clock, _buses) in nodes.items():
                if node.firmware.state != State.S10_OPENING:  # keep them moving
                    node._veto(*Sva.COMMAND.key, int(
                        Command.CLOSE if node.firmware.state == State.S5_OPEN else Command.OPEN))
                t0 = time.process_time()
                _step(node, clock, chunk)
                per_step[name].append((time.process_time() - t0) / chunk)
    finally:
        for node, _clock, buses in nodes.values():
            node.stop()
            for bus in buses:
                bus.shutdown()
    out = {f"{k}_us": 1e6 * statistics.median(v) for k, v in per_step.items()}
    period = 0.01
    for k in per_step:
        out[f"{k}_core_pct_1x"] = out[f"{k}_us"] / 1e6 / period * 100
    out["ratio"] = out["before_us"] / out["after_us"]
    return out


class _Frames(can.Listener):
    def __init__(self) -> None:
        self.frames: list[tuple[int, bytes]] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append((msg.arbitration_id, bytes(msg.data)))


def _rates(frames: list[tuple[int, bytes]], seconds: float) -> dict[str, float]:
    exact = sum(frame_bits(i, len(d), d) for i, d in frames)
    worst = sum(frame_bits(i, len(d)) for i, d in frames)
    return {"frames_per_s": len(frames) / seconds, "bits_per_s": exact / seconds,
            "worst_bits_per_s": worst / seconds}


def bench_frames(rest_s: float = 30.0) -> dict[str, dict[str, float]]:
    """Frames and bits per simulated second of one node: at rest, and over an opening."""
    node, clock, buses = _stepped_node(ActuatorNode, opening=False)
    counter = _Frames()
    notifier = can.Notifier(buses[1], [counter], timeout=0.05)
    out: dict[str, dict[str, float]] = {}
    try:
        _step(node, clock, round(5 / node.firmware.dt))  # past the start-up transients
        assert node.firmware.state == State.S4_CLOSED, node.firmware.state
        _drain(buses[0], counter)
        start = len(counter.frames)
        _step(node, clock, round(rest_s / node.firmware.dt))
        _drain(buses[0], counter)
        out["rest"] = _rates(counter.frames[start:], rest_s)
        start, t0 = len(counter.frames), clock.now
        assert node._veto(*Sva.COMMAND.key, int(Command.OPEN)) is None
        while node.firmware.state == State.S10_OPENING:
            _step(node, clock, 1)
        _drain(buses[0], counter)
        out["moving"] = _rates(counter.frames[start:], clock.now - t0)
        out["moving"]["stroke_s"] = clock.now - t0
        _step(node, clock, 100)  # at rest, open
        _drain(buses[0], counter)
        start, t0 = len(counter.frames), clock.now
        assert node._veto(*Sva.COMMAND.key, int(Command.ESD)) is None  # closed by the spring
        while node.firmware.state == State.S7_ESD:
            _step(node, clock, 1)
        _drain(buses[0], counter)
        out["esd"] = _rates(counter.frames[start:], clock.now - t0)
        out["esd"]["stroke_s"] = clock.now - t0
    finally:
        notifier.stop()
        node.stop()
        for bus in buses:
            bus.shutdown()
    return out


def _drain(node_bus: can.BusABC, counter: _Frames) -> None:
    """Wait until every frame the node sent so far has reached ``counter``: a marker sent on
    the node's own bus queues up behind them (the virtual interface keeps the order)."""
    marker = 0x7F0  # no service of the node uses it
    node_bus.send(can.Message(arbitration_id=marker, data=b"", is_extended_id=False))
    _until(lambda: any(i == marker for i, _ in counter.frames[-20:]))
    counter.frames[:] = [f for f in counter.frames if f[0] != marker]


def _proc_cpu(pid: int) -> float:
    """utime + stime of a live process, seconds (Linux /proc)."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sdo", type=int, default=500)
    p.add_argument("--heartbeats", type=int, default=50)
    p.add_argument("--seconds", type=float, default=20.0)
    args = p.parse_args(argv)
    sdo = bench_sdo(args.sdo)
    print(f"SDO upload 0x1000, {args.sdo} round trips each, interleaved, virtual bus:")
    for name, label in (("svanode", "svanode  "), ("localnode", "LocalNode")):
        print(f"  {label} median {sdo[name + '_median_us']:7.0f} us  "
              f"p99 {sdo[name + '_p99_us']:7.0f} us")
    print(f"  ratio svanode / LocalNode (median): {sdo['ratio_median']:.2f}")
    hb = bench_heartbeat(args.heartbeats)
    print(f"heartbeat 0x1017=100 ms: {hb['intervals']} intervals, mean "
          f"{hb['mean_interval_ms']:.2f} ms, mean |error| {hb['mean_abs_error_ms']:.2f} ms, "
          f"max {hb['max_abs_error_ms']:.2f} ms")
    for speed in (1.0, 10.0):
        secs = min(args.seconds, 10.0)
        ov = bench_overruns(secs, speed)
        print(f"loop at {speed:g}x for {secs:g} s: {ov['steps']} steps, "
              f"{ov['overruns']} overruns ({ov['overrun_pct']:.2f} %), max step "
              f"{ov['max_step_us']} us")
    cost = bench_period_cost()
    print("control period (step + publish + device timers), fake clock, opening, interleaved:")
    print(f"  before (every status object written every period): {cost['before_us']:6.0f} us"
          f" = {cost['before_core_pct_1x']:5.1f} % of a core at 1x")
    print(f"  after  (status served live, read on demand):       {cost['after_us']:6.0f} us"
          f" = {cost['after_core_pct_1x']:5.1f} % of a core at 1x")
    print(f"  ratio before / after: {cost['ratio']:.2f}")
    fr = bench_frames()
    print("frames per node, default PDO configuration, per simulated second:")
    for phase in ("rest", "moving", "esd"):
        r = fr[phase]
        line = 100 * 12 * r["bits_per_s"] / LINE_BITRATE
        worst = 100 * 12 * r["worst_bits_per_s"] / LINE_BITRATE
        print(f"  {phase:6s} {r['frames_per_s']:5.1f} frames/s {r['bits_per_s']:6.0f} bit/s "
              f"(worst-case stuffing {r['worst_bits_per_s']:6.0f}): 12 nodes = {line:4.1f} % "
              f"of {LINE_BITRATE // 1000} kbit/s ({worst:4.1f} % worst case)")
    print(f"  (moving: a full opening stroke of {fr['moving']['stroke_s']:.1f} s; esd: the "
          f"spring closing it, {fr['esd']['stroke_s']:.1f} s)")
    cpu = bench_cpu(args.seconds)
    print(f"svanode process at 1x, operational, opening, over {cpu['wall_s']:.1f} s: CPU "
          f"{cpu['cpu_s']:.2f} s = {cpu['cpu_pct_of_one_core']:.1f} % of one core "
          f"({cpu['frames_seen']} frames on the bus; exit {cpu['exit_status']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
