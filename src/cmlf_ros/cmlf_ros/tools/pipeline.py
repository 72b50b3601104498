"""pipeline: start the bag replay and the perception nodes as separate processes from ONE
YAML file - what a launch file would do (the `launch` package is not available here).

    ros2 run cmlf_ros pipeline [--config PIPELINE.yaml] [--bag BAG] [--rate R]
        [--record OUTPUT] [--record-topics T ...] [--no-record] [--disable NAME ...]
        [--grace-period S] [--dry-run]

The YAML (default: share/cmlf_ros/config/pipeline.yaml, or src/cmlf_ros/config in the
source tree) has two top-level sections::

    pipeline:
      grace_period: 3.0          # s the nodes get to flush after the replay ends
      shutdown_timeout: 5.0      # s per step of SIGINT -> SIGTERM -> SIGKILL
      startup_delay: 0.5         # s between starting the nodes and starting the replay
      replay:
        bag: bags/episode_000    # relative paths are relative to the current directory
        rate: 1.0                # 0 = max rate
        wait_for_subscribers: [/tactile/left/state]   # optional, see replay --help
        args: [--delay, "1.0"]   # any further replay options
      record:
        enabled: false
        output: runs/pipeline_bag
        topics: [/object_properties]
        overwrite: true
        args: []
      nodes:                     # started in this order, before the replay
        - name: superquadric_node          # process label, and the ROS node name (__node)
          package: cmlf_ros                # ros2 run <package> <executable>
          executable: superquadric_node
          required: true                   # it dying makes the pipeline fail (default)
          enabled: true
          args: []                         # extra command-line arguments
          remappings: {}                   # {from: to} -> -r from:=to
          # or: command: [python3, my_script.py, --ros-args, --params-file, "{params_file}"]
          #     (used as is; "{params_file}" and "{name}" are substituted)
    parameters:                  # ROS 2 params-file content, passed with --params-file
      /**:                       # to every process (replay and record included)
        ros__parameters:
          use_sim_time: true
      superquadric_node:
        ros__parameters: {...}

Executables are found like ``ros2 run`` does (``<prefix>/lib/<package>/<exe>`` of the
ament index on AMENT_PREFIX_PATH); a package that is not installed is run from the
source tree through the console_scripts of ``src/<package>/setup.py``.

Every line a child prints is prefixed with ``[name]``. Exit codes: 0 the replay
finished and every node shut down after the grace period; 1 a required process (or
the replay) died or failed; 2 configuration error; 130 stopped by SIGINT (Ctrl-C),
143 by SIGTERM - in both cases all children are stopped first (SIGINT to each child's
process group, then SIGTERM, then SIGKILL, ``shutdown_timeout`` apart).
"""
from __future__ import annotations

import argparse
import os
import re
import shlex
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

PACKAGE = "cmlf_ros"
REPO = Path(__file__).resolve().parents[4]
EXIT_OK, EXIT_FAILED, EXIT_CONFIG = 0, 1, 2

_print_lock = threading.Lock()


def say(msg: str) -> None:
    with _print_lock:
        sys.stdout.write(f"[pipeline] {msg}\n")
        sys.stdout.flush()


class ConfigError(Exception):
    pass


# --------------------------------------------------------------------------- config
def default_config() -> Path:
    for prefix in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        f = Path(prefix) / "share" / PACKAGE / "config" / "pipeline.yaml"
        if f.is_file():
            return f
    return REPO / "src" / PACKAGE / "config" / "pipeline.yaml"


@dataclass
class ProcSpec:
    name: str
    command: list[str]
    required: bool = True
    stop_order: int = 0  # lower stops first (the recorder stops last)
    kind: str = "node"  # node | replay | record


def _package_prefix(package: str) -> Path | None:
    for prefix in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        if (Path(prefix) / "share" / "ament_index" / "resource_index" / "packages" / package).is_file():
            return Path(prefix)
    return None


def _source_entry_point(package: str, executable: str) -> str | None:
    """'module:function' of a console script in the source tree's src/<package>/setup.py."""
    setup_py = REPO / "src" / package / "setup.py"
    if not setup_py.is_file():
        return None
    pat = re.compile(r"""["']\s*%s\s*=\s*([\w.]+:\w+)\s*["']""" % re.escape(executable))
    m = pat.search(setup_py.read_text())
    return m.group(1) if m else None


