"""The pipeline executable for real: replay + a stand-in perception node + the recorder as
separate processes from one YAML; the recorded /object_properties bag reads back in rosbags
and in the mcap library; a dying node fails the pipeline; SIGINT stops everything."""
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml

from test_replay_util import T0, env, write_test_bag

# Stand-in for filter_node: one /object_properties per /gripper/action it receives, with
# step = the action's index; header.stamp = the action's stamp; a parameter from the YAML.
FAKE_NODE = textwrap.dedent('''
    import sys, signal
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from cmlf_msgs.msg import InteractionAction, ObjectProperties, PropertyEstimate
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    rclpy.init(args=sys.argv)
    node = rclpy.create_node("fake_filter")
    model = node.declare_parameter("model_id", "none").value
    die_after = node.declare_parameter("die_after", -1).value
    pub = node.create_publisher(ObjectProperties, "/object_properties", 100)
    n = [0]
    def cb(a):
        m = ObjectProperties(header=a.header, step=n[0], model_id=model)
        m.properties = [PropertyEstimate(name="mass", unit="kg", mean=0.1 * n[0], std=0.01)]
        pub.publish(m)
        n[0] += 1
        if die_after >= 0 and n[0] >= die_after:
            print("fake_filter: dying on purpose", flush=True)
            sys.exit(3)
    node.create_subscription(InteractionAction, "/gripper/action", cb, QoSProfile(depth=100))
    print("fake_filter up, use_sim_time=%s" % node.get_parameter("use_sim_time").value, flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    print("fake_filter: published %d" % n[0], flush=True)
''')


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("pl")
    written = write_test_bag(d / "bag", seconds=1.0)
    (d / "fake_filter.py").write_text(FAKE_NODE)
    return d, written


def make_config(d: Path, *, die_after=-1, record=True, rate=2.0, grace=1.5, bag=None, flush=None,
                replay_args=(), name="") -> Path:
    cfg = {
        "pipeline": {
            "grace_period": grace, "shutdown_timeout": 3.0, "startup_delay": 0.5, "flush": flush,
            "replay": {"bag": str(bag or d / "bag"), "rate": rate,
                       "wait_for_subscribers": ["/gripper/action"],
                       "args": ["--wait-timeout", "20", *replay_args]},
            "record": {"enabled": record, "output": str(d / "out"), "topics": ["/object_properties"],
                       "overwrite": True},
            "nodes": [{"name": "fake_filter", "node_name": "fake_filter",
                       "command": [sys.executable, str(d / "fake_filter.py")]}],
        },
        "parameters": {
            "/**": {"ros__parameters": {"use_sim_time": True}},
            "fake_filter": {"ros__parameters": {"model_id": "test-model", "die_after": die_after}},
        },
    }
    # the stand-in node gets the params file like a real node
    cfg["pipeline"]["nodes"][0]["command"] += ["--ros-args", "--params-file", "{params_file}"]
    path = d / f"pipeline_{die_after}_{record}{name}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def run_pipeline(cfg: Path, *extra, timeout=90):
    return subprocess.run([sys.executable, "-m", "cmlf_ros.tools.pipeline", "--config", str(cfg), *extra],
                          env=env(), capture_output=True, text=True, timeout=timeout)


