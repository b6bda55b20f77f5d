"""PEP 517 backend of bppo's sdist: maturin's, with the pinned libmujoco to link against.

mujoco-rs links through ``MUJOCO_DYNAMIC_LINK_DIR``, a directory holding ``libmujoco.so``; a
checkout has ``.mujoco/lib`` for that (``cargo xtask setup``), an unpacked sdist has nothing. So
this backend points it at the ``mujoco`` wheel of the build environment (a build requirement), the
same file the extension loads at run time through its ``$ORIGIN/../mujoco`` rpath.
"""

from __future__ import annotations

import importlib.util
import os
import tempfile

from maturin import *  # noqa: F401,F403  (the hooks this module does not change)
from maturin import build_editable as _maturin_build_editable
from maturin import build_wheel as _maturin_build_wheel

LIBMUJOCO = "libmujoco.so.3.17.0"


def _link_dir() -> None:
    if os.environ.get("MUJOCO_DYNAMIC_LINK_DIR"):
        return
    spec = importlib.util.find_spec("mujoco")
    locations = list(spec.submodule_search_locations or []) if spec is not None else []
    library = os.path.join(locations[0], LIBMUJOCO) if locations else ""
    if not os.path.isfile(library):
        raise RuntimeError(f"the build environment has no {LIBMUJOCO} (mujoco==3.17.0 is a build requirement)")
    link_dir = tempfile.mkdtemp(prefix="bppo-libmujoco-")
    os.symlink(library, os.path.join(link_dir, "libmujoco.so"))
    os.environ["MUJOCO_DYNAMIC_LINK_DIR"] = link_dir


def build_wheel(wheel_directory, config_settings=None, metadata_directory=None):
    _link_dir()
    return _maturin_build_wheel(wheel_directory, config_settings, metadata_directory)


def build_editable(wheel_directory, config_settings=None, metadata_directory=None):
    _link_dir()
    return _maturin_build_editable(wheel_directory, config_settings, metadata_directory)
