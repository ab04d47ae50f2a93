"""Only for the opt-in compiled build (``SVA_MYPYC=1``, see _build_backend/sva_backend.py): all
of the package's configuration is in pyproject.toml, and without SVA_MYPYC this is a bare
``setup()``, the same pure-Python build as without a setup.py.

With SVA_MYPYC=1 the per-period modules (``[tool.sva] mypyc-modules``) are compiled by mypyc
into C extensions that the wheel carries next to their sources. Every compiled build starts from
an empty build directory of its own (build/mypyc-XXXX: C sources, objects, build/lib, removed
at the end): nothing compiled from an older source can be picked up by a later build.
"""

from __future__ import annotations

import atexit
import os
import shutil
import sys
import tempfile
from pathlib import Path

from setuptools import setup

sys.path.insert(0, str(Path(__file__).resolve().parent / "_build_backend"))
from sva_backend import compiling, settings

#: The setup.py commands that build extensions. The others (egg_info and dist_info for the
#: requirements and the metadata, sdist) run without mypyc, which the build environment does not
#: even have when the build requirements are asked for.
BUILDS = {"bdist_wheel", "build", "build_ext", "install"}


def _compiled() -> dict[str, object]:
    from mypyc.build import mypycify  # only in a compiled build's environment

    # relative: setuptools refuses absolute source paths (mypyc's C files)
    Path("build").mkdir(exist_ok=True)
    tmp = os.path.relpath(tempfile.mkdtemp(prefix="mypyc-", dir="build"))
    atexit.register(shutil.rmtree, tmp, ignore_errors=True)
    paths = [f"src/{m}" for m in settings()["mypyc-modules"]]
    version = f"{sys.version_info.major}.{sys.version_info.minor}"
    # mypy reads pyproject's [tool.mypy] (untyped filterpy and scipy); the target is the
    # interpreter that builds (the config's python_version is for the checks), its cache is
    # the temporary directory's. python-can and canopen come with mypyc-requires: their types
    # are seen as in the checks (a build that could not see them would compile their objects
    # as Any, and the checks' warn_unused_ignores stops it on the comments written for them).
    options = [f"--python-version={version}", f"--cache-dir={tmp}/mypy_cache"]
    return {"ext_modules": mypycify([*options, *paths], target_dir=f"{tmp}/c", opt_level="3"),
            "options": {"build": {"build_base": f"{tmp}/build"}}}


setup(**(_compiled() if compiling() and BUILDS & set(sys.argv[1:]) else {}))