def test_replay_node_record_roundtrip(setup):
    d, written = setup
    t0 = time.monotonic()
    res = run_pipeline(make_config(d, grace=60.0, flush={"topics": ["/object_properties"], "idle": 1.0}))
    out = res.stdout
    assert res.returncode == 0, out + res.stderr
    # it stopped once /object_properties was quiet for 1 s, not after the 60 s grace period
    assert "flushed: /object_properties quiet for 1 s" in out
    assert time.monotonic() - t0 < 50, out
    assert "all nodes up after" in out  # the replay waited for the node and the recorder
    # every process's output is prefixed with its name
    assert "[fake_filter]" in out and "[replay]" in out and "[record]" in out and "[pipeline]" in out
    assert "use_sim_time=True" in out
    n = len(written["/gripper/action"])
    assert f"fake_filter: published {n}" in out  # it shut down cleanly on SIGINT and flushed
    # the bag reads back in rosbags ...
    from rosbags.highlevel import AnyReader
    from cmlf_ros.bagio.typestore import typestore
    with AnyReader([d / "out"], default_typestore=typestore()) as r:
        (conn,) = r.connections
        assert conn.topic == "/object_properties" and conn.msgtype == "cmlf_msgs/msg/ObjectProperties"
        assert conn.ext.offered_qos_profiles[0].reliability.name == "RELIABLE"
        msgs = [(t, r.deserialize(raw, conn.msgtype)) for _, t, raw in r.messages()]
    assert [m.step for _, m in msgs] == list(range(n))
    assert all(m.model_id == "test-model" for _, m in msgs)
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in msgs]
    assert stamps == [t for t, _ in written["/gripper/action"]]
    # log time is the node clock = sim time from the replay's /clock (bag time), not wall time
    assert all(abs(t - T0) < 5 * 10**9 for t, _ in msgs), out
    # ... and in the independent mcap reader, with the type definition embedded
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    (f,) = (d / "out").glob("*.mcap")
    with f.open("rb") as fh:
        dec = [m for _, _, _, m in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
    assert [m.step for m in dec] == list(range(n)) and dec[-1].properties[0].name == "mass"


def test_stops_once_every_step_of_the_bag_is_out(setup):
    """With flush.complete_topic, the pipeline counts the bag's steps from its actions (3 in the
    1 s test bag) and stops after `settle` s of quiet once the topic had that many messages,
    instead of waiting `idle` s; a partial replay (--playback-duration) falls back to idle."""
    d, written = setup
    flush = {"topics": ["/object_properties"], "idle": 30.0, "complete_topic": "/object_properties",
             "settle": 0.5}
    t0 = time.monotonic()
    res = run_pipeline(make_config(d, grace=60.0, flush=flush, name="_complete"))
    took = time.monotonic() - t0
    out = res.stdout
    assert res.returncode == 0, out + res.stderr
    assert "/object_properties has all 3 steps of the bag" in out, out
    assert "quiet for 0.5 s" in out and "every step of the bag" in out, out
    assert took < 28, (took, out)          # not the 30 s idle
    n = len(written["/gripper/action"])
    assert f"fake_filter: published {n}" in out
    from cmlf_ros.bagio.reader import BagReader
    with BagReader(d / "out") as b:
        assert b.topics["/object_properties"].count == n   # nothing cut off
    # a partial replay plays fewer steps than the bag has: no count, the idle rule applies
    flush["idle"] = 1.0
    res = run_pipeline(make_config(d, grace=60.0, flush=flush, replay_args=["--playback-duration", "0.5"],
                                   name="_partial"))
    assert res.returncode == 0, res.stdout + res.stderr
    assert "steps of the bag" not in res.stdout and "quiet for 1 s" in res.stdout, res.stdout


def test_node_dying_fails_the_pipeline(setup):
    d, _ = setup
    t0 = time.monotonic()
    res = run_pipeline(make_config(d, die_after=5, record=False, rate=0.5))
    assert res.returncode == 1, res.stdout + res.stderr
    assert "fake_filter died unexpectedly (exit code 3)" in res.stdout
    assert time.monotonic() - t0 < 30  # did not wait for the 2 s-at-0.5x replay to end


def test_sigint_stops_all_children(setup, tmp_path):
    d, _ = setup
    long_bag = tmp_path / "long"
    write_test_bag(long_bag, seconds=30.0, tactile_hz=20)
    cfg = make_config(d, record=True, rate=1.0, bag=long_bag)
    proc = subprocess.Popen([sys.executable, "-m", "cmlf_ros.tools.pipeline", "--config", str(cfg)], env=env(),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    end = time.monotonic() + 40
    while time.monotonic() < end:  # wait until the replay plays
        line = proc.stdout.readline()
        lines.append(line)
        if "[replay]" in line and "playing" in line:
            break
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    rest, _ = proc.communicate(timeout=40)
    out = "".join(lines) + rest
    assert proc.returncode == 130, out
    assert "SIGINT received: stopping all processes" in out
    for name in ("replay", "record", "fake_filter"):
        assert f"[pipeline] {name}: " in out, name
    # no child left behind: nothing with our config / bag on the command line
    ps = subprocess.run(["ps", "-eo", "pid,args"], capture_output=True, text=True).stdout
    assert str(long_bag) not in ps and str(d / "fake_filter.py") not in ps
    # the recorder closed its bag properly (metadata written) on the way out
    assert (d / "out" / "metadata.yaml").exists()


def test_config_errors(setup, tmp_path):
    d, _ = setup
    bad = tmp_path / "bad.yaml"
    bad.write_text("pipeline:\n  nodes:\n    - name: x\n      package: no_such_pkg\n      executable: nope\n")
    res = run_pipeline(bad)
    assert res.returncode == 2 and "not found" in res.stderr
    res = run_pipeline(tmp_path / "missing.yaml")
    assert res.returncode == 2 and "config file not found" in res.stderr


def test_children_die_with_a_killed_pipeline(setup, tmp_path):
    d, _ = setup
    long_bag = tmp_path / "long2"
    write_test_bag(long_bag, seconds=30.0, tactile_hz=20)
    cfg = make_config(d, record=False, rate=1.0, bag=long_bag)
    proc = subprocess.Popen([sys.executable, "-m", "cmlf_ros.tools.pipeline", "--config", str(cfg)], env=env(),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    end = time.monotonic() + 40
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if "[replay]" in line and "playing" in line:
            break
    proc.kill()  # SIGKILL: no chance to clean up
    proc.wait(timeout=10)
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        ps = subprocess.run(["ps", "-eo", "pid,args"], capture_output=True, text=True).stdout
        if str(long_bag) not in ps and str(d / "fake_filter.py") not in ps:
            break
        time.sleep(0.3)
    else:
        raise AssertionError("children outlived the killed pipeline:\n" + ps)
