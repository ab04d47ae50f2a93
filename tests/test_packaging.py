"""Packaging: the EDS ships inside the package (found with importlib.resources, also from a zip),
the repository's eds/sva.eds is the same file, and a wheel built from the tree carries the EDS
and the built-in scenarios.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from email.parser import Parser
from pathlib import Path

import pytest

from sva.node.od import default_eds_path, load_object_dictionary
from sva.profile import eds_path
from sva.sim.scenario import BUILTIN

ROOT = Path(__file__).resolve().parents[1]
PACKAGED_EDS = ROOT / "src" / "sva" / "profile" / "data" / "sva.eds"
#: What the wheel must carry for the console scripts to work from any directory.
WHEEL_DATA = {"sva/profile/data/sva.eds"} | {f"sva/data/scenarios/{n}.yaml" for n in BUILTIN}


def test_top_level_eds_is_a_relative_symlink_to_the_packaged_file() -> None:
    link = ROOT / "eds" / "sva.eds"
    # Relative, so it survives moving the checkout (and the Docker image's /app copy of it).
    assert link.is_symlink() and not Path(os.readlink(link)).is_absolute()
    assert link.resolve() == PACKAGED_EDS.resolve() and PACKAGED_EDS.is_file()
    assert not PACKAGED_EDS.is_symlink()  # the real file is the one setuptools packages


def test_eds_path_is_the_packaged_eds(monkeypatch: pytest.MonkeyPatch) -> None:
    path = eds_path()
    assert path.name == "sva.eds" and path.parent.name == "data"
    assert path.read_bytes() == PACKAGED_EDS.read_bytes()
    monkeypatch.delenv("SVA_EDS", raising=False)
    assert default_eds_path() == path
    assert load_object_dictionary(path).has_index(0x1000)


def test_sva_eds_overrides(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    other = tmp_path / "site.eds"
    monkeypatch.setenv("SVA_EDS", str(other))
    assert default_eds_path() == other


def test_missing_packaged_eds_is_a_file_not_found_error(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    # The CLIs catch FileNotFoundError from default_eds_path() and report a usage error.
    import sva.profile.eds as eds_module

    monkeypatch.setattr(eds_module, "_resource", lambda: tmp_path / "absent.eds")
    with pytest.raises(FileNotFoundError, match="--eds FILE or set SVA_EDS"):
        eds_path()


def test_eds_path_from_a_zip_is_extracted_for_the_process_lifetime(tmp_path: Path) -> None:
    # A zipped package has no file paths; the extracted copy must exist while the process
    # runs and be removed when it exits.
    archive = tmp_path / "sva.zip"
    src = ROOT / "src"
    with zipfile.ZipFile(archive, "w") as zf:
        for file in sorted((src / "sva" / "profile").rglob("*")):
            if file.is_file() and "__pycache__" not in file.parts:
                zf.write(file, file.relative_to(src).as_posix())
        zf.write(src / "sva" / "__init__.py", "sva/__init__.py")
    code = (
        "import gc, sys, sva.profile as p\n"
        "assert p.__file__.startswith(sys.argv[1]), p.__file__\n"
        "path = p.eds_path(); gc.collect()\n"
        "assert path.is_file() and path == p.eds_path()\n"
        "print(path); print(len(path.read_bytes()))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(archive)}
    proc = subprocess.run([sys.executable, "-c", code, str(archive)], env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    path, size = proc.stdout.split()
    assert int(size) == PACKAGED_EDS.stat().st_size
    assert not Path(path).exists()  # removed at exit


def _copy_tree(dest: Path) -> Path:
    """The source tree without build output (a stale build/ would leak into the wheel)."""
    ignore = shutil.ignore_patterns(".git", ".venv*", "build", "dist", "*.egg-info",
                                    "__pycache__", ".*_cache", "vm-out", "out", "tests", "docs")
    return Path(shutil.copytree(ROOT, dest, symlinks=True, ignore=ignore))


def test_wheel_built_from_the_tree_carries_the_eds_and_scenarios(tmp_path: Path) -> None:
    tree = _copy_tree(tmp_path / "tree")
    out = tmp_path / "wheel"
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(out), str(tree)],
        capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (wheel,) = out.glob("sva_twin-*.whl")
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        assert names >= WHEEL_DATA, WHEEL_DATA - names
        assert zf.read("sva/profile/data/sva.eds") == PACKAGED_EDS.read_bytes()
        (metadata,) = [n for n in names if n.endswith(".dist-info/METADATA")]
        requires = Parser().parsestr(zf.read(metadata).decode()).get_all("Requires-Dist") or []
    # The device does not need matplotlib: only the "plot" extra (and "dev") pulls it in.
    plain = [r for r in requires if "extra ==" not in r]
    assert plain and not [r for r in plain if r.startswith("matplotlib")], plain
    assert any(r.startswith("matplotlib") and 'extra == "plot"' in r for r in requires), requires
    # The hub builds on python-can-remote internals: it must stay bounded (see pyproject.toml).
    (remote,) = [r for r in plain if r.startswith("python-can-remote")]
    assert "<" in remote, remote
