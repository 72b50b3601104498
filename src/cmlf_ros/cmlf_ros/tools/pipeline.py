"""pipeline: start the bag replay and the perception nodes as separate processes from ONE
YAML file - what a launch file would do (the `launch` package is not available here).

    ros2 run cmlf_ros pipeline [--config PIPELINE.yaml] [--bag BAG] [--rate R]
        [--record OUTPUT] [--record-topics T ...] [--no-record] [--disable NAME ...]
        [--grace-period S] [--dry-run]

The YAML (default: share/cmlf_ros/config/pipeline.yaml, or src/cmlf_ros/config in the
source tree) has two top-level sections::

    pipeline:
      grace_period: 3.0          # s the nodes get to flush after the replay ends (at most)
      flush:                     # optional: stop earlier, once these topics are quiet
                                 #   {topics: [...], idle: S, min_messages: N (default 1)}
        topics: [/object_properties]
        idle: 2.0                # s without a message (counted from the replay's end)
        complete_topic: /object_properties   # optional: once this topic has had one message per
        settle: 1.0              # filter step of the bag (counted from its /gripper/action), s of
                                 # quiet that are enough (the default: idle, i.e. off)
      shutdown_timeout: 5.0      # s per step of SIGINT -> SIGTERM -> SIGKILL
      startup_timeout: 30.0      # s to wait for every node to appear in the ROS graph (and the
                                 # recorder to subscribe) before the replay starts anyway
      startup_delay: 0.5         # s between that and starting the replay
      dds_profile: fastdds.xml   # optional Fast DDS XML profile (relative to this YAML), exported
                                 # to every child as FASTRTPS_DEFAULT_PROFILES_FILE unless set
      env: {MALLOC_TRIM_THRESHOLD_: 1073741824}   # optional: exported to every child unless set
      replay:
        bag: bags/episode_000    # relative paths are relative to the current directory
        rate: 1.0                # 0 = max rate
        wait_for_subscribers: [/tactile/left/state]   # optional, see replay --help (TOPIC:N = N subscribers)
        wait_for_clock: true     # default: also wait for /clock:N, N = processes on use_sim_time
        qos_overrides: replay_qos_lossless.yaml   # optional; relative to this YAML file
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
          #     (used as is; "{params_file}" and "{name}" are substituted), with
          #     node_name: my_node   (optional: the ROS node to wait for before the replay)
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
finished and every node shut down after the grace period (or after the flush topics
were quiet for ``flush.idle`` s, or ``flush.settle`` s once ``flush.complete_topic`` had
every step of the bag); 1 a required process (or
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
    ros_node: str | None = None  # the ROS node name to wait for before the replay starts
    record_topics: list[str] = field(default_factory=list)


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
    # files shipped next to the pipeline YAML: relative to the YAML, not to the cwd
    _resolve_file(path, doc["pipeline"].get("replay") or {}, "qos_overrides", "pipeline.replay.qos_overrides")
    _resolve_file(path, doc["pipeline"], "dds_profile", "pipeline.dds_profile")
    env = doc["pipeline"].get("env") or {}
    if not isinstance(env, dict) or not all(isinstance(k, str) and k and "=" not in k for k in env):
        raise ConfigError(f"{path}: pipeline.env: expected a mapping of environment variable names to values")
    bad = [k for k, v in env.items() if not isinstance(v, (str, int, float)) or isinstance(v, bool)]
    if bad:
        raise ConfigError(f"{path}: pipeline.env: {', '.join(bad)}: expected a string or number")
    doc["pipeline"]["env"] = {k: str(v) for k, v in env.items()}
    return doc


def _resolve_file(yaml_path: Path, section: dict, key: str, what: str) -> None:
    """section[key], if set, made an absolute path (relative ones are relative to the YAML);
    ConfigError naming `what` when the file is not there."""
    value = section.get(key)
    if not value:
        return
    p = Path(str(value))
    section[key] = str(p if p.is_absolute() else (yaml_path.parent / p).resolve())
    if not Path(section[key]).is_file():
        raise ConfigError(f"{yaml_path}: {what}: file not found: {section[key]}")


DDS_PROFILE_ENV = "FASTRTPS_DEFAULT_PROFILES_FILE"  # Fast DDS 2.x (ROS 2 Jazzy)


def apply_env(doc: dict) -> dict[str, str]:
    """Export pipeline.env for the children; a variable the user already set wins. Returns what
    was exported."""
    out = {}
    for k, v in (doc["pipeline"].get("env") or {}).items():
        if k in os.environ:
            say(f"{k} already set ({os.environ[k]}): pipeline.env value {v} not used")
            continue
        os.environ[k] = out[k] = str(v)
    if out:
        say("environment: " + " ".join(f"{k}={v}" for k, v in out.items()))
    return out


def apply_dds_profile(doc: dict) -> str | None:
    """Export pipeline.dds_profile for the children; a profile the user already exported wins."""
    prof = doc["pipeline"].get("dds_profile")
    if not prof:
        return None
    if os.environ.get(DDS_PROFILE_ENV):
        say(f"{DDS_PROFILE_ENV} already set ({os.environ[DDS_PROFILE_ENV]}): pipeline.dds_profile {prof} not used")
        return os.environ[DDS_PROFILE_ENV]
    os.environ[DDS_PROFILE_ENV] = prof
    say(f"Fast DDS profile {prof}")
    return prof


def _uses_sim_time(params: dict, node: str) -> bool:
    """Effective use_sim_time of `node` in a params-file mapping (node entry over /**)."""
    value = False
    for key in ("/**", "**", node, "/" + node):
        body = (params.get(key) or {}).get("ros__parameters") or {}
        if "use_sim_time" in body:
            value = bool(body["use_sim_time"])
    return value


def build_processes(doc: dict, params_file: str | None, opts) -> tuple[list[ProcSpec], dict]:
    p = doc["pipeline"]
    settings = {
        "grace_period": float(p.get("grace_period", 3.0) if opts.grace_period is None else opts.grace_period),
        "shutdown_timeout": float(p.get("shutdown_timeout", 5.0)),
        "startup_delay": float(p.get("startup_delay", 0.5)),
        "startup_timeout": float(p.get("startup_timeout", 30.0)),
    }
    flush = p.get("flush") or {}
    if not isinstance(flush, dict):
        raise ConfigError("pipeline.flush: expected {topics: [...], idle: S}")
    settings["flush_topics"] = _as_list(flush.get("topics"), "pipeline.flush.topics")
    settings["flush_idle"] = float(flush.get("idle", 2.0))
    # quiet only counts once this many messages were seen (a fast replay can end before
    # the nodes have published anything: that silence is not "flushed")
    settings["flush_min_messages"] = int(flush.get("min_messages", 1))
    settings["flush_complete_topic"] = flush.get("complete_topic")
    settings["flush_settle"] = float(flush.get("settle", settings["flush_idle"]))
    if settings["flush_complete_topic"] is not None and settings["flush_complete_topic"] not in settings["flush_topics"]:
        raise ConfigError(f"pipeline.flush.complete_topic {settings['flush_complete_topic']!r} is not one of "
                          f"pipeline.flush.topics {settings['flush_topics']}")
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
        ros_node = n.get("node_name", None if "command" in n else name)
        procs.append(ProcSpec(name, cmd, bool(n.get("required", True)), 0, "node",
                              str(ros_node).lstrip("/") if ros_node else None))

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
        procs.append(ProcSpec("record", cmd, True, 1, "record", "record",
                              _as_list(rec.get("topics") or ["/object_properties"], "record.topics")))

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
        wait_for = _as_list(rp.get("wait_for_subscribers"), "replay.wait_for_subscribers")
        # Nodes on sim time must have /clock before the first message (a node that starts
        # late would stamp with 0 or miss the start): wait for all their /clock subscriptions.
        n_sim = sum(1 for q in procs if q.ros_node and _uses_sim_time(doc.get("parameters") or {}, q.ros_node))
        if n_sim and rp.get("wait_for_clock", True) and not any(w.split(":")[0] == "/clock" for w in wait_for):
            wait_for.append(f"/clock:{n_sim}")
        if wait_for:
            cmd += ["--wait-for-subscribers", *wait_for]
        if rp.get("qos_overrides"):
            cmd += ["--qos-profile-overrides-path", str(rp["qos_overrides"])]
        replay_args = _as_list(rp.get("args"), "replay.args")
        cmd += replay_args + ["--ros-args", *ros_params]
        procs.append(ProcSpec("replay", cmd, True, 0, "replay"))
        # steps of the bag: only when the whole bag is played once, as recorded
        partial = {"--loop", "--start-offset", "--playback-duration", "--topics", "--exclude-topics"}
        if settings["flush_complete_topic"] and not partial.intersection(a.split("=")[0] for a in replay_args):
            settings["flush_complete_bag"] = str(rp["bag"])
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
    def __init__(self, spec: ProcSpec, width: int, stdin_pipe: bool = False):
        self.spec = spec
        self.label = f"[{spec.name}]".ljust(width + 2)
        env = dict(os.environ, PYTHONUNBUFFERED="1", RCUTILS_LOGGING_BUFFERED_STREAM="0")
        env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
        self.proc = subprocess.Popen(spec.command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     stdin=subprocess.PIPE if stdin_pipe else subprocess.DEVNULL,
                                     start_new_session=True, env=env,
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

    def release(self) -> None:
        """The start line of a child started with ``--start-on-stdin`` (then EOF)."""
        if self.proc.stdin is not None:
            try:
                self.proc.stdin.write(b"go\n")
                self.proc.stdin.close()
            except (BrokenPipeError, OSError):
                pass   # it is gone: the main loop reports that

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, sig)
            except (ProcessLookupError, PermissionError):
                pass


class GraphWatcher:
    """The pipeline's own view of the ROS graph, in a background thread with its own rclpy
    context (no signal handlers: the pipeline handles SIGINT/SIGTERM itself): which nodes are
    up (:meth:`missing`), and when a message last arrived on any of ``topics`` (raw
    best-effort subscriptions, which match reliable and best-effort publishers alike)."""

    def __init__(self, topics: list[str]):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions

        self.topics = list(topics)
        self.count = 0
        self.counts = {t: 0 for t in self.topics}
        self.last = time.monotonic()
        self._stop = False
        self._ctx = rclpy.Context()
        rclpy.init(context=self._ctx, signal_handler_options=SignalHandlerOptions.NO)
        self._node = rclpy.create_node("pipeline_graph_watch", context=self._ctx, start_parameter_services=False)
        self._qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
        self._subs: dict = {}
        self._ex = SingleThreadedExecutor(context=self._ctx)
        self._ex.add_node(self._node)
        self._thread = threading.Thread(target=self._run, name="graph-watch", daemon=True)
        self._thread.start()

    def _cb(self, topic: str) -> None:
        self.count += 1
        self.counts[topic] += 1
        self.last = time.monotonic()

    def _discover(self) -> None:
        from cmlf_ros.bagio.msg_types import import_msg_class

        types = dict(self._node.get_topic_names_and_types())
        for t in self.topics:
            if t not in self._subs and types.get(t):
                try:
                    cls = import_msg_class(types[t][0])
                except Exception:  # noqa: BLE001
                    continue
                self._subs[t] = self._node.create_subscription(cls, t, lambda _raw, t=t: self._cb(t), self._qos,
                                                               raw=True)

    def missing(self, procs: list[ProcSpec]) -> list[str]:
        """Processes not ready yet: their node is not in the graph, or (the recorder) it has not
        subscribed yet to a record topic that already has a publisher."""
        try:
            names = {n.lstrip("/") for n in self._node.get_node_names()}
            out = []
            for p in procs:
                if p.ros_node and p.ros_node not in names:
                    out.append(p.name)
                    continue
                for t in p.record_topics:
                    if self._node.count_publishers(t) and not any(
                            i.node_name == p.ros_node for i in self._node.get_subscriptions_info_by_topic(t)):
                        out.append(f"{p.name} ({t})")
                        break
            return out
        except Exception:  # noqa: BLE001
            return []

    def _run(self) -> None:
        next_discover = 0.0
        try:
            while not self._stop:
                if time.monotonic() >= next_discover:
                    self._discover()
                    next_discover = time.monotonic() + 0.2
                self._ex.spin_once(timeout_sec=0.05)
        except Exception:  # noqa: BLE001 - shutdown races
            pass

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=2)
        try:
            self._ex.shutdown(timeout_sec=1)
            self._node.destroy_node()
            self._ctx.try_shutdown()
        except Exception:  # noqa: BLE001
            pass


def describe_rc(rc: int) -> str:
    if rc < 0:
        try:
            return f"killed by {signal.Signals(-rc).name}"
        except ValueError:
            return f"killed by signal {-rc}"
    return f"exit code {rc}"


def _insert_before_ros_args(cmd: list[str], extra: list[str]) -> list[str]:
    """`cmd` with `extra` before its ``--ros-args`` (or at the end)."""
    i = cmd.index("--ros-args") if "--ros-args" in cmd else len(cmd)
    return cmd[:i] + extra + cmd[i:]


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


class BagStepCount:
    """The number of filter steps a bag's /gripper/action defines (core.step_grid's rule),
    counted in a background thread while the nodes start. ``value`` is None until it is
    known, and stays None if the bag cannot be read (``error`` says why)."""

    def __init__(self, bag: str):
        self.value: int | None = None
        self.error: str | None = None
        self._thread = threading.Thread(target=self._run, args=(bag,), name="bag-steps", daemon=True)
        self._thread.start()

    def _run(self, bag: str) -> None:
        try:
            from cmlf_ros.bagio.episode_reader import read_action_phases
            from cmlf_ros.core.step_grid import steps_per_episode

            self.value = sum(steps_per_episode(*read_action_phases(bag)))
        except Exception as exc:  # noqa: BLE001 - then the pipeline stops on flush.idle only
            self.error = f"{type(exc).__name__}: {exc}"


def run(procs: list[ProcSpec], settings: dict) -> int:
    stop = {"signal": None}

    def on_signal(signum, _frame):
        if stop["signal"] is None:
            stop["signal"] = signum

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    width = max(len(p.name) for p in procs)
    children: list[Child] = []
    rc = EXIT_OK
    watcher = None
    steps = BagStepCount(settings["flush_complete_bag"]) if settings.get("flush_complete_bag") else None
    complete_said = False
    try:
        if any(p.kind == "replay" for p in procs):
            try:
                watcher = GraphWatcher(settings["flush_topics"])
            except Exception as exc:  # noqa: BLE001 - fall back to the fixed grace period
                say(f"warning: cannot watch the ROS graph ({exc}); fixed startup delay and grace period only")
        replay_spec = [p for p in procs if p.kind == "replay"]
        others = [p for p in procs if p.kind != "replay"]
        for spec in others:
            say(f"starting {spec.name}: {shlex.join(spec.command)}")
            children.append(Child(spec, width))
        # The replay starts with the nodes and is released once they are up: its own start-up and
        # DDS discovery (1-3 s here) then overlap theirs instead of following them.
        early = bool(replay_spec and others and watcher is not None)
        if early:
            for spec in replay_spec:
                spec.command = _insert_before_ros_args(spec.command, ["--start-on-stdin"])
                say(f"starting {spec.name} (released when the nodes are up): {shlex.join(spec.command)}")
                children.append(Child(spec, width, stdin_pipe=True))
        if replay_spec and watcher is not None:
            # the replay starts (or, started early, is released) once every node is in the graph
            # (and the recorder subscribed)
            deadline = time.monotonic() + settings["startup_timeout"]
            waiting = watcher.missing(others)
            while waiting and time.monotonic() < deadline and stop["signal"] is None:
                if any(c.poll() is not None and c.spec.required for c in children):
                    break  # reported by the main loop
                time.sleep(0.1)
                waiting = watcher.missing(others)
            if not waiting:
                say(f"all nodes up after {settings['startup_timeout'] - (deadline - time.monotonic()):.1f} s")
            elif stop["signal"] is None:
                say(f"warning: not ready after {settings['startup_timeout']:g} s: {', '.join(waiting)}; "
                    "starting the replay anyway")
        end = time.monotonic() + (settings["startup_delay"] if replay_spec and others else 0)
        while time.monotonic() < end and stop["signal"] is None:
            time.sleep(0.05)
        if stop["signal"] is None:
            if early:
                for c in children:
                    if c.spec.kind == "replay":
                        say(f"releasing {c.spec.name}")
                        c.release()
            else:
                for spec in replay_spec:
                    say(f"starting {spec.name}: {shlex.join(spec.command)}")
                    children.append(Child(spec, width))
        replay = next((c for c in children if c.spec.kind == "replay"), None)
        finish_at = None
        replay_end = None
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
                replay_end = time.monotonic()
                finish_at = replay_end + settings["grace_period"]
                if watcher is not None and watcher.topics:
                    sooner = (f"; {settings['flush_settle']:g} s once {settings['flush_complete_topic']} has every "
                              f"step of the bag" if steps is not None else "")
                    say(f"replay finished; waiting until {', '.join(watcher.topics)} is quiet for "
                        f"{settings['flush_idle']:g} s{sooner} (at most {settings['grace_period']:g} s)")
                else:
                    say(f"replay finished; {settings['grace_period']:g} s grace period for the nodes to flush")
            if replay is None and all(c.poll() is not None for c in children):
                break
            if finish_at is not None:
                now = time.monotonic()
                if now >= finish_at:
                    if watcher is not None and watcher.topics:
                        say(f"grace period over ({watcher.count} messages seen on the flush topics)")
                    break
                quiet = now - max(watcher.last, replay_end) if watcher is not None else 0.0
                if steps is not None and steps.value is not None and watcher is not None \
                        and watcher.counts.get(settings["flush_complete_topic"], 0) >= steps.value:
                    if not complete_said:
                        say(f"{settings['flush_complete_topic']} has all {steps.value} steps of the bag; "
                            f"stopping after {settings['flush_settle']:g} s of quiet")
                        complete_said = True
                    if quiet >= settings["flush_settle"]:
                        say(f"flushed: {', '.join(watcher.topics)} quiet for {settings['flush_settle']:g} s "
                            f"({watcher.count} messages seen, every step of the bag)")
                        break
                if watcher is not None and watcher.topics and watcher.count >= settings["flush_min_messages"] \
                        and quiet >= settings["flush_idle"]:
                    say(f"flushed: {', '.join(watcher.topics)} quiet for {settings['flush_idle']:g} s "
                        f"({watcher.count} messages seen)")
                    if steps is not None and steps.error:
                        say(f"(could not count the bag's steps: {steps.error})")
                    break
            time.sleep(0.05)
    finally:
        stop_all(children, settings["shutdown_timeout"])
        if watcher is not None:
            watcher.close()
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
        apply_dds_profile(doc)
        apply_env(doc)
        return run(procs, settings)
    finally:
        if tmp is not None:
            os.unlink(tmp.name)


if __name__ == "__main__":
    sys.exit(main())
