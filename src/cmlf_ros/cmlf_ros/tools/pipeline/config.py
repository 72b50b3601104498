"""The pipeline YAML -> the processes to start and the run's :class:`Settings` (see the
package docstring for the format)."""
from __future__ import annotations

import os
import shlex
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from .errors import ConfigError
from .executables import resolve_executable
from .output import say

__all__ = ["DDS_PROFILE_ENV", "PACKAGE", "REPO", "ConfigError", "ProcSpec", "Settings", "apply_dds_profile",
           "apply_env", "build_processes", "default_config", "load_config"]

PACKAGE = "cmlf_ros"
REPO = Path(__file__).resolve().parents[5]


def default_config() -> Path:
    for prefix in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        f = Path(prefix) / "share" / PACKAGE / "config" / "pipeline.yaml"
        if f.is_file():
            return f
    return REPO / "src" / PACKAGE / "config" / "pipeline.yaml"


@dataclass
class Settings:
    """How the pipeline runs (the ``pipeline:`` section's scalars; seconds)."""

    grace_period: float = 3.0         # the nodes' time to flush after the replay ended, at most
    shutdown_timeout: float = 5.0     # per step of SIGINT -> SIGTERM -> SIGKILL
    startup_delay: float = 0.5        # between every node being up and releasing the replay
    startup_timeout: float = 30.0     # to wait for every node in the graph
    flush_topics: list[str] = field(default_factory=list)   # stop once these are quiet ...
    flush_idle: float = 2.0           # ... for this long
    # quiet only counts once this many messages were seen (a fast replay can end before the
    # nodes have published anything: that silence is not "flushed")
    flush_min_messages: int = 1
    flush_complete_topic: str | None = None   # once it had every step of the bag ...
    flush_settle: float = 2.0                 # ... this much quiet is enough
    flush_complete_bag: str | None = None     # the bag whose steps are counted (whole bag, played once)


@dataclass
class ProcSpec:
    """One process to start."""

    name: str
    command: list[str]
    required: bool = True
    stop_order: int = 0  # lower stops first (the recorder stops last)
    kind: str = "node"  # node | replay | record
    ros_node: str | None = None  # the ROS node name to wait for before the replay starts
    record_topics: list[str] = field(default_factory=list)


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


def build_processes(doc: dict, params_file: str | None, opts) -> tuple[list[ProcSpec], Settings]:
    """The processes to start (nodes, recorder, replay: commands resolved) and the run's
    settings, from a :func:`load_config` document and the command-line options."""
    p = doc["pipeline"]
    flush = p.get("flush") or {}
    if not isinstance(flush, dict):
        raise ConfigError("pipeline.flush: expected {topics: [...], idle: S}")
    idle = float(flush.get("idle", 2.0))
    settings = Settings(
        grace_period=float(p.get("grace_period", 3.0) if opts.grace_period is None else opts.grace_period),
        shutdown_timeout=float(p.get("shutdown_timeout", 5.0)),
        startup_delay=float(p.get("startup_delay", 0.5)),
        startup_timeout=float(p.get("startup_timeout", 30.0)),
        flush_topics=_as_list(flush.get("topics"), "pipeline.flush.topics"),
        flush_idle=idle,
        flush_min_messages=int(flush.get("min_messages", 1)),
        flush_complete_topic=flush.get("complete_topic"),
        flush_settle=float(flush.get("settle", idle)),
    )
    if settings.flush_complete_topic is not None and settings.flush_complete_topic not in settings.flush_topics:
        raise ConfigError(f"pipeline.flush.complete_topic {settings.flush_complete_topic!r} is not one of "
                          f"pipeline.flush.topics {settings.flush_topics}")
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
        topics = _as_list(rec.get("topics") or ["/object_properties"], "record.topics")
        cmd = resolve_executable(PACKAGE, "record") + ["-o", str(rec["output"]), "--topics", *topics]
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
        if settings.flush_complete_topic and not partial.intersection(a.split("=")[0] for a in replay_args):
            settings.flush_complete_bag = str(rp["bag"])
    if not procs:
        raise ConfigError("nothing to start")
    return procs, settings
