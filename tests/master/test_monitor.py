"""The monitor's parts without a bus: the sample alignment of sva.master.monitor, the choice of
the anchor TPDO, the estimates' refresh, and the output (redraw on a terminal, plain lines,
NDJSON)."""

from __future__ import annotations

import io
import json
import os
import shutil
from types import SimpleNamespace
from typing import Any, cast

import pytest

from sva.master.monitor import (
    TWIN_TORQUE_NOTE,
    AlignedRow,
    EstimateClock,
    MonitorView,
    SampleAligner,
    anchor_tpdo,
)
from sva.master.pdo import TpdoFrame, TpdoLayout
from sva.master.records import (
    KEY_POSITION,
    KEY_STATE,
    KEY_TORQUE,
    KEY_TWIN_POSITION,
    KEY_TWIN_TORQUE,
    Estimate,
    ProcessData,
    Sample,
    TwinEstimates,
)
from sva.profile import State

T0 = 1_797_000_000.0  # a wall-clock time stamp, as the hub gives
PERIOD = 0.01  # the node's publish period


class Frames:
    """TPDO frames as the process image hands them to its listeners."""

    def __init__(self) -> None:
        self.seq = 0

    def make(self, number: int, t: float, values: dict[tuple[int, int], float]) -> TpdoFrame:
        self.seq += 1
        return TpdoFrame(number, 0x180 + 0x100 * (number - 1) + 0x20, T0 + t, t, self.seq,
                         values)


def _aligner(anchor: int | None = 3, **kwargs: Any) -> tuple[SampleAligner, list[AlignedRow]]:
    rows: list[AlignedRow] = []
    return SampleAligner(anchor, rows.append, **kwargs), rows


def test_a_row_holds_the_sensor_and_the_twin_of_one_publish() -> None:
    # a stroke: the position moves 0.25 deg per publish; TPDO1 goes every publish, TPDO3
    # (twin) only every 20th (its 200 ms inhibit time), right after TPDO1 of that publish
    aligner, rows = _aligner()
    frames = Frames()
    for k in range(60):
        t, pos = k * PERIOD, 10.0 + 0.25 * k
        aligner.on_frame(frames.make(1, t, {KEY_POSITION: pos, KEY_TORQUE: 100.0}))
        if k % 20 == 5:
            aligner.on_frame(frames.make(3, t + 0.0002, {KEY_TWIN_POSITION: pos - 0.01,
                                                         KEY_TWIN_TORQUE: 90.0}))
    assert len(rows) == 3  # one per twin sample, none per TPDO1 frame
    for row in rows:
        d = row.data
        assert row.tpdos == (1, 3)
        assert d.position is not None and d.twin_position is not None
        assert abs(d.position - d.twin_position) < 0.02  # not 5 deg apart: one sample
        assert row.time == d.samples[KEY_POSITION].timestamp


def test_newest_values_are_not_what_a_row_shows_between_twin_samples() -> None:
    # what the old monitor did: the newest TPDO1 beside a twin up to 200 ms old
    aligner, rows = _aligner()
    frames = Frames()
    aligner.on_frame(frames.make(1, 0.0, {KEY_POSITION: 50.0, KEY_TORQUE: 1.0}))
    aligner.on_frame(frames.make(3, 0.0001, {KEY_TWIN_POSITION: 50.0, KEY_TWIN_TORQUE: 2.0}))
    aligner.on_frame(frames.make(1, 0.1, {KEY_POSITION: 55.0, KEY_TORQUE: 1.0}))
    assert len(rows) == 1 and rows[0].data.position == 50.0


def test_a_frame_late_after_the_burst_starts_a_new_group() -> None:
    aligner, rows = _aligner(gap=0.005)
    frames = Frames()
    aligner.on_frame(frames.make(1, 0.0, {KEY_POSITION: 1.0}))
    aligner.on_frame(frames.make(3, 0.008, {KEY_TWIN_POSITION: 1.0}))  # not the same publish
    assert rows[0].tpdos == (3,)
    assert rows[0].held[1] == 0.008  # TPDO1 held from its last frame, 8 ms before


def test_a_lower_tpdo_number_starts_a_new_group() -> None:
    # within a publish the node sends in TPDO number order: 3 then 1 is two publishes
    aligner, rows = _aligner(anchor=1)
    frames = Frames()
    aligner.on_frame(frames.make(3, 0.0, {KEY_TWIN_POSITION: 1.0}))
    aligner.on_frame(frames.make(1, 0.0001, {KEY_POSITION: 1.0}))
    assert rows[0].tpdos == (1,) and 3 in rows[0].held


