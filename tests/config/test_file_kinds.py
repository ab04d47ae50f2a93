"""svasim validate: the kind of file told by its keys, ``--kind``, and the hint when a file
of one kind is checked as another."""

from __future__ import annotations

from pathlib import Path

import pytest

from sva.cli.filekinds import KINDS, detect_kind, validate_file
from sva.cli.svasim import main
from sva.config.loader import ConfigError

ROOT = Path(__file__).resolve().parents[2]
ACTUATOR = "controller:\n  max_speed_rpm: 2000\nplant:\n  load: {coulomb: 100}\n"
SCENARIO = "duration: 10\ncycle: {count: 1}\n"


@pytest.mark.parametrize(("text", "kind"), [
    (ACTUATOR, "actuator"),
    (SCENARIO, "scenario"),
    ("seed: 3\n", None),  # a key of the actuator and of a sweep: not enough to tell
    ("name: x\nduration: 3\n", None),  # a scenario's and a sweep's
    ("base: paper-1\nruns: 2\naxes: {fault.value: [1, 2]}\n", "sweep"),
    ("controler: {}\nplant: {}\n", "actuator"),  # a misspelt key: the others still tell
    ("- 1\n- 2\n", None),
])
def test_detect_kind(text: str, kind: str | None) -> None:
    found = detect_kind(text)
    assert (found.name if found else None) == kind


def test_validate_says_which_kind_it_checked(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    act, sc = tmp_path / "act.yaml", tmp_path / "sc.yaml"
    act.write_text(ACTUATOR)
    sc.write_text(SCENARIO)
    assert main(["validate", str(act)]) == 0
    assert capsys.readouterr().out == f"{act}: valid actuator configuration\n"
    assert main(["validate", str(sc)]) == 0
    assert capsys.readouterr().out == f"{sc}: valid scenario\n"
    sweep = ROOT / "examples" / "sweep-drift.yaml"
    assert main(["validate", str(sweep)]) == 0
    assert capsys.readouterr().out == f"{sweep}: valid sweep\n"


def test_the_wrong_kind_is_named_with_its_tool(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    act = tmp_path / "act.yaml"
    act.write_text(ACTUATOR)
    assert main(["validate", str(act), "--kind", "scenario"]) == 2
    err = capsys.readouterr().err
    assert (f"svasim: error: {act}: this looks like an actuator configuration; --kind scenario "
            "expects a scenario (use --kind actuator, or svasim run SCENARIO --config FILE, "
            "svanode --config FILE)") in err
    assert "controller: unknown key" in err  # what the scenario check found, still shown


def test_a_bad_value_is_reported_as_the_kind_it_looks_like(tmp_path: Path) -> None:
    act = tmp_path / "act.yaml"
    act.write_text("controller:\n  max_speed_rpm: 99999\n")
    with pytest.raises(ConfigError) as info:
        validate_file(act)
    assert str(info.value).startswith(f"{act}:2: controller: max_speed_rpm must be in "
                                      "100..3000 rpm")


def test_an_unreadable_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        validate_file(tmp_path / "missing.yaml")


def test_every_kind_has_a_reader() -> None:
    assert set(KINDS) == {"scenario", "actuator", "sweep"}
    assert all(k.readers and k.label.startswith(("a ", "an ")) for k in KINDS.values())
