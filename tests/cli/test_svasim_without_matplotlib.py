"""svasim without matplotlib (the optional extra "plot"): --plot is one clear error line and a
non-zero exit before any simulation; everything else works and never imports matplotlib.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from sva.cli.svasim import main

SHORT = "name: short\nduration: 5\ncycle: {start: 1, open_dwell: 1, close_dwell: 1, count: 1}\n"
HINT = "pip install 'sva-twin[plot]'"
# Run svasim in a fresh interpreter in which `import matplotlib` fails as if it were not
# installed (a meta-path finder that raises ModuleNotFoundError), and record into $TRIED
# every attempt to import it.
BLOCKED = """
import os, sys

class NoMatplotlib:
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] == "matplotlib":
            with open(os.environ["TRIED"], "a") as f:
                f.write(name + "\\n")
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None

sys.meta_path.insert(0, NoMatplotlib())
from sva.cli.svasim import main
sys.exit(main(sys.argv[1:]))
"""


def _svasim(*args: str, cwd: Path) -> tuple[subprocess.CompletedProcess[str], list[str]]:
    """svasim's result and the matplotlib modules it tried to import."""
    src = str(Path(__file__).resolve().parents[2] / "src")
    tried = cwd / "tried.txt"
    tried.write_text("")
    env = {**os.environ, "TRIED": str(tried),
           "PYTHONPATH": os.pathsep.join([src, os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-c", BLOCKED, *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)
    return proc, tried.read_text().split()


def test_plot_without_matplotlib_is_one_clear_line(tmp_path: Path) -> None:
    (tmp_path / "short.yaml").write_text(SHORT)
    proc, tried = _svasim("run", "short.yaml", "--plot", "out.png", "--report", "r.json",
                          cwd=tmp_path)
    assert tried == ["matplotlib"]  # the blocker was in force
    assert proc.returncode == 1
    assert proc.stderr.splitlines() == [
        f"svasim: error: --plot: plotting needs matplotlib, which is not installed: {HINT}"]
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    # Refused before the run: nothing was simulated or written.
    assert not (tmp_path / "out.png").exists() and not (tmp_path / "r.json").exists()


def test_the_rest_of_svasim_works_without_matplotlib(tmp_path: Path) -> None:
    (tmp_path / "short.yaml").write_text(SHORT)
    proc, tried = _svasim("run", "short.yaml", "--report", "r.json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "scenario short" in proc.stdout and (tmp_path / "r.json").is_file()
    assert tried == []  # plotting is imported lazily: nothing else asks for matplotlib
    proc, tried = _svasim("list", cwd=tmp_path)
    assert proc.returncode == 0 and "paper-1" in proc.stdout, proc.stderr
    assert tried == []


def test_plot_check_in_process(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    sc = tmp_path / "short.yaml"
    sc.write_text(SHORT)
    assert main(["run", str(sc), "--plot", str(tmp_path / "p.png")]) == 1
    captured = capsys.readouterr()
    assert HINT in captured.err and captured.out == ""