def resolve_executable(package: str, executable: str) -> list[str]:
    prefix = _package_prefix(package)
    if prefix is not None:
        exe = prefix / "lib" / package / executable
        if exe.is_file() and os.access(exe, os.X_OK):
            return [str(exe)]
    ep = _source_entry_point(package, executable)
    if ep is not None:
        module, func = ep.split(":")
        src = str(REPO / "src" / package)
        code = (f"import sys; sys.path.insert(0, {src!r}); from {module} import {func}; "
                f"sys.argv[0] = {executable!r}; sys.exit({func}())")
        return [sys.executable, "-c", code]
    raise ConfigError(f"executable '{executable}' of package '{package}' not found "
                      "(not in the ament index on AMENT_PREFIX_PATH, not in the source tree's setup.py)")


def _as_list(value, what: str) -> list[str]:
    if value is None:
        return []
    if isinstance(value, str):
        return shlex.split(value)
    if isinstance(value, (list, tuple)):
        return [str(v) for v in value]
    raise ConfigError(f"{what}: expected a list, got {type(value).__name__}")


def load_config(path: Path) -> dict:
    try:
        doc = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: invalid YAML: {exc}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("pipeline", {}), dict):
        raise ConfigError(f"{path}: expected a mapping with a 'pipeline' section")
    doc.setdefault("pipeline", {})
    params = doc.get("parameters") or {}
    if not isinstance(params, dict):
        raise ConfigError(f"{path}: 'parameters' must be a params-file mapping (node: {{ros__parameters: ...}})")
    for node, body in params.items():
        if not isinstance(body, dict) or "ros__parameters" not in body:
            raise ConfigError(f"{path}: parameters.{node}: expected a 'ros__parameters' mapping")
    return doc


def build_processes(doc: dict, params_file: str | None, opts) -> tuple[list[ProcSpec], dict]:
    p = doc["pipeline"]
    settings = {
        "grace_period": float(p.get("grace_period", 3.0) if opts.grace_period is None else opts.grace_period),
        "shutdown_timeout": float(p.get("shutdown_timeout", 5.0)),
        "startup_delay": float(p.get("startup_delay", 0.5)),
    }
    ros_params = ["--params-file", params_file] if params_file else []
    procs: list[ProcSpec] = []
    names = set()
    for i, n in enumerate(p.get("nodes") or []):
        if not isinstance(n, dict) or "name" not in n:
            raise ConfigError(f"pipeline.nodes[{i}]: expected a mapping with a 'name'")
        name = str(n["name"])
        if name in names or name in ("replay", "record", "pipeline"):
            raise ConfigError(f"pipeline.nodes[{i}]: duplicate or reserved name '{name}'")
        names.add(name)
        if not n.get("enabled", True) or name in (opts.disable or []):
            continue
        if "command" in n:
            cmd = _as_list(n["command"], f"{name}.command")
            if not cmd:
                raise ConfigError(f"{name}: empty command")
            # a command is used as is, except for these placeholders
            cmd = [a.replace("{params_file}", params_file or "").replace("{name}", name) for a in cmd]
        else:
            cmd = resolve_executable(str(n.get("package", PACKAGE)), str(n.get("executable", name)))
            remaps = []
            for src, dst in (n.get("remappings") or {}).items():
                remaps += ["-r", f"{src}:={dst}"]
            cmd = cmd + _as_list(n.get("args"), f"{name}.args") + ["--ros-args", "-r", f"__node:={name}",
                                                                    *remaps, *ros_params]
        procs.append(ProcSpec(name, cmd, bool(n.get("required", True)), 0, "node"))

    rec = dict(p.get("record") or {})
    if opts.record is not None:
        rec["enabled"], rec["output"] = True, opts.record
    if opts.record_topics:
        rec["topics"] = opts.record_topics
    if opts.no_record:
        rec["enabled"] = False
    if rec.get("enabled", False):
        if not rec.get("output"):
            raise ConfigError("pipeline.record.output is required when recording")
        cmd = resolve_executable(PACKAGE, "record") + ["-o", str(rec["output"]), "--topics",
                                                       *_as_list(rec.get("topics") or ["/object_properties"], "record.topics")]
        if rec.get("overwrite", False):
            cmd.append("--overwrite")
        cmd += _as_list(rec.get("args"), "record.args") + ["--ros-args", *ros_params]
        procs.append(ProcSpec("record", cmd, True, 1, "record"))

    rp = dict(p.get("replay") or {})
    if opts.bag is not None:
        rp["bag"] = opts.bag
    if opts.rate is not None:
        rp["rate"] = opts.rate
    if rp.get("enabled", True):
        if not rp.get("bag"):
            raise ConfigError("pipeline.replay.bag is required (or --bag)")
        cmd = resolve_executable(PACKAGE, "replay") + [str(rp["bag"])]
        if "rate" in rp:
            cmd += ["--rate", str(float(rp["rate"]))]
        if rp.get("wait_for_subscribers"):
            cmd += ["--wait-for-subscribers", *_as_list(rp["wait_for_subscribers"], "replay.wait_for_subscribers")]
        cmd += _as_list(rp.get("args"), "replay.args") + ["--ros-args", *ros_params]
        procs.append(ProcSpec("replay", cmd, True, 0, "replay"))
    if not procs:
        raise ConfigError("nothing to start")
    return procs, settings


