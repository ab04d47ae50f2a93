"""``svamaster monitor`` as a child process against ``svanode`` on a loopback hub: ends quietly
when its reader goes (``| head``), NDJSON that parses, rows whose sensor and twin values come
from one publish of the device, and the plain lines when stdout is not a terminal."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import canopen
import pytest

from cli.toolproc import TIMEOUT, run_tool, svanode_on_hub, tool_env
from sva.profile import Cia301, PdoParameter, eds_path

#: The node's publish period: a row's values are of one publish, at most one apart on a
#: loaded machine (sva.master.monitor).
PUBLISH_S = 0.010


def _tpdo1_event_timer() -> float:
    """TPDO1's event timer in the EDS (s): the longest a TPDO1 is held at rest when its
    values do not change."""
    od = canopen.import_od(str(eds_path()), 0x20)
    return float(od[Cia301.TPDO_COMMUNICATION][PdoParameter.EVENT_TIMER].default) / 1000


@dataclass
class Line:
    url: str
    home: Path

    def env(self) -> dict[str, str]:
        return tool_env(self.home)

    def piped(self, head: int, *args: str) -> subprocess.CompletedProcess[str]:
        """``svamaster monitor ARGS | head -HEAD`` with pipefail: the monitor's own status."""
        command = (f"set -o pipefail; {sys.executable} -m sva.cli.svamaster --bus {self.url} "
                   f"monitor {' '.join(args)} | head -{head}")
        return subprocess.run(["bash", "-c", command], env=self.env(), capture_output=True,
                              text=True, timeout=TIMEOUT)


@pytest.fixture(scope="module")
def line() -> Iterator[Line]:
    with svanode_on_hub("cli-monitor", "--params", "none") as (url, home, _):
        yield Line(url, home)


def _clean(err: str) -> None:
    assert "Traceback" not in err and "BrokenPipe" not in err and "Broken pipe" not in err, err


def test_monitor_json_piped_to_head_exits_0_with_rows_of_one_sample(line: Line) -> None:
    # no --duration, no --count: only head closing the pipe ends it (bounded by TIMEOUT)
    held_at_most = _tpdo1_event_timer()
    proc = line.piped(3, "--json")
    assert proc.returncode == 0, proc.stderr
    _clean(proc.stderr)
    rows = [json.loads(text) for text in proc.stdout.splitlines()]
    assert len(rows) == 3
    for row in rows:
        assert row["state"] == "S4_CLOSED"
        assert row["position"] is not None and row["twin_position"] is not None
        # the twin (TPDO3) makes the row; the sensor (TPDO1) is of its publish: in its
        # burst, late (held back by its inhibit time) or held: unchanged since its last
        # frame, which came at most a publish (or, unchanged, an event timer) earlier
        sample = row["sample"]
        assert 3 in sample["tpdos"] and "TPDO3" not in sample["held"], row
        assert 1 in sample["tpdos"] or \
            sample["held"]["TPDO1"] <= max(PUBLISH_S, held_at_most) + 0.002, row
        assert abs(row["position"] - row["twin_position"]) < 1.0  # at rest, re-anchored


def test_monitor_plain_lines_piped_to_head(line: Line) -> None:
    proc = line.piped(5)
    assert proc.returncode == 0, proc.stderr
    _clean(proc.stderr)
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("# svamaster monitor: node 0x20 on ws://127.0.0.1:")
    assert lines[1].startswith("# twin torque: at rest the twin torque is")
    assert lines[2].split()[:2] == ["time", "state"]
    assert len(lines) == 5 and all("S4_CLOSED" in text for text in lines[3:])
    assert not any("\x1b" in text for text in lines)  # not a terminal: no redraw


def test_monitor_count_bounds_the_rows(line: Line) -> None:
    proc = run_tool("svamaster", "--bus", line.url, "monitor", "--json", "--count", "2",
                    "--duration", str(TIMEOUT), env=line.env())
    assert proc.returncode == 0, proc.stderr
    rows = [json.loads(text) for text in proc.stdout.splitlines()]
    assert len(rows) == 2
    assert rows[0]["estimates"] is not None and rows[0]["estimates_age"] is not None
    assert rows[0]["sample_time"] < rows[1]["sample_time"]


def test_readme_status_and_monitor_lines(line: Line) -> None:
    # README, svamaster section: the status/monitor lines as written (SVA_BUS exported)
    env = tool_env(line.home, SVA_BUS=line.url)
    status = run_tool("svamaster", "status", env=env)
    assert status.returncode == 0, status.stderr
    assert status.stdout.startswith("node 0x20  NMT OPERATIONAL")
    assert "error register 0x00" in status.stdout and "eta open" not in status.stdout
    estimates = run_tool("svamaster", "status", "--estimates", env=env)
    assert estimates.returncode == 0 and "eta open" in estimates.stdout, estimates.stderr
    as_json = json.loads(run_tool("svamaster", "status", "--json", env=env).stdout)
    assert as_json["estimates"] is None and as_json["error_history"] == []
    rows = run_tool("svamaster", "monitor", "--json", "--count", "5", env=env)
    assert rows.returncode == 0, rows.stderr
    assert len([json.loads(text) for text in rows.stdout.splitlines()]) == 5


def test_the_first_row_does_not_wait_for_the_twins_event_timer() -> None:
    """At rest the anchor TPDO (TPDO3, the twin) comes only with its event timer. With that
    timer off (0) the twin at rest never changes past its difference, so no TPDO3 comes on
    its own: the monitor's first row is then the answer to its remote request, or none."""
    with svanode_on_hub("cli-monitor-rtr", "--params", "none") as (url, home, _):
        env = tool_env(home)
        write = run_tool("svamaster", "--bus", url, "sdo", "write", "0x1802", "5", "u16", "0",
                         env=env)
        assert write.returncode == 0, write.stderr
        rows = run_tool("svamaster", "--bus", url, "monitor", "--json", "--count", "1",
                        "--duration", "20", env=env)
    assert rows.returncode == 0, rows.stderr
    [row] = [json.loads(text) for text in rows.stdout.splitlines()]
    assert row["state"] == "S4_CLOSED" and abs(row["twin_position"]) < 1.0, row