def test_held_tpdos_and_values_read_at_start_are_named() -> None:
    seed = ProcessData({KEY_STATE: Sample(int(State.S4_CLOSED), 0.0, 0.0, 0, 0)})
    aligner, rows = _aligner(seed=seed)
    frames = Frames()
    aligner.on_frame(frames.make(1, 0.0, {KEY_POSITION: 1.0}))
    aligner.on_frame(frames.make(3, 0.0001, {KEY_TWIN_POSITION: 1.0}))
    assert rows[0].data.state == State.S4_CLOSED
    assert rows[0].held == {0: None}  # the state: read by SDO at the start
    aligner.on_frame(frames.make(2, 0.05, {KEY_STATE: int(State.S10_OPENING)}))
    aligner.on_frame(frames.make(1, 0.2, {KEY_POSITION: 2.0}))
    aligner.on_frame(frames.make(3, 0.2001, {KEY_TWIN_POSITION: 2.0}))
    assert rows[1].data.state == State.S10_OPENING
    assert rows[1].held == {2: 0.15}


def test_without_an_anchor_every_frame_is_a_row() -> None:
    aligner, rows = _aligner(anchor=None)
    frames = Frames()
    for k in range(3):
        aligner.on_frame(frames.make(1, k * PERIOD, {KEY_POSITION: float(k)}))
    assert [row.data.position for row in rows] == [0.0, 1.0, 2.0]


def _layout(number: int, keys: tuple[tuple[int, int], ...], inhibit: int) -> TpdoLayout:
    pdo_map = SimpleNamespace(inhibit_time=inhibit)
    fields = tuple((key, cast(Any, None)) for key in keys)
    return TpdoLayout(number, 0x180 + number, cast(Any, pdo_map), fields, 255, 100)


def test_the_anchor_is_the_row_tpdo_with_the_longest_inhibit_time() -> None:
    tpdo1 = _layout(1, (KEY_POSITION, KEY_TORQUE), 100)
    tpdo2 = _layout(2, (KEY_STATE,), 5000)  # the longest, but no row object
    tpdo3 = _layout(3, (KEY_TWIN_POSITION, KEY_TWIN_TORQUE), 2000)
    assert anchor_tpdo([tpdo1, tpdo2, tpdo3]) == 3
    assert anchor_tpdo([tpdo1, tpdo2]) == 1
    assert anchor_tpdo([tpdo2]) is None


def test_estimates_are_read_at_start_on_a_new_state_and_while_moving() -> None:
    clock = EstimateClock(refresh=1.0)
    assert clock.due(0.0, State.S4_CLOSED)
    clock.read(0.0, State.S4_CLOSED)
    assert not clock.due(100.0, State.S4_CLOSED)  # at rest they do not change
    assert clock.due(100.0, State.S10_OPENING)
    clock.read(100.0, State.S10_OPENING)
    assert not clock.due(100.5, State.S10_OPENING)
    assert clock.due(101.0, State.S10_OPENING)


# -- output --------------------------------------------------------------------------------
def _row() -> AlignedRow:
    frames = Frames()
    aligner, rows = _aligner(seed=ProcessData({KEY_STATE: Sample(5, 0.0, 0.0, 0, 0)}))
    aligner.on_frame(frames.make(1, 0.0, {KEY_POSITION: 89.61, KEY_TORQUE: 252.3}))
    aligner.on_frame(frames.make(3, 0.0001, {KEY_TWIN_POSITION: 89.64,
                                             KEY_TWIN_TORQUE: 224.2}))
    return rows[0]


ESTIMATES = TwinEstimates(Estimate(0.874, 1.5e-6), Estimate(0.912, 1.7e-6),
                          Estimate(150.2, 0.08), Estimate(29.9, 0.07), 0)


def _width(monkeypatch: pytest.MonkeyPatch, columns: int) -> None:
    monkeypatch.setattr(shutil, "get_terminal_size",
                        lambda fallback=(0, 0): os.terminal_size((columns, 24)))


def test_a_terminal_gets_one_block_redrawn_in_place(monkeypatch: pytest.MonkeyPatch) -> None:
    _width(monkeypatch, 400)
    out = io.StringIO()
    view = MonitorView(out, as_json=False, tty=True, title="monitor")
    view.start()
    view.row(0.1, _row(), ESTIMATES, 0.0)
    first = out.getvalue()
    assert "\x1b[" not in first.split("\x1b[2K", 1)[0]  # nothing to move up over yet
    lines = first.count("\n")
    view.row(0.3, _row(), ESTIMATES, 0.2)
    second = out.getvalue()[len(first):]
    assert second.startswith(f"\x1b[{lines}F")  # back to the block's first line
    assert second.count("\n") == lines  # the same block, not a new one below
    assert "89.61" in second and "89.64" in second and "224.2" in second
    assert "eta open 0.874 (var 1.5e-06)" in second and TWIN_TORQUE_NOTE in second


