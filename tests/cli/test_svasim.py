"""svasim CLI: run with report and plot, list, config, validate, errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sva.cli.svasim import main


def test_run_writes_report_and_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sc = tmp_path / "short.yaml"
    sc.write_text("name: short\nduration: 30\ncycle: {start: 1, open_dwell: 2, close_dwell: 2,"
                  " count: 1}\nfaults:\n  - {t: 5, sensor: position, kind: ZERO_VOLT}\n")
    rep, png = tmp_path / "r.json", tmp_path / "p.png"
    assert main(["run", str(sc), "--report", str(rep), "--plot", str(png)]) == 0
    report = json.loads(rep.read_text())
    assert report["scenario"] == "short" and report["report_version"] == 2
    assert report["faults"][0]["latency_s"] <= 0.1
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out = capsys.readouterr().out
    assert "real time" in out and "detected after" in out


def test_list_and_config(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["list"]) == 0
    assert "paper-2" in capsys.readouterr().out
    assert main(["config"]) == 0
    assert "eta_ref: 0.877" in capsys.readouterr().out


def test_bad_file_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("duration: 10\ncycle:\n  count: -1\n")
    assert main(["run", str(bad)]) == 2
    err = capsys.readouterr().err
    assert f"{bad}:3: cycle: count must be >= 0" in err
    assert main(["validate", str(bad)]) == 2


def test_list_cuts_descriptions_at_a_word(capsys: pytest.CaptureFixture[str]) -> None:
    from sva.sim.scenario import BUILTIN, load_scenario

    assert main(["list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(BUILTIN)
    for name, line in zip(BUILTIN, lines, strict=True):
        words = load_scenario(name).description.split()
        shown = line.split(" s  ", 1)[1].split()
        if shown[-1] == "...":  # shortened: whole words only, then the mark
            shown = shown[:-1]
            assert len(shown) < len(words)
        assert shown == words[:len(shown)], line
        assert len(line.split(" s  ", 1)[1]) <= 90


SHORT = "name: short\nduration: 8\ncycle: {start: 1, open_dwell: 1, close_dwell: 1, count: 1}\n"


def test_json_report_on_stdout_progress_on_stderr(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str],
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    import sva.sim.progress

    monkeypatch.setattr(sva.sim.progress, "DELAY_S", 0.0)  # show it even for a short run
    sc = tmp_path / "short.yaml"
    sc.write_text(SHORT)
    rep = tmp_path / "r.json"
    assert main(["run", str(sc), "--json", "--report", str(rep)]) == 0
    out, err = capsys.readouterr()
    report = json.loads(out)  # nothing but the report on stdout
    assert report == json.loads(rep.read_text())
    assert report["scenario"] == "short" and report["steps"] == 800
    lines = err.splitlines()  # not a terminal: a line per 10 %
    assert lines and lines[-1].startswith("short: 100 %  8/8 s simulated")
    assert main(["run", str(sc), "--json", "--quiet"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["scenario"] == "short" and err == ""


def test_run_is_silent_on_stderr_when_short(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    sc = tmp_path / "short.yaml"
    sc.write_text(SHORT)
    assert main(["run", str(sc)]) == 0
    out, err = capsys.readouterr()
    assert "scenario short: 8 s simulated" in out and err == ""
