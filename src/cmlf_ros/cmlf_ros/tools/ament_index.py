"""The ament resource index, read as ``ros2 run`` reads it (stdlib only).

A package is found through ``<prefix>/share/ament_index/resource_index/packages/<pkg>`` for
each prefix on AMENT_PREFIX_PATH (first match wins); its executables are the executable files
in ``<prefix>/lib/<pkg>/``. Shared by the pipeline's executable lookup and the ``ros2`` shim
(tools/ros2_shim.py), which therefore follow the same rule.
"""
from __future__ import annotations

import os
from pathlib import Path

__all__ = ["all_packages", "executables", "package_prefix", "prefixes"]


def prefixes() -> list[Path]:
    """The prefixes on AMENT_PREFIX_PATH, in order."""
    return [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]


def package_prefix(package: str) -> Path | None:
    """The first prefix whose index has `package`; None if none has."""
    for prefix in prefixes():
        if (prefix / "share" / "ament_index" / "resource_index" / "packages" / package).is_file():
            return prefix
    return None


def all_packages() -> dict[str, Path]:
    """Every indexed package and the first prefix that has it."""
    found: dict[str, Path] = {}
    for prefix in prefixes():
        index = prefix / "share" / "ament_index" / "resource_index" / "packages"
        if index.is_dir():
            for entry in sorted(index.iterdir()):
                found.setdefault(entry.name, prefix)
    return found


def executables(package: str, prefix: Path) -> list[str]:
    """The executable files in ``<prefix>/lib/<package>/``, sorted."""
    lib = prefix / "lib" / package
    if not lib.is_dir():
        return []
    return sorted(p.name for p in lib.iterdir() if p.is_file() and os.access(p, os.X_OK))
