"""svamaster's raw CANopen commands from real processes, as a cocomm or canopen user types them:
``sdo read/write``, ``scan``, ``nmt --all``, ``dump``, and ``--json`` (NDJSON for monitor,
scan and dump).

One loopback hub (in this process, 127.0.0.1, ephemeral port) and one ``svanode`` process
(--node-id 0x20) serve the module; every child process is bounded by a timeout (and dump by
--count and --duration) and the node is stopped at the end.
"""

from __future__ import annotations

import json
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from cli.toolproc import run_tool, svanode_on_hub, tool_env


@dataclass
class Line:
    url: str
    home: Path

    def master(self, *args: str) -> subprocess.CompletedProcess[str]:
        return run_tool("svamaster", *args, env=tool_env(self.home, SVA_BUS=self.url))


@pytest.fixture(scope="module")
def line() -> Iterator[Line]:
    with svanode_on_hub("cli-raw", "--params", "none") as (url, home, _log):
        yield Line(url, home)


def _ok(proc: subprocess.CompletedProcess[str]) -> str:
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    return proc.stdout


# -- sdo -------------------------------------------------------------------------------------
def test_sdo_read_decoded_by_the_eds(line: Line) -> None:
    out = _ok(line.master("sdo", "read", "0x1008", "0"))
    assert out.startswith("0x1008:00 Manufacturer device name VISIBLE_STRING = SVA"), out


def test_sdo_read_with_a_type_and_as_json(line: Line) -> None:
    full = json.loads(_ok(line.master("sdo", "read", "0x1018", "2", "--json")))
    assert full["type"] == "UNSIGNED32" and full["index"] == 0x1018 and full["subindex"] == 2
    assert full["value"] == 0x53564101 and full["data"] == "01415653"
    raw = json.loads(_ok(line.master("sdo", "read", "0x1018", "2", "DOMAIN", "--json")))
    assert raw["type"] == "DOMAIN" and raw["value"] == "01415653"
    proc = line.master("sdo", "read", "0x1018", "2", "UNSIGNED16")  # 4 bytes came
    assert proc.returncode == 1 and "UNSIGNED16 takes 2 bytes" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


def test_sdo_write_then_read_back(line: Line) -> None:
    out = _ok(line.master("sdo", "write", "0x1017", "0", "u16", "750"))
    assert out.strip() == "0x1017:00 UNSIGNED16 written: 750 (0x02EE)"
    out = _ok(line.master("sdo", "write", "0x1017", "0", "500"))  # the EDS's type
    assert "Producer heartbeat time UNSIGNED16 written: 500" in out
    out = _ok(line.master("sdo", "read", "0x1017", "0"))
    assert out.strip() == "0x1017:00 Producer heartbeat time UNSIGNED16 = 500 (0x01F4)"


def test_sdo_bad_value_is_refused_and_nothing_is_written(line: Line) -> None:
    proc = line.master("sdo", "write", "0x1017", "0", "UNSIGNED8", "999")
    assert proc.returncode == 2 and "does not fit UNSIGNED8" in proc.stderr
    assert "nothing written" in proc.stderr
    proc = line.master("sdo", "write", "0x1017", "0", "UINT8", "1")
    assert proc.returncode == 2 and "unknown type 'UINT8'" in proc.stderr
    out = _ok(line.master("sdo", "read", "0x1017", "0"))
    assert "= 500 " in out


def test_sdo_abort_is_named(line: Line) -> None:
    proc = line.master("sdo", "read", "0x5FFF", "0")
    assert proc.returncode == 1 and "0x06020000" in proc.stderr, proc.stderr
    assert "Object does not exist" in proc.stderr and "Traceback" not in proc.stderr
    proc = line.master("sdo", "write", "0x1000", "0", "1")
    assert proc.returncode == 1 and "read only" in proc.stderr, proc.stderr


# -- scan, nmt --all, dump -------------------------------------------------------------------
def test_scan_lists_the_node_with_its_identity(line: Line) -> None:
    out = _ok(line.master("scan", "--timeout", "0.5"))
    assert out.startswith("node 0x20  device type 0x"), out
    assert "product 0x53564101" in out and "scan: 1 node(s) answered within 0.5 s" in out
    records = [json.loads(t) for t in _ok(line.master("scan", "--json")).splitlines()]
    assert [r["node_id"] for r in records] == [0x20]
    assert records[0]["product_code"] == 0x53564101


def test_nmt_all_then_dump_shows_the_heartbeat(line: Line) -> None:
    out = _ok(line.master("nmt", "preop", "--all"))
    assert out.strip() == "nmt preop: sent to all nodes"
    try:
        out = _ok(line.master("dump", "--json", "--count", "3", "--duration", "10"))
        frames = [json.loads(t) for t in out.splitlines()]
        beats = [f for f in frames if f["service"] == "heartbeat"]
        assert beats and beats[-1]["values"]["state"] == "PRE-OPERATIONAL", frames
        assert beats[-1]["text"] == "heartbeat node 0x20 PRE-OPERATIONAL"
    finally:
        record = json.loads(_ok(line.master("nmt", "start", "--all", "--json")))
    assert record == {"nmt": "start", "node_id": 0, "sent": True}


def test_dump_decodes_tpdos_with_the_eds_names(line: Line) -> None:
    _ok(line.master("nmt", "start", "--all"))
    out = _ok(line.master("dump", "--count", "20", "--duration", "10"))
    lines = out.splitlines()
    assert len(lines) <= 20
    tpdo1 = [t for t in lines if " 1A0 [8] " in t]
    assert tpdo1 and "TPDO1 node 0x20: Reported position value=" in tpdo1[0], out
    assert "Reported torque value=" in tpdo1[0]


# -- --json elsewhere ------------------------------------------------------------------------
def test_status_json_names_what_was_read_by_sdo(line: Line) -> None:
    record = json.loads(_ok(line.master("status", "--json")))
    assert record["node_id"] == 0x20 and record["nmt_state"] == "OPERATIONAL"
    assert record["state"].startswith("S") and isinstance(record["read_by_sdo"], list)


def test_monitor_json_is_ndjson(line: Line) -> None:
    out = _ok(line.master("monitor", "--duration", "1", "--json"))
    records = [json.loads(t) for t in out.splitlines()]
    assert records and {"t", "state", "position", "twin_position"} <= set(records[0])


def test_nmt_json(line: Line) -> None:
    record = json.loads(_ok(line.master("nmt", "start", "--json")))
    assert record == {"nmt": "start", "node_id": 0x20, "nmt_state": "OPERATIONAL"}


def test_readme_raw_lines(line: Line) -> None:
    # README, svamaster section, "Raw CANopen": the lines as written (SVA_BUS exported)
    assert _ok(line.master("sdo", "read", "0x1018", "2")).strip() == \
        "0x1018:02 Identity object.Product code UNSIGNED32 = 1398161665 (0x53564101)"
    assert _ok(line.master("sdo", "write", "0x1017", "0", "UNSIGNED16", "500")).strip() == \
        "0x1017:00 UNSIGNED16 written: 500 (0x01F4)"
    out = _ok(line.master("sdo", "read", "0x6103", "1", "DOMAIN"))
    assert out.startswith("0x6103:01 DOMAIN = ") and len(out.split("= ")[1].split()) == 4
    serial = json.loads(_ok(line.master("sdo", "read", "0x1018", "4", "--json")))
    assert serial["name"] == "Identity object.Serial number" and serial["value"] == 1


def test_lss_identify_json(line: Line) -> None:
    record = json.loads(_ok(line.master("lss", "identify", "--json")))
    assert record == {"in_range": 1, "unconfigured": 0}
