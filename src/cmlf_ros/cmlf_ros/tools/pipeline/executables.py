"""Finding an executable as ``ros2 run`` does (:mod:`cmlf_ros.tools.ament_index`, shared with
the ros2 shim), or in the source tree's setup.py when the package is not installed."""
from __future__ import annotations

import os
import re
import sys
from pathlib import Path

from ..ament_index import package_prefix
from .errors import ConfigError

__all__ = ["resolve_executable", "source_entry_point"]

REPO = Path(__file__).resolve().parents[5]


def source_entry_point(package: str, executable: str) -> str | None:
    """'module:function' of a console script in the source tree's src/<package>/setup.py."""
    setup_py = REPO / "src" / package / "setup.py"
    if not setup_py.is_file():
        return None
    pat = re.compile(r"""["']\s*%s\s*=\s*([\w.]+:\w+)\s*["']""" % re.escape(executable))
    m = pat.search(setup_py.read_text())
    return m.group(1) if m else None


def resolve_executable(package: str, executable: str) -> list[str]:
    """The command that runs `executable` of `package`: ``<prefix>/lib/<package>/<exe>`` by the
    ament index (as ``ros2 run`` finds it), else the console script of the source tree."""
    prefix = package_prefix(package)
    if prefix is not None:
        exe = prefix / "lib" / package / executable
        if exe.is_file() and os.access(exe, os.X_OK):
            return [str(exe)]
    ep = source_entry_point(package, executable)
    if ep is not None:
        module, func = ep.split(":")
        src = str(REPO / "src" / package)
        code = (f"import sys; sys.path.insert(0, {src!r}); from {module} import {func}; "
                f"sys.argv[0] = {executable!r}; sys.exit({func}())")
        return [sys.executable, "-c", code]
    raise ConfigError(f"executable '{executable}' of package '{package}' not found "
                      "(not in the ament index on AMENT_PREFIX_PATH, not in the source tree's setup.py)")
