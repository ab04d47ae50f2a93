"""The PEP 517 build backend of sva-twin: setuptools' own, plus the opt-in compiled build.

Without ``SVA_MYPYC`` (or with ``SVA_MYPYC=0``) every hook is ``setuptools.build_meta``'s,
unchanged: a pure-Python wheel, no compiler, no mypy. With ``SVA_MYPYC=1``
(``SVA_MYPYC=1 pip install .``, or ``scripts/build_fast.sh``):

* the wheel's build requirements gain ``[tool.sva] mypyc-requires`` from pyproject.toml (mypy,
  which ships mypyc, and the typed libraries the compiled code calls, so that mypyc sees their
  types), so the isolated build environment has them; nothing else ever needs them;
* setup.py compiles ``[tool.sva] mypyc-modules`` to C extensions (it needs a C compiler, checked
  here first so a machine without one gets a clear error, not a compiler trace);
* an editable install is refused: its extensions would sit next to the sources in src/ and
  shadow every later edit of them (Python imports an extension before a .py of the same name).

This is the wrapper setuptools documents for dynamic build requirements
("Dynamic build dependencies and other build_meta tweaks"): hooks not defined here are
setuptools'.
"""

from __future__ import annotations

import os
import shutil
import sys
import sysconfig
from pathlib import Path
from typing import Any

from setuptools import build_meta as _orig
from setuptools.build_meta import *  # noqa: F403  (every hook this module does not override)

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: setuptools vendors tomli for its own pyproject.toml reading
    from setuptools.compat.py310 import tomllib

ENV = "SVA_MYPYC"
PYPROJECT = Path(__file__).resolve().parent.parent / "pyproject.toml"


def compiling() -> bool:
    """Whether this build is the compiled one (``SVA_MYPYC=1``); any value but 0/1 is an error,
    so a typo does not quietly build the other kind of wheel."""
    value = os.environ.get(ENV, "").strip()
    if value not in ("", "0", "1"):
        raise SystemExit(f"sva-twin build: {ENV}={value!r}: use {ENV}=1 for the compiled "
                         "build, or leave it unset (or 0) for the pure-Python one")
    return value == "1"


def settings() -> dict[str, Any]:
    """pyproject.toml's ``[tool.sva]`` (the compiled build's module list and requirements)."""
    with PYPROJECT.open("rb") as f:
        return dict(tomllib.load(f)["tool"]["sva"])


def _check_compiler() -> None:
    cc = (os.environ.get("CC") or sysconfig.get_config_var("CC") or "cc").split()[0]
    if shutil.which(cc) is None:
        raise SystemExit(f"sva-twin build: {ENV}=1 compiles C extensions and needs a C "
                         f"compiler ({cc!r} is not on PATH); unset {ENV} for the pure-Python "
                         "build, which gives the same results")


def get_requires_for_build_wheel(config_settings: Any = None) -> list[str]:
    requires = list(_orig.get_requires_for_build_wheel(config_settings))
    if compiling():
        _check_compiler()
        requires += settings()["mypyc-requires"]
    return requires


def _no_compiled_editable() -> None:
    if compiling():
        raise SystemExit(f"sva-twin build: {ENV}=1 is for a regular install (pip install ., "
                         "or scripts/build_fast.sh into its own venv), not an editable one: "
                         "compiled modules in src/ would shadow every later edit of their "
                         "sources")


def get_requires_for_build_editable(config_settings: Any = None) -> list[str]:
    _no_compiled_editable()
    return list(_orig.get_requires_for_build_editable(config_settings))


def build_editable(wheel_directory: str, config_settings: Any = None,
                   metadata_directory: str | None = None) -> str:
    _no_compiled_editable()
    return str(_orig.build_editable(wheel_directory, config_settings, metadata_directory))
