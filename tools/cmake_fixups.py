"""Rewrite the ROS 2 wheels' build-container Python paths in exported CMake files.

The ros-jazzy-* wheels export CMake targets that point at the build container's
interpreter (/opt/python/cp311-cp311/...). colcon builds of interface packages
fail until those point at this venv's include directory and numpy's headers
(ENVIRONMENT.md, "two build fix-ups"). Idempotent: a second run changes nothing.

Usage: python tools/cmake_fixups.py VENV
"""
from __future__ import annotations

import sys
import sysconfig
from pathlib import Path

import numpy

OLD_INCLUDE = "/opt/python/cp311-cp311/include/python3.11"
OLD_NUMPY = "/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include"


def main(venv: Path) -> int:
    new_include = sysconfig.get_paths()["include"]
    new_numpy = numpy.get_include()
    changed = 0
    for path in (venv / "share").rglob("*.cmake"):
        text = path.read_text(errors="surrogateescape")
        if OLD_INCLUDE not in text and OLD_NUMPY not in text:
            continue
        # numpy first: its old path contains no include-dir prefix, but be explicit
        text = text.replace(OLD_NUMPY, new_numpy).replace(OLD_INCLUDE, new_include)
        path.write_text(text, errors="surrogateescape")
        changed += 1
    print(f"[bootstrap] fixed {changed} CMake export files")
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1])))
