"""Issue 8's "Why" list, the items whose output and exit status a person meets, from real
processes (the rest of the list is in test_cli_ux, test_cli_raw and test_svamaster_no_answer):

* a scenario overriding one sensor key ran into ``SensorParams.__init__() missing 2 required
  positional arguments``;
* ``max_speed_rpm: 99999`` passed as valid;
* ``svasim validate`` on an actuator configuration said ``controller: unknown key``;
* svanode logged every EMCY twice.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

from cli.toolproc import run_tool, svanode_on_hub, tool_env, wait_for_text
from sva.profile import EmcyCode


def svasim(home: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return run_tool("svasim", *args, env=tool_env(home), cwd=home)


def test_a_scenario_overriding_one_sensor_key_runs(tmp_path: Path) -> None:
    (tmp_path / "sc.yaml").write_text(
        "name: one-key\nduration: 3\nactuator:\n  sensors: {position: {noise_std: 0.05}}\n")
    proc = svasim(tmp_path, "run", "sc.yaml")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("scenario one-key: 3 s simulated"), proc.stdout
    assert "Traceback" not in proc.stderr and "missing" not in proc.stderr, proc.stderr


def test_a_speed_out_of_the_stated_range_is_refused_with_file_line_and_key(tmp_path: Path
                                                                           ) -> None:
    (tmp_path / "act.yaml").write_text("controller:\n  max_speed_rpm: 99999\n")
    for args in (("validate", "act.yaml"), ("run", "paper-1", "--config", "act.yaml")):
        proc = svasim(tmp_path, *args)
        assert proc.returncode == 2, (args, proc.stdout, proc.stderr)
        assert re.match(r"svasim: error: act\.yaml:2: controller: max_speed_rpm must be in "
                        r"100\.\.3000 rpm \(got 99999", proc.stderr), proc.stderr
        assert "Traceback" not in proc.stderr


def test_validate_knows_an_actuator_configuration(tmp_path: Path) -> None:
    (tmp_path / "act.yaml").write_text("controller:\n  max_speed_rpm: 2000\n")
    proc = svasim(tmp_path, "validate", "act.yaml")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "act.yaml: valid actuator configuration"
    assert "unknown key" not in proc.stderr


def test_svanode_logs_an_emcy_once() -> None:
    code = f"0x{int(EmcyCode.POSITION_SENSOR):04X}"
    with svanode_on_hub("emcy-once", "--test-mode", "--params", "none") as (url, home, log):
        env = tool_env(home)

        def master(*args: str) -> None:
            proc = run_tool("svamaster", "--bus", url, *args, env=env)
            assert proc.returncode == 0, (args, proc.stderr)

        master("fault", "inject", "--sensor", "position", "--kind", "ZERO_VOLT")
        assert wait_for_text(log, f"EMCY {code} raised", None), log.read_text()
        master("fault", "clear", "--sensor", "position")
        # one SDO round trip after the clear: the node has handled it (and logged whatever
        # it logs for it) before the log is read
        master("status")
        lines = [t for t in log.read_text().splitlines() if f"EMCY {code}" in t]
    assert len(lines) == 1, lines
