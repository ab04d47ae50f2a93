"""The EDS (CiA 306) of the device, shipped inside this package as ``data/sva.eds``.

The file lives in the package so that every kind of install carries it (wheel, sdist,
editable, the Docker image); the repository's top-level ``eds/sva.eds`` is a relative symlink
to it, for people and tools that look for the EDS there.
"""

from __future__ import annotations

import atexit
import functools
from contextlib import ExitStack
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # importlib.resources.abc is 3.11+; only the annotation needs it
    from importlib.resources.abc import Traversable

_PACKAGE = "sva.profile"


def eds_path() -> Path:
    """A file-system path of the device's EDS, valid for the lifetime of the process.

    Installed as files (a wheel, an editable install, the source tree) this is the file in
    the package itself. From a zip (zipimport, a zipapp) the file has no path of its own:
    :func:`importlib.resources.as_file` extracts it to a temporary file, which is kept until
    the interpreter exits (a path handed out here must not vanish while canopen reads it).

    :raises FileNotFoundError: the package was installed without its EDS (the CLIs report
        this as a usage error; the callers' ``--eds``/``SVA_EDS`` still work).
    """
    ref = _resource()
    if not ref.is_file():
        raise FileNotFoundError(
            f"the EDS is missing from the installed package ({ref}): reinstall sva-twin, "
            "or pass --eds FILE or set SVA_EDS")
    if isinstance(ref, Path):
        return ref
    return _extracted()


@functools.cache
def _extracted() -> Path:
    stack = ExitStack()
    atexit.register(stack.close)  # removes the temporary copy at exit
    return stack.enter_context(resources.as_file(_resource()))


def _resource() -> Traversable:
    """``sva/profile/data/sva.eds`` (that is where a wheel has it)."""
    return resources.files(_PACKAGE) / "data" / "sva.eds"