# --------------------------------------------------------------------------- running
def _die_with_parent() -> None:
    """In the child before exec: get SIGTERM when the pipeline dies (even by SIGKILL), so no
    node outlives it (Linux prctl PR_SET_PDEATHSIG; a no-op elsewhere)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)
    except Exception:  # noqa: BLE001
        pass


class Child:
    def __init__(self, spec: ProcSpec, width: int):
        self.spec = spec
        self.label = f"[{spec.name}]".ljust(width + 2)
        env = dict(os.environ, PYTHONUNBUFFERED="1", RCUTILS_LOGGING_BUFFERED_STREAM="0")
        env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
        self.proc = subprocess.Popen(spec.command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True, env=env,
                                     preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None)
        self.thread = threading.Thread(target=self._pump, daemon=True)
        self.thread.start()

    def _pump(self) -> None:
        for raw in iter(self.proc.stdout.readline, b""):
            line = raw.decode("utf-8", "replace").rstrip("\n")
            for part in line.split("\r"):
                if part.strip():
                    with _print_lock:
                        sys.stdout.write(f"{self.label} {part}\n")
                        sys.stdout.flush()
        self.proc.stdout.close()

    def poll(self):
        return self.proc.poll()

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, sig)
            except (ProcessLookupError, PermissionError):
                pass


def describe_rc(rc: int) -> str:
    if rc < 0:
        try:
            return f"killed by {signal.Signals(-rc).name}"
        except ValueError:
            return f"killed by signal {-rc}"
    return f"exit code {rc}"


def stop_all(children: list[Child], timeout: float) -> None:
    """SIGINT -> SIGTERM -> SIGKILL, by stop_order group (the recorder last)."""
    for order in sorted({c.spec.stop_order for c in children}):
        group = [c for c in children if c.spec.stop_order == order and c.poll() is None]
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if not group:
                break
            if sig != signal.SIGINT:
                say(f"escalating to {sig.name}: {', '.join(c.spec.name for c in group)}")
            for c in group:
                c.signal(sig)
            end = time.monotonic() + timeout
            while time.monotonic() < end and any(c.poll() is None for c in group):
                time.sleep(0.05)
            group = [c for c in group if c.poll() is None]
    for c in children:
        try:
            c.proc.wait(timeout=2)
        except subprocess.TimeoutExpired:
            pass
        c.thread.join(timeout=2)


def run(procs: list[ProcSpec], settings: dict) -> int:
    stop = {"signal": None}

    def on_signal(signum, _frame):
        if stop["signal"] is None:
            stop["signal"] = signum

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    width = max(len(p.name) for p in procs)
    children: list[Child] = []
    rc = EXIT_OK
    try:
        replay_spec = [p for p in procs if p.kind == "replay"]
        others = [p for p in procs if p.kind != "replay"]
        for spec in others:
            say(f"starting {spec.name}: {shlex.join(spec.command)}")
            children.append(Child(spec, width))
        end = time.monotonic() + (settings["startup_delay"] if replay_spec and others else 0)
        while time.monotonic() < end and stop["signal"] is None:
            time.sleep(0.05)
        if stop["signal"] is None:
            for spec in replay_spec:
                say(f"starting {spec.name}: {shlex.join(spec.command)}")
                children.append(Child(spec, width))
        replay = next((c for c in children if c.spec.kind == "replay"), None)
        finish_at = None
        while True:
            if stop["signal"] is not None:
                name = signal.Signals(stop["signal"]).name
                say(f"{name} received: stopping all processes")
                rc = 128 + stop["signal"]
                break
            failed = None
            for c in children:
                code = c.poll()
                if code is None or c is replay:
                    continue
                if c.spec.required:
                    failed = c
                    break
                if not getattr(c, "reported", False):
                    c.reported = True
                    say(f"{c.spec.name} (not required) ended: {describe_rc(code)}")
            if failed is not None:
                say(f"error: {failed.spec.name} died unexpectedly ({describe_rc(failed.poll())}); stopping the pipeline")
                rc = EXIT_FAILED
                break
            if replay is not None and finish_at is None and replay.poll() is not None:
                code = replay.poll()
                if code != 0:
                    say(f"error: replay failed ({describe_rc(code)}); stopping the pipeline")
                    rc = EXIT_FAILED
                    break
                say(f"replay finished; {settings['grace_period']:g} s grace period for the nodes to flush")
                finish_at = time.monotonic() + settings["grace_period"]
            if replay is None and all(c.poll() is not None for c in children):
                break
            if finish_at is not None and time.monotonic() >= finish_at:
                break
            time.sleep(0.05)
    finally:
        stop_all(children, settings["shutdown_timeout"])
        for s, h in old.items():
            signal.signal(s, h)
    for c in children:
        code = c.poll()
        say(f"{c.spec.name}: {describe_rc(code) if code is not None else 'still running?'}")
    if stop["signal"] is not None:
        rc = 128 + stop["signal"]
    say(f"exit {rc}")
    return rc


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pipeline", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="Exit codes: 0 done, 1 a process died/failed, 2 config error, "
                                       "130 SIGINT, 143 SIGTERM.")
    p.add_argument("-c", "--config", type=Path, default=None, help="pipeline YAML (default: the package's config/pipeline.yaml)")
    p.add_argument("--bag", default=None, help="override pipeline.replay.bag")
    p.add_argument("--rate", type=float, default=None, help="override pipeline.replay.rate (0 = max rate)")
    p.add_argument("--record", metavar="OUTPUT", default=None, help="record to OUTPUT (enables pipeline.record)")
    p.add_argument("--record-topics", nargs="+", default=None, metavar="T", help="override pipeline.record.topics")
    p.add_argument("--no-record", action="store_true", help="do not record, whatever the YAML says")
    p.add_argument("--disable", nargs="+", default=None, metavar="NAME", help="do not start these nodes")
    p.add_argument("--grace-period", type=float, default=None, help="override pipeline.grace_period (s)")
    p.add_argument("--dry-run", action="store_true", help="print the commands and exit")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if "--ros-args" in argv:
        argv = argv[: argv.index("--ros-args")]
    opts = build_parser().parse_args(argv)
    cfg_path = opts.config or default_config()
    tmp = None
    try:
        doc = load_config(cfg_path)
        params = doc.get("parameters") or {}
        if params:
            tmp = tempfile.NamedTemporaryFile("w", prefix="cmlf_pipeline_params_", suffix=".yaml", delete=False)
            yaml.safe_dump(params, tmp, sort_keys=False)
            tmp.close()
        procs, settings = build_processes(doc, tmp.name if tmp else None, opts)
    except ConfigError as exc:
        print(f"[pipeline] config error: {exc}", file=sys.stderr)
        if tmp is not None:
            os.unlink(tmp.name)
        return EXIT_CONFIG
    try:
        say(f"config {cfg_path}")
        if opts.dry_run:
            for p in procs:
                print(f"{p.name}: {shlex.join(p.command)}")
            return EXIT_OK
        return run(procs, settings)
    finally:
        if tmp is not None:
            os.unlink(tmp.name)


if __name__ == "__main__":
    sys.exit(main())
