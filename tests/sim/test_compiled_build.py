"""The optional compiled build (``SVA_MYPYC=1``, scripts/build_fast.sh) gives the same numbers as
the pure-Python package, and nothing compiled can shadow the sources.

The comparison needs a compiled venv: ``SVA_FAST_VENV=.venv-fast`` (made by
``scripts/build_fast.sh``); without it that test is skipped, with the reason. It runs the golden
scenario (tests/sim/test_golden_report.py) with that venv's python from an empty directory, so
the installed, compiled ``sva`` is the one imported, and compares report and trace with the
golden file exactly. The suite itself always runs the sources.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest
import tomllib

from sva.sim.runner import Trace

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = ROOT / "tests" / "sim" / "golden" / "short-report.json"  # test_golden_report's
MODULES = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))[
    "tool"]["sva"]["mypyc-modules"]

#: In the venv's python: the golden scenario's result, as test_golden_report.result() makes it,
#: and where sva.plant.model came from. The trace's fields are named by the caller: a compiled
#: class has no ``__slots__`` to list them (result() itself reads it).
RUN = r"""
import json, runpy, sys
import sva.plant.model
from sva.sim.runner import run_scenario
from sva.sim.scenario import scenario_from_text
g = runpy.run_path(sys.argv[1])  # SCENARIO and TIMING only: its result() reads __slots__
r = run_scenario(scenario_from_text(g["SCENARIO"], "<golden>"))
report = {k: v for k, v in r.report.items() if k not in g["TIMING"]}
trace = {name: getattr(r.trace, name)[::5] for name in sys.argv[2:]}
print(json.dumps({"model_file": sva.plant.model.__file__,
                  "result": json.loads(json.dumps({"report": report, "trace": trace}))}))
