"""Shell completion generated from the tools' parsers: --print-completion on every tool, and
the bash script completing sub-commands, options, choices and files (run in a real bash)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from sva.cli import completion, svahub, svamaster, svanode, svasim

TOOLS = {"svanode": svanode, "svamaster": svamaster, "svahub": svahub, "svasim": svasim}
BASH = shutil.which("bash")


def _script(tool: str, shell: str = "bash") -> str:
    return completion.script(TOOLS[tool].build_parser(), shell)


def _complete(tool: str, line: str, cwd: Path) -> list[str]:
    """COMPREPLY for ``line`` (the word being completed is after the last space)."""
    assert BASH is not None
    words = line.split(" ")
    driver = (f"{_script(tool)}\nCOMP_WORDS=({' '.join(repr(w) for w in words)})\n"
              f"COMP_CWORD={len(words) - 1}\n_sva_complete_{tool}\n"
              'printf "%s\\n" "${COMPREPLY[@]}"\n')
    out = subprocess.run([BASH, "--norc", "--noprofile", "-c", driver], cwd=cwd,
                         capture_output=True, text=True, timeout=20, check=True)
    return sorted(w for w in out.stdout.splitlines() if w)


pytestmark = pytest.mark.skipif(BASH is None, reason="no bash on this machine")


@pytest.mark.parametrize(("tool", "line", "expected"), [
    ("svamaster", "svamaster sd", ["sdo"]),
    ("svamaster", "svamaster sdo ", None),  # checked below: read, write and the options
    ("svamaster", "svamaster --bus hub fault inject --sensor ", ["position", "torque"]),
    ("svamaster", "svamaster status --js", ["--json"]),
    ("svamaster", "svamaster -i socket", ["socketcan", "socketcand"]),
    ("svasim", "svasim validate x.yaml --kind ", ["actuator", "scenario", "sweep"]),
    ("svasim", "svasim --print-completion ", ["bash", "zsh"]),
    ("svanode", "svanode --test", ["--test-mode"]),
    ("svahub", "svahub --max-c", ["--max-clients"]),
])
def test_bash_completes(tool: str, line: str, expected: list[str] | None,
                        tmp_path: Path) -> None:
    got = _complete(tool, line, tmp_path)
    if expected is None:
        assert {"read", "write", "--bus", "--node-id"} <= set(got)
        assert "open" not in got  # the top level's commands are not offered under sdo
    else:
        assert got == expected


def test_bash_completes_file_names_where_a_file_goes(tmp_path: Path) -> None:
    (tmp_path / "actuator.yaml").write_text("seed: 1\n")
    (tmp_path / "another.txt").write_text("")
    assert _complete("svasim", "svasim run paper-1 --config act", tmp_path) == ["actuator.yaml"]
    assert _complete("svasim", "svasim validate a", tmp_path) == ["actuator.yaml", "another.txt"]
    assert _complete("svanode", "svanode --eds an", tmp_path) == ["another.txt"]
    assert _complete("svasim", "svasim list a", tmp_path) == []  # list takes no file


@pytest.mark.parametrize("tool", sorted(TOOLS))
def test_every_tool_prints_its_completion(tool: str) -> None:
    out = subprocess.run([sys.executable, "-m", f"sva.cli.{tool}", "--print-completion", "bash"],
                         capture_output=True, text=True, timeout=60, check=False)
    assert out.returncode == 0 and out.stderr == ""
    assert out.stdout == _script(tool)
    assert out.stdout.rstrip().endswith(f"complete -F _sva_complete_{tool} {tool}")
    if BASH is not None:  # the script is valid bash
        subprocess.run([BASH, "--norc", "-n"], input=out.stdout, text=True, check=True,
                       timeout=20)


def test_zsh_goes_through_bashcompinit() -> None:
    text = _script("svamaster", "zsh")
    assert text.splitlines()[1] == "autoload -U +X bashcompinit && bashcompinit"
    assert text.endswith(_script("svamaster"))
    with pytest.raises(ValueError, match="fish"):
        completion.script(svamaster.build_parser(), "fish")
