"""`ros2 run` / `ros2 pkg executables` resolve executables through the ament index."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path


REPO = Path(__file__).resolve().parents[1]
SHIM = REPO / "tools" / "ros2_shim.py"
# the workspace's ros2 (the shim, or a real ros2cli); missing means a broken install: the tests fail
ROS2 = shutil.which("ros2") or "ros2"


def make_prefix(root: Path, package: str, exes: dict[str, str]) -> Path:
    """A minimal installed ament prefix: index marker + lib/<pkg>/<exe> scripts."""
    (root / "share" / "ament_index" / "resource_index" / "packages").mkdir(parents=True)
    (root / "share" / "ament_index" / "resource_index" / "packages" / package).write_text("")
    lib = root / "lib" / package
    lib.mkdir(parents=True)
    for name, body in exes.items():
        (lib / name).write_text(body)
        (lib / name).chmod(0o755)
    (lib / "not_executable.txt").write_text("data")
    return root


def run(args: list[str], prefix_path: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, AMENT_PREFIX_PATH=prefix_path)
    return subprocess.run([ROS2, *args], capture_output=True, text=True, env=env, timeout=60)


def test_run_executes_installed_executable_with_arguments(tmp_path):
    prefix = make_prefix(tmp_path / "ws", "demo_pkg", {"talker": "#!/bin/sh\necho talked \"$@\"\nexit 3\n"})
    out = run(["run", "demo_pkg", "talker", "--count", "2"], f"{prefix}:{os.environ.get('AMENT_PREFIX_PATH', '')}")
    assert out.stdout.strip() == "talked --count 2"
    assert out.returncode == 3  # the executable's own exit status comes through


def test_first_prefix_on_ament_prefix_path_wins(tmp_path):
    a = make_prefix(tmp_path / "a", "demo_pkg", {"talker": "#!/bin/sh\necho from-a\n"})
    b = make_prefix(tmp_path / "b", "demo_pkg", {"talker": "#!/bin/sh\necho from-b\n"})
    assert run(["run", "demo_pkg", "talker"], f"{a}:{b}").stdout.strip() == "from-a"
    assert run(["run", "demo_pkg", "talker"], f"{b}:{a}").stdout.strip() == "from-b"


def test_pkg_executables_lists_only_executable_files(tmp_path):
    prefix = make_prefix(tmp_path / "ws", "demo_pkg", {"talker": "#!/bin/sh\n", "listener": "#!/bin/sh\n"})
    out = run(["pkg", "executables", "demo_pkg"], str(prefix))
    assert out.returncode == 0
    assert out.stdout.splitlines() == ["demo_pkg listener", "demo_pkg talker"]


def test_missing_package_and_executable_fail_like_ros2cli(tmp_path):
    prefix = make_prefix(tmp_path / "ws", "demo_pkg", {"talker": "#!/bin/sh\n"})
    out = run(["run", "no_such_pkg", "talker"], str(prefix))
    assert out.returncode != 0 and "Package 'no_such_pkg' not found" in out.stderr
    out = run(["run", "demo_pkg", "nope"], str(prefix))
    assert out.returncode != 0
    assert "No executable found" in out.stderr and "talker" in out.stderr


def test_installed_cmlf_ros_executables_are_found():
    out = subprocess.run([ROS2, "pkg", "executables", "cmlf_ros"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    exes = {line.split()[1] for line in out.stdout.splitlines()}
    assert {"filter_node", "superquadric_node", "mask_projector_node", "tactile_restructurer_node",
            "replay", "record", "pipeline", "simulate"} <= exes, out.stdout
    run_out = subprocess.run([ROS2, "run", "cmlf_ros", "simulate", "--list-objects"], capture_output=True,
                             text=True, timeout=120)
    assert run_out.returncode == 0, run_out.stderr
    assert "cylinder_h120_t0" in run_out.stdout and "surprise_5" in run_out.stdout


def test_shim_help_says_it_is_a_shim():
    out = subprocess.run([sys.executable, str(SHIM), "--help"], capture_output=True, text=True, timeout=60)
    assert "cmlf's minimal ros2 shim" in out.stdout
    assert "ros2 run" in out.stdout and "not ros2cli" in out.stdout.lower()
