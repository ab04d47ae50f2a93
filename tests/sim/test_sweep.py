"""svasim sweep: a tiny sweep in parallel, resumed, reproduced from its seed; bad files."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from sva.cli.svasim import main
from sva.config.loader import ConfigError
from sva.sim.sweep import load_sweep, run_sweep, run_values, summarise

SWEEP = """name: tiny
base: paper-1
duration: 12.0
runs: 2
seed: 77
fault:
  sensor: position
  kind: ZERO_VOLT
  at: {cycle: 1, phase: mid-open}
axes:
  fault.kind: [ZERO_VOLT, BIAS]
  fault.at.offset: {uniform: [0.0, 0.5]}
"""


def lines(path: Path) -> dict[int, dict]:
    out = {}
    for line in path.read_text().splitlines():
        rec = json.loads(line)
        rec.pop("wall_time_s")
        out[rec["index"]] = rec
    return out


@pytest.fixture
def sweep_file(tmp_path: Path) -> Path:
    p = tmp_path / "tiny.yaml"
    p.write_text(SWEEP)
    return p


def test_tiny_sweep_resumes_and_reproduces(sweep_file: Path, tmp_path: Path) -> None:
    sweep = load_sweep(sweep_file)
    assert sweep.total == 4
    first = tmp_path / "a.jsonl"
    run_sweep(sweep, first, max_workers=2)
    a = lines(first)
    assert sorted(a) == [0, 1, 2, 3]
    # every run its own seed, derived from the master seed and its index
    assert len({r["seed"] for r in a.values()}) == 4
    assert a[0]["fault"]["kind"] == "ZERO_VOLT" and a[2]["fault"]["kind"] == "BIAS"
    assert a[0]["fault"]["detected"] and a[0]["fault"]["latency_s"] <= 0.1
    # resume: drop two finished runs, run again: only those two are run, and they come out
    # exactly as before
    kept = first.read_text().splitlines()
    first.write_text("\n".join(kept[:2]) + "\n")
    run_sweep(sweep, first, max_workers=2)
    assert len(first.read_text().splitlines()) == 4 and lines(first) == a
    # reproducible: the same seed gives the same results in another file
    second = tmp_path / "b.jsonl"
    run_sweep(sweep, second, max_workers=2)
    assert lines(second) == a
    rows = summarise(run_sweep(sweep, second, max_workers=2))  # nothing left to run
    zv = next(r for r in rows if r["kind"] == "ZERO_VOLT")
    assert zv["runs"] == 2 and zv["p_detect"] == 1.0 and zv["latency_p95_s"] <= 0.1


def test_sampled_values_depend_on_the_run_index_only(sweep_file: Path) -> None:
    sweep = load_sweep(sweep_file)
    assert run_values(sweep, 3) == run_values(sweep, 3)
    assert run_values(sweep, 1)[1] != run_values(sweep, 3)[1]
    assert 0.0 <= run_values(sweep, 1)[1]["fault.at.offset"] <= 0.5


def test_cli_sweep_prints_the_table(sweep_file: Path, tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    prefix = tmp_path / "out" / "tiny"
    assert main(["sweep", str(sweep_file), "--out", str(prefix), "--workers", "2"]) == 0
    out = capsys.readouterr().out
    assert "| ZERO_VOLT |" in out and "P(detect)" in out
    assert prefix.with_suffix(".md").read_text() in out
    assert prefix.with_suffix(".png").read_bytes()[:4] == b"\x89PNG"
    assert main(["sweep", str(sweep_file), "--out", str(prefix), "--backend", "dask",
                 "--no-plot"]) == 0  # nothing left to run: no backend needed
    assert "all 4 runs already in" in capsys.readouterr().err


def test_dask_backend_gives_the_process_backends_results(sweep_file: Path,
                                                          tmp_path: Path) -> None:
    pytest.importorskip("distributed")
    sweep = load_sweep(sweep_file)
    run_sweep(sweep, tmp_path / "p.jsonl", max_workers=2)
    run_sweep(sweep, tmp_path / "d.jsonl", max_workers=2, backend="dask")
    assert lines(tmp_path / "d.jsonl") == lines(tmp_path / "p.jsonl")


def test_dask_backend_without_dask_is_a_clear_error(sweep_file: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str],
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # as if not installed
    assert main(["sweep", str(sweep_file), "--out", str(tmp_path / "d"), "--backend", "dask",
                 "--no-plot"]) == 2
    assert "the dask backend needs dask.distributed" in capsys.readouterr().err


@pytest.mark.parametrize(("edit", "message"), [
    (("runs: 2", "runs: 0"), "tiny.yaml:4: runs: must be an integer >= 1"),
    (("base: paper-1", "base: paper-9"), "tiny.yaml:2: base: no such file"),
    (("  fault.kind: [ZERO_VOLT, BIAS]", "  fault.kind: [ZERO_VOLT, MELTED]"),
     "tiny.yaml:11: axes: grid point 1 (fault.kind='MELTED') is not a valid scenario"),
    (("  fault.at.offset: {uniform: [0.0, 0.5]}", "  fault.at.offset: {normal: 1}"),
     "tiny.yaml:12: axes.fault.at.offset: expected {uniform"),
    (("seed: 77", "seed: 77\nrun: 3"), "tiny.yaml:6: run: unknown key"),
])
def test_bad_sweep_files_name_the_key_and_the_line(sweep_file: Path, edit, message) -> None:
    sweep_file.write_text(SWEEP.replace(*edit))
    with pytest.raises(ConfigError) as exc:
        load_sweep(sweep_file)
    assert message in str(exc.value)


def test_a_results_file_of_another_sweep_is_refused(sweep_file: Path, tmp_path: Path) -> None:
    results = tmp_path / "r.jsonl"
    results.write_text(json.dumps({"index": 0, "sweep": "somethingelse"}) + "\n")
    with pytest.raises(ConfigError, match="different sweep"):
        run_sweep(load_sweep(sweep_file), results, max_workers=1)


def test_results_do_not_depend_on_the_number_of_jobs(sweep_file: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    serial, pooled = tmp_path / "j1" / "t", tmp_path / "j2" / "t"
    assert main(["sweep", str(sweep_file), "--out", str(serial), "--jobs", "1",
                 "--no-plot"]) == 0
    table1 = capsys.readouterr().out
    assert main(["sweep", str(sweep_file), "--out", str(pooled), "-j", "2", "--no-plot",
                 "--quiet"]) == 0
    table2 = capsys.readouterr().out
    a, b = lines(serial.with_suffix(".jsonl")), lines(pooled.with_suffix(".jsonl"))
    assert sorted(a) == [0, 1, 2, 3] and a == b
    assert table1.replace(str(serial), "") == table2.replace(str(pooled), "")
    assert serial.with_suffix(".md").read_text() == pooled.with_suffix(".md").read_text()


@pytest.mark.parametrize("jobs", ["0", "-2", "two"])
def test_bad_jobs_is_a_usage_error(sweep_file: Path, jobs: str,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["sweep", str(sweep_file), "--jobs", jobs])
    assert exc.value.code == 2
    assert "--jobs" in capsys.readouterr().err


def test_one_job_writes_each_run_before_the_next_starts(sweep_file: Path, tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    # a killed sweep keeps every finished run: with one job too (no pool), each record is in
    # the file before the next run begins
    import sva.sim.sweep as sweep_mod

    results = tmp_path / "r.jsonl"
    seen: list[int] = []
    real = sweep_mod.run_one

    def run_one(task: tuple[str, int, str, bool]) -> dict:
        seen.append(len(results.read_text().splitlines()) if results.exists() else 0)
        return real(task)

    monkeypatch.setattr(sweep_mod, "run_one", run_one)
    sweep = load_sweep(sweep_file)
    run_sweep(sweep, results, max_workers=1)
    assert sweep.total > 1 and seen == list(range(sweep.total))