"""


def _script(name: str) -> ModuleType:
    """scripts/NAME.py as a module. scripts/ is on sys.path while it runs, as it is for
    ``python scripts/NAME.py``: its sibling imports (``_benchutil``) resolve."""
    scripts = str(ROOT / "scripts")
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, scripts)
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(scripts)
    return module


def test_the_compiled_modules_are_files_of_the_package() -> None:
    assert len(MODULES) == len(set(MODULES)) >= 18
    missing = [m for m in MODULES if not (ROOT / "src" / m).is_file()]
    assert not missing, f"[tool.sva] mypyc-modules names no such file: {missing}"
    # bench_sim --mypyc measures the same list the build compiles
    assert list(_script("bench_sim").MYPYC_MODULES) == MODULES


def test_no_compiled_module_in_the_source_tree() -> None:
    # An extension module next to its .py is imported instead of it: an in-place build
    # (build_ext --inplace, mypyc run in src/) would shadow every later edit of the source.
    found = [str(p.relative_to(ROOT)) for ext in ("*.so", "*.pyd") for p in
             (ROOT / "src").rglob(ext)]
    assert not found, f"compiled modules in src/ shadow their sources: {found}"


def test_the_backend_adds_mypy_only_to_a_compiled_build(monkeypatch: pytest.MonkeyPatch
                                                        ) -> None:
    pytest.importorskip("setuptools.build_meta", reason="the backend wraps setuptools'")
    monkeypatch.syspath_prepend(str(ROOT / "_build_backend"))
    import sva_backend

    monkeypatch.delenv("SVA_MYPYC", raising=False)
    assert not sva_backend.compiling()
    sva_backend._no_compiled_editable()  # an editable install without it is fine
    monkeypatch.setenv("SVA_MYPYC", "1")
    assert sva_backend.compiling()
    requires = sva_backend.settings()["mypyc-requires"]
    assert requires[0].startswith("mypy==")
    # the typed libraries the compiled node calls, exactly as the package depends on them
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    assert set(requires[1:]) <= set(project["dependencies"]) and len(requires) == 3
    with pytest.raises(SystemExit, match="not an editable one"):
        sva_backend._no_compiled_editable()
    monkeypatch.setenv("SVA_MYPYC", "yes")
    with pytest.raises(SystemExit, match="SVA_MYPYC='yes'"):
        sva_backend.compiling()


def _fast_python() -> Path:
    venv = os.environ.get("SVA_FAST_VENV")
    if not venv:
        pytest.skip("SVA_FAST_VENV is not set: no compiled build to compare "
                    "(scripts/build_fast.sh makes one, then SVA_FAST_VENV=.venv-fast)")
    python = Path(venv).absolute() / "bin" / "python"  # not resolved: a venv's symlink
    assert python.exists(), f"SVA_FAST_VENV={venv}: no {python} (scripts/build_fast.sh {venv})"
    return python


def _refuse_a_stale_build(python: Path, package: Path) -> None:
    """Fails unless ``package`` (the venv's installed ``sva``) is a build of these sources:
    an older build would compare another code's numbers or frames."""
    stale = _script("bench_sim").stale_files(package)
    assert not stale, f"{python}'s sva is not this tree's ({stale[:3]}): rerun build_fast.sh"


def test_a_build_of_other_sources_is_refused(tmp_path: Path) -> None:
    # what both compiled-build tests check first, on a copy of the package (no build needed)
    package = tmp_path / "sva"
    shutil.copytree(ROOT / "src" / "sva", package, ignore=shutil.ignore_patterns("__pycache__"))
    _refuse_a_stale_build(Path("python"), package)  # these sources: accepted
    with (package / "node" / "pdo.py").open("a", encoding="utf-8") as f:
        f.write("# an older or newer version\n")
    (package / "plant" / "model.py").unlink()
    with pytest.raises(AssertionError, match=r"\['node/pdo.py', 'plant/model.py'\]"):
        _refuse_a_stale_build(Path("python"), package)


def test_the_compiled_build_gives_the_golden_numbers(tmp_path: Path) -> None:
    python = _fast_python()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    golden = json.loads(GOLDEN.read_text(encoding="utf-8"))
    assert list(golden["trace"]) == list(Trace.__slots__)  # the pure class: every field
    out = subprocess.run([str(python), "-c", RUN, str(ROOT / "tests/sim/test_golden_report.py"),
                          *golden["trace"]], cwd=tmp_path, env=env, capture_output=True,
                         text=True, check=False, timeout=600, stdin=subprocess.DEVNULL)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    model = Path(got["model_file"])
    assert model.suffix == ".so", f"{python}: sva.plant.model is {model}, not compiled"
    _refuse_a_stale_build(python, model.parents[1])
    now = got["result"]
    assert now["report"].keys() == golden["report"].keys()
    for key in golden["report"]:
        assert now["report"][key] == golden["report"][key], key
    for name, values in golden["trace"].items():
        assert now["trace"][name] == values, name
    assert len(now["trace"]["t"]) == 121 and sys.executable != str(python)


def _field_frames(python: Path, src: str, cwd: Path, env: dict[str, str]) -> dict[str, object]:
    """A node set's frames over 300 periods on a fake clock (bench_field's split: every node
    opening, default TPDOs), as a count and a digest of identifiers and data."""
    out = subprocess.run([str(python), str(ROOT / "scripts" / "bench_field.py"), "--src", src,
                          "--split-one", "3", "--split", "300"], cwd=cwd, env=env,
                         capture_output=True, text=True, check=False, timeout=600,
                         stdin=subprocess.DEVNULL)
    assert out.returncode == 0, out.stderr
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def test_compiled_nodes_send_the_frames_the_pure_nodes_send(tmp_path: Path) -> None:
    # The node's per-period path (publish, object store, codecs, TPDO checks, timers) is in
    # the compiled list too: three nodes of a set must put the same frames on the bus.
    python = _fast_python()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    check = "import sva.node.pdo as m; print(m.__file__)"
    where = subprocess.run([str(python), "-c", check], cwd=tmp_path, env=env, check=True,
                           capture_output=True, text=True, timeout=60).stdout.strip()
    assert where.endswith(".so"), f"{python}: sva.node.pdo is {where}, not compiled"
    _refuse_a_stale_build(python, Path(where).parents[1])
    compiled = _field_frames(python, "installed", tmp_path, env)
    pure = _field_frames(Path(sys.executable), str(ROOT / "src"), tmp_path, env)
    assert compiled["frames"] == pure["frames"] > 200  # boot-ups, heartbeats, TPDOs
    assert compiled["digest"] == pure["digest"]
