"""The test stand-in of the PapillArray driver's message package, built once per change.

``vendor_env()`` builds test/vendor_ws (colcon, into test/vendor_ws/install, ~15 s) when its
sources changed since the last build, and returns an environment for subprocesses that has
the package on it (its install/setup.bash sourced over this one). The package is kept out of
the main workspace build by test/vendor_ws/COLCON_IGNORE.
"""
from __future__ import annotations

import fcntl
import hashlib
import os
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
WS = REPO / "test" / "vendor_ws"
SRC = REPO / "src" / "cmlf_ros"


def _source_hash() -> str:
    h = hashlib.sha256()
    for f in sorted((WS / "src").rglob("*")):
        if f.is_file():
            h.update(str(f.relative_to(WS)).encode() + f.read_bytes())
    return h.hexdigest()


def build() -> Path:
    """test/vendor_ws/install, built if its sources changed (one build at a time)."""
    stamp = WS / "install" / ".cmlf_source_hash"
    want = _source_hash()
    with open(WS / ".build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if stamp.is_file() and stamp.read_text() == want:
            return WS / "install"
        venv = os.environ.get("VIRTUAL_ENV", str(REPO / ".venv"))
        env = dict(os.environ)
        env["AMENT_PREFIX_PATH"] = venv + os.pathsep + env.get("AMENT_PREFIX_PATH", "")
        env["CMAKE_PREFIX_PATH"] = venv + os.pathsep + env.get("CMAKE_PREFIX_PATH", "")
        r = subprocess.run(["colcon", "--log-base", "log", "build", "--base-paths", "src",
                            "--event-handlers", "console_cohesion-", "status-",
                            "--cmake-args", f"-DPython3_EXECUTABLE={venv}/bin/python", "-DBUILD_TESTING=OFF"],
                           cwd=WS, env=env, capture_output=True, text=True, timeout=600)
        if r.returncode != 0:
            raise RuntimeError(f"building test/vendor_ws failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}")
        stamp.write_text(want)
    return WS / "install"


def vendor_env() -> dict[str, str]:
    """os.environ with papillarray_ros2_v2 sourced and src/cmlf_ros first on PYTHONPATH."""
    install = build()
    out = subprocess.run(["bash", "-c", f". '{install}/setup.bash' && env -0"], capture_output=True,
                         check=True, env=dict(os.environ)).stdout
    env = dict(kv.split("=", 1) for kv in out.decode().split("\0") if "=" in kv)
    env["PYTHONPATH"] = str(SRC) + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONUNBUFFERED"] = "1"
    env["RCUTILS_LOGGING_BUFFERED_STREAM"] = "0"
    return env
