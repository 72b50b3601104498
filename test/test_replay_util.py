"""Helpers for the replay / record / pipeline tests (no tests here): small bags written
with rosbags, and subprocess helpers that run the executables from the source tree."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src" / "cmlf_ros"

T0 = 1_700_000_000_000_000_000  # bag start stamp (ns)


def qos(reliable: bool = True, latched: bool = False, depth: int = 10) -> Qos:
    zero = QosTime(0, 0)
    return Qos(
        QosHistory.KEEP_LAST, depth,
        QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
        QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
        zero, zero, QosLiveliness.AUTOMATIC, zero, False,
    )


def write_test_bag(path: Path, seconds: float = 2.0, tactile_hz: int = 600, storage: str = "mcap",
                   unknown_type: bool = False, extra_start_ns: int = 0) -> dict:
    """A small bag: /tactile/left/state + /tactile/right/state (cmlf_msgs TactileSensorState,
    best effort, `tactile_hz`), /gripper/action (30 Hz, reliable), /chatter std_msgs/String
    (10 Hz), a latched /camera/color/camera_info (one message at the start) and, optionally,
    a topic of a type no Python package provides (/mystery, 10 Hz).
    Returns {topic: [(stamp_ns, raw bytes), ...]} of what was written."""
    from cmlf_ros.bagio.typestore import typestore
    from rosbags.typesys import get_types_from_msg

    ts = typestore()
    if unknown_type:
        ts.register(get_types_from_msg("float64 value\nstring note\n", "nonexistent_msgs/msg/Mystery"))
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    TSS, PS = T["cmlf_msgs/msg/TactileSensorState"], T["cmlf_msgs/msg/PillarState"]
    IA, Str, CI = T["cmlf_msgs/msg/InteractionAction"], T["std_msgs/msg/String"], T["sensor_msgs/msg/CameraInfo"]
    import numpy as np

    def hdr(t, frame):
        return Header(Time(t // 10**9, t % 10**9), frame)

    events: list[tuple[int, str, object, str]] = []
    t0 = T0 + extra_start_ns
    roi = T["sensor_msgs/msg/RegionOfInterest"](0, 0, 0, 0, False)
    ci = CI(hdr(t0, "camera_color_optical_frame"), 240, 640, "plumb_bob", np.zeros(5),
            np.array([500., 0, 320, 0, 500, 120, 0, 0, 1]), np.eye(3).ravel(),
            np.array([500., 0, 320, 0, 0, 500, 120, 0, 0, 0, 1, 0]), 0, 0, roi)
    events.append((t0, "/camera/color/camera_info", ci, CI.__msgtype__))
    n = int(round(seconds * tactile_hz))
    for i in range(n):
        t = t0 + 1_000_000 + i * 10**9 // tactile_hz
        for k, side in enumerate(("left", "right")):
            m = TSS(hdr(t, f"tactile_{side}"), k,
                    [PS(j, 0.0, 0.0, 1e-4 * j, 0.0, 0.0, float(i % 97), True, 1) for j in range(9)],
                    0.0, 0.0, float(i), 0.0, 0.0, 0.0, True)
            events.append((t, f"/tactile/{side}/state", m, TSS.__msgtype__))
    for i in range(int(seconds * 30)):
        t = t0 + 2_000_000 + i * 10**9 // 30
        events.append((t, "/gripper/action", IA(hdr(t, "tool"), 0.05, 0.01 * i, 0.0, 1), IA.__msgtype__))
    for i in range(int(seconds * 10)):
        t = t0 + 3_000_000 + i * 10**8
        events.append((t, "/chatter", Str(f"hello {i}"), Str.__msgtype__))
        if unknown_type:
            M = T["nonexistent_msgs/msg/Mystery"]
            events.append((t, "/mystery", M(float(i), "?"), M.__msgtype__))
    events.sort(key=lambda e: e[0])
    qmap = {"/camera/color/camera_info": qos(latched=True, depth=1),
            "/tactile/left/state": qos(reliable=False, depth=10),
            "/tactile/right/state": qos(reliable=False, depth=10)}
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    out: dict[str, list[tuple[int, bytes]]] = {}
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conns = {}
        for t, topic, msg, mt in events:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, mt, typestore=ts,
                                                offered_qos_profiles=[qmap.get(topic, qos())])
            raw = ts.serialize_cdr(msg, mt)
            w.write(conns[topic], t, raw)
            out.setdefault(topic, []).append((t, bytes(raw)))
    return out


def same_payload(received_hex: str, recorded: bytes) -> bool:
    """The bytes a subscriber received are the recorded CDR bytes; DDS may append up to 3
    zero bytes (the serialized payload is padded to a multiple of 4)."""
    got = bytes.fromhex(received_hex)
    pad = got[len(recorded):]
    return got[: len(recorded)] == recorded and len(pad) < 4 and not any(pad)


def assert_same(got: list, recorded: list, topic: str, best_effort: bool = False) -> None:
    """Every recorded message arrived once, in order, with the recorded bytes (`got` is a probe
    list of [wall, hex]). Best-effort topics: DDS may drop samples when the subscriber process
    is starved (loaded CI machine), so they must arrive as an in-order subsequence, >= 95 %."""
    if not best_effort:
        assert len(got) == len(recorded), (topic, len(got), len(recorded))
        for i, ((_, h), raw) in enumerate(zip(got, recorded)):
            assert same_payload(h, raw), (topic, i)
        return
    assert len(got) >= 0.95 * len(recorded), (topic, len(got), len(recorded))
    j = 0
    for _, h in got:
        while j < len(recorded) and not same_payload(h, recorded[j]):
            j += 1
        assert j < len(recorded), (topic, "received a message that is not the next recorded one")
        j += 1


def single_file(bagdir: Path) -> Path:
    """The one storage file of a rosbag2 directory."""
    files = sorted(list(bagdir.glob("*.mcap")) + list(bagdir.glob("*.db3")))
    assert len(files) == 1, files
    return files[0]


def env() -> dict:
    e = dict(os.environ)
    e["PYTHONPATH"] = str(SRC) + os.pathsep + e.get("PYTHONPATH", "")
    e["PYTHONUNBUFFERED"] = "1"
    return e


def run_module(module: str, *args: str, timeout: float = 60, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *args], env=env(), capture_output=True,
                          text=True, timeout=timeout, **kw)


def popen_module(module: str, *args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", module, *args], env=env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


# --------------------------------------------------------------------------- probe process
PROBE = Path(__file__).resolve()


def popen_probe(out: Path, topics: dict[str, tuple[str, str]], seconds: float, until: int | None = None,
                clock: bool = False) -> subprocess.Popen:
    """A subscriber process: `topics` = {name: (type, 'reliable'|'best_effort'|'latched')}; writes
    {topic: [[recv_wall_s, raw bytes as hex], ...], "/clock": [[recv_wall_s, clock_ns], ...]} to `out` after
    `seconds`, when `until` messages (all topics) have arrived, or 2.5 s after the last message. Prints READY once
    subscribed."""
    import json

    spec = json.dumps({"topics": topics, "seconds": seconds, "until": until, "clock": clock})
    return subprocess.Popen([sys.executable, str(PROBE), "probe", str(out), spec], env=env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_ready(proc: subprocess.Popen, timeout: float = 20) -> None:
    import select

    end = __import__("time").monotonic() + timeout
    while __import__("time").monotonic() < end:
        r, _, _ = select.select([proc.stdout], [], [], 0.2)
        if r:
            line = proc.stdout.readline()
            if line.strip() == "READY":
                return
            if not line and proc.poll() is not None:
                break
    stderr = proc.stderr.read() if proc.poll() is not None else ""
    raise AssertionError(f"probe not ready; rc={proc.poll()} stderr={stderr}")


def _probe_main(out: str, spec_json: str) -> int:
    import json
    import time

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from cmlf_ros.bagio.msg_types import import_msg_class

    spec = json.loads(spec_json)
    rclpy.init()
    node = rclpy.create_node("probe")
    got: dict[str, list] = {}
    total = [0]
    last = [0.0]

    def cb_for(name):
        lst = got.setdefault(name, [])

        def cb(raw):
            lst.append([time.time(), bytes(raw).hex()])
            total[0] += 1
            last[0] = time.monotonic()
        return cb

    for name, (mt, kind) in spec["topics"].items():
        q = QoSProfile(depth=1000,
                       reliability=(ReliabilityPolicy.BEST_EFFORT if kind == "best_effort"
                                    else ReliabilityPolicy.RELIABLE),
                       durability=DurabilityPolicy.TRANSIENT_LOCAL if kind == "latched" else DurabilityPolicy.VOLATILE)
        node.create_subscription(import_msg_class(mt), name, cb_for(name), q, raw=True)
    if spec["clock"]:
        from rosgraph_msgs.msg import Clock

        clk = got.setdefault("/clock", [])
        node.create_subscription(Clock, "/clock", lambda m: clk.append(
            [time.time(), m.clock.sec * 1_000_000_000 + m.clock.nanosec]), QoSProfile(depth=10))
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    print("READY", flush=True)
    end = time.monotonic() + spec["seconds"]
    until = spec["until"]
    while time.monotonic() < end and (until is None or total[0] < until):
        ex.spin_once(timeout_sec=0.05)
        if total[0] and time.monotonic() - last[0] > 2.5:  # idle after data: the replay is over
            break
    Path(out).write_text(json.dumps(got))
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__" and len(sys.argv) > 1 and sys.argv[1] == "probe":
    sys.path.insert(0, str(SRC))
    sys.exit(_probe_main(sys.argv[2], sys.argv[3]))