def test_a_pipe_gets_plain_lines_without_escape_codes() -> None:
    out = io.StringIO()
    view = MonitorView(out, as_json=False, tty=False, title="monitor")
    view.start()
    for k in range(3):
        view.row(0.2 * k, _row(), ESTIMATES, 0.0)
    text = out.getvalue()
    assert "\x1b" not in text
    lines = text.splitlines()
    assert lines[0] == "# monitor" and lines[1] == f"# twin torque: {TWIN_TORQUE_NOTE}"
    rows = lines[3:]
    assert len(rows) == 3 and all("S5_OPEN" in row and "0.874/1.5e-06" in row for row in rows)


def test_json_rows_are_ndjson_with_the_sample() -> None:
    out = io.StringIO()
    view = MonitorView(out, as_json=True, tty=True)  # a terminal, but --json: no redraw
    view.start()
    view.row(0.1, _row(), ESTIMATES, 0.25)
    view.row(0.3, _row(), None, None)
    records = [json.loads(line) for line in out.getvalue().splitlines()]
    assert len(records) == 2 and "\x1b" not in out.getvalue()
    first = records[0]
    assert first["state"] == "S5_OPEN" and first["position"] == 89.61
    assert first["twin_position"] == 89.64 and first["sample"]["tpdos"] == [1, 3]
    assert first["sample"]["held"] == {"sdo": None}
    assert first["estimates"]["eta_open"] == {"value": 0.874, "variance": 1.5e-6}
    assert first["estimates_age"] == 0.25 and records[1]["estimates"] is None


def test_a_tpdo_its_inhibit_time_held_back_comes_late_with_the_anchors_publish() -> None:
    # TPDO1 went mid-period (publish k-1), so its inhibit time keeps it out of publish k's
    # burst; it sends publish k's values when that runs out, before publish k+1
    aligner, rows = _aligner(inhibits={1: 0.010, 3: 0.200})
    frames = Frames()
    aligner.on_frame(frames.make(1, 0.004, {KEY_POSITION: 10.0}))  # publish k-1
    aligner.on_frame(frames.make(3, 0.010, {KEY_TWIN_POSITION: 10.25}))  # publish k
    assert rows == []  # waits for TPDO1
    aligner.on_frame(frames.make(1, 0.014, {KEY_POSITION: 10.25}))  # publish k, late
    assert len(rows) == 1
    assert rows[0].data.position == 10.25 and rows[0].tpdos == (3, 1)
    assert rows[0].late == {1: 0.004} and 1 not in rows[0].held


def test_a_frame_of_the_next_publish_is_not_taken_as_late() -> None:
    aligner, rows = _aligner(inhibits={1: 0.010, 3: 0.200})
    frames = Frames()
    aligner.on_frame(frames.make(1, 0.004, {KEY_POSITION: 10.0}))
    aligner.on_frame(frames.make(3, 0.010, {KEY_TWIN_POSITION: 10.0}))
    aligner.flush(T0 + 0.0155)  # TPDO1 did not come by its deadline: its values held
    assert len(rows) == 1 and rows[0].data.position == 10.0
    assert rows[0].held == {1: 0.006}
    aligner.on_frame(frames.make(1, 0.020, {KEY_POSITION: 10.5}))  # publish k+1
    assert rows[0].data.position == 10.0 and len(rows) == 1


def test_rows_come_out_in_order_while_one_waits() -> None:
    aligner, rows = _aligner(anchor=3, inhibits={1: 0.010})
    frames = Frames()
    aligner.on_frame(frames.make(1, 0.004, {KEY_POSITION: 1.0}))
    aligner.on_frame(frames.make(3, 0.010, {KEY_TWIN_POSITION: 1.0}))
    aligner.on_frame(frames.make(3, 0.2101, {KEY_TWIN_POSITION: 2.0}))  # first one expires
    assert [row.data.twin_position for row in rows] == [1.0, 2.0]


def test_the_redrawn_block_fits_a_narrow_terminal(monkeypatch: pytest.MonkeyPatch) -> None:
    # a line longer than the terminal wraps, and moving up by the count of lines written
    # would then land inside the block: every line is cut or wrapped to the width
    _width(monkeypatch, 60)
    out = io.StringIO()
    view = MonitorView(out, as_json=False, tty=True, title="monitor")
    view.row(0.1, _row(), ESTIMATES, 0.0)
    first = out.getvalue()
    lines = first.split("\n")[:-1]
    assert all(len(line.replace("\x1b[2K", "")) < 60 for line in lines)
    assert sum(line.startswith("\x1b[2K      ") for line in lines) >= 2  # the note, wrapped
    view.row(0.3, _row(), ESTIMATES, 0.2)
    assert out.getvalue()[len(first):].startswith(f"\x1b[{len(lines)}F")
