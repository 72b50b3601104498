"""cmlf-ros2-shim: a minimal `ros2` for machines without ros2cli (PyPI-wheel ROS 2).

Implements only ``ros2 run`` and ``ros2 pkg executables|prefix|list`` by the same
rule as ros2cli: a package is found through the ament resource index
(``<prefix>/share/ament_index/resource_index/packages/<pkg>`` for each prefix on
AMENT_PREFIX_PATH, first match wins) and its executables are the executable files
in ``<prefix>/lib/<pkg>/``. Where a real ROS 2 install provides ros2cli, that one
is used instead (tools/bootstrap.sh installs this shim only when none exists).
"""
from __future__ import annotations

import os
import shlex
import sys
from pathlib import Path

# The lookup rule lives in the package (cmlf_ros.tools.ament_index, also what the pipeline uses);
# it needs only the standard library, so the source tree's copy serves before any build.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src" / "cmlf_ros"))
from cmlf_ros.tools.ament_index import all_packages, executables, package_prefix

HELP = """usage: ros2 <command> ...

This is cmlf's minimal ros2 shim, NOT ros2cli: no ros2cli exists on this machine
(ROS 2 from PyPI wheels). It implements only:
  ros2 run [--prefix PREFIX] <package> <executable> [args ...]
  ros2 pkg executables [<package>]
  ros2 pkg prefix <package>
  ros2 pkg list
Packages are looked up in the ament index on AMENT_PREFIX_PATH, like ros2cli.
With a full ROS 2 Jazzy install, the real ros2 command is used instead.
"""


def err(msg: str) -> int:
    print(msg, file=sys.stderr)
    return 1


def cmd_run(args: list[str]) -> int:
    launch_prefix: list[str] = []
    while args and args[0].startswith("--prefix"):
        if args[0] == "--prefix" and len(args) > 1:
            launch_prefix, args = shlex.split(args[1]), args[2:]
        elif args[0].startswith("--prefix="):
            launch_prefix, args = shlex.split(args[0].split("=", 1)[1]), args[1:]
        else:
            return err("ros2 run: error: --prefix needs a value")
    if len(args) < 2:
        return err("usage: ros2 run [--prefix PREFIX] <package> <executable> [args ...]")
    package, exe, rest = args[0], args[1], args[2:]
    prefix = package_prefix(package)
    if prefix is None:
        return err(f"Package '{package}' not found")
    path = prefix / "lib" / package / exe
    if not (path.is_file() and os.access(path, os.X_OK)):
        available = ", ".join(executables(package, prefix)) or "none"
        return err(f"No executable found: '{exe}' in package '{package}' (available: {available})")
    cmd = [*launch_prefix, str(path), *rest]
    sys.stdout.flush()
    os.execvp(cmd[0], cmd)
    return 0  # not reached


def cmd_pkg(args: list[str]) -> int:
    if not args:
        return err("usage: ros2 pkg {executables,prefix,list} ...")
    verb, rest = args[0], args[1:]
    if verb == "list":
        for name in all_packages():
            print(name)
        return 0
    if verb == "prefix":
        if len(rest) != 1:
            return err("usage: ros2 pkg prefix <package>")
        prefix = package_prefix(rest[0])
        if prefix is None:
            return err("Package not found")
        print(prefix)
        return 0
    if verb == "executables":
        if rest:
            prefix = package_prefix(rest[0])
            if prefix is None:
                return err("Package not found")
            pkgs = {rest[0]: prefix}
        else:
            pkgs = all_packages()
        for name, prefix in pkgs.items():
            for exe in executables(name, prefix):
                print(f"{name} {exe}")
        return 0
    return err(f"ros2 pkg: unknown verb '{verb}' (this shim implements executables, prefix, list)")


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "help"):
        print(HELP, end="")
        return 0 if args else 2
    command, rest = args[0], args[1:]
    if command == "run":
        return cmd_run(rest)
    if command == "pkg":
        return cmd_pkg(rest)
    return err(f"ros2: '{command}' is not available: this is cmlf's ros2 shim (see 'ros2 --help'), not ros2cli")


if __name__ == "__main__":
    sys.exit(main())
