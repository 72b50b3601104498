"""The replay executable as a real process over DDS, checked by a real subscriber process
(or an rclpy node in this test process for the services)."""
import json
import signal
import subprocess
import time

import pytest

from test_replay_util import (T0, assert_same, popen_module, popen_probe, run_module, same_payload, single_file,
                              wait_ready, write_test_bag)

MOD = "cmlf_ros.tools.replay"
TYPES = {
    "/tactile/left/state": ("cmlf_msgs/msg/TactileSensorState", "best_effort"),
    "/tactile/right/state": ("cmlf_msgs/msg/TactileSensorState", "best_effort"),
    "/gripper/action": ("cmlf_msgs/msg/InteractionAction", "reliable"),
    "/chatter": ("std_msgs/msg/String", "reliable"),
    "/camera/color/camera_info": ("sensor_msgs/msg/CameraInfo", "latched"),
}


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    d = tmp_path_factory.mktemp("rb")
    written = write_test_bag(d / "bag", seconds=1.0, unknown_type=True)
    return d / "bag", written


def play_with_probe(tmp_path, bag_path, replay_args, topics, seconds=20.0, until=None, clock=False):
    out = tmp_path / "probe.json"
    probe = popen_probe(out, topics, seconds=seconds, until=until, clock=clock)
    try:
        wait_ready(probe)
        stats = tmp_path / "stats.json"
        res = run_module(MOD, str(bag_path), "--wait-for-subscribers", *topics, "--wait-timeout", "15",
                         "--stats-json", str(stats), *replay_args, timeout=60)
        probe.wait(timeout=seconds + 15)
    finally:
        if probe.poll() is None:
            probe.kill()
    return res, json.loads(out.read_text()), json.loads(stats.read_text()) if stats.exists() else None


def test_every_message_arrives_identical_and_clock_advances(tmp_path, bag):
    path, written = bag
    n = sum(len(written[t]) for t in TYPES)
    # --reliable-topics: the reliable subscription on /tactile/right/state only matches if it works
    topics = {**TYPES, "/tactile/right/state": (TYPES["/tactile/right/state"][0], "reliable")}
    res, got, stats = play_with_probe(tmp_path, path, ["--progress-period", "0.2", "--reliable-topics",
                                                       "/tactile/right/*"], topics, until=n, clock=True)
    assert res.returncode == 0, res.stderr
    for topic, (_, kind) in topics.items():
        assert_same(got[topic], [raw for _, raw in written[topic]], topic, kind == "best_effort")
    # the unknown type is skipped and listed, the rest played
    assert "/mystery" in res.stderr and "unknown message type nonexistent_msgs/msg/Mystery" in res.stderr
    assert stats["messages"] == n and stats["skipped"]
    assert "[replay]" in res.stderr and "msg/s" in res.stderr  # progress line
    # /clock: non-decreasing, spans the bag, advances at ~1x wall time
    clk = got["/clock"]
    vals = [c for _, c in clk]
    assert vals == sorted(vals) and len(vals) > 20
    assert vals[0] >= T0 and vals[-1] >= T0 + 900_000_000
    moving = [(w, c) for w, c in clk if T0 + 100_000_000 < c < T0 + 900_000_000]
    (w0, c0), (w1, c1) = moving[0], moving[-1]
    assert (c1 - c0) / 1e9 == pytest.approx(w1 - w0, rel=0.5)  # loose: receive times on a loaded machine


def test_topic_filters_qos_override_and_rate_2x_on_db3(tmp_path):
    written = write_test_bag(tmp_path / "d", seconds=2.0, storage="db3")
    (tmp_path / "qos.yaml").write_text("/tactile/left/*: {reliability: reliable, depth: 2000}\n")
    # /tactile/left/state was recorded best effort; a reliable subscription only matches a
    # reliable publisher, so data arrives only if the override works - and then all of it
    want = {"/chatter": TYPES["/chatter"], "/gripper/action": TYPES["/gripper/action"],
            "/tactile/left/state": (TYPES["/tactile/left/state"][0], "reliable")}
    res, got, stats = play_with_probe(
        tmp_path, single_file(tmp_path / "d"),
        ["--rate", "2", "--topics", "/chatter", "/gripper/action", "/tactile/*", "--exclude-topics",
         "/tactile/right/state", "--qos-profile-overrides-path", str(tmp_path / "qos.yaml")],
        {**want, "/tactile/right/state": TYPES["/tactile/right/state"]}, seconds=6.0)
    assert res.returncode == 0, res.stderr
    for topic in want:
        assert_same(got[topic], [raw for _, raw in written[topic]], topic)
    assert not got.get("/tactile/right/state") and not got.get("/camera/color/camera_info")
    # 2 s of bag at 2x: ~1 s (loose bound)
    assert stats["elapsed_s"] == pytest.approx(1.0, rel=0.3)
    assert stats["timing_error_ms"]["p50"] < 2.0


def test_start_offset_and_duration_select_messages(tmp_path, bag):
    path, written = bag
    topics = {k: TYPES[k] for k in ("/chatter", "/gripper/action")}
    res, got, stats = play_with_probe(tmp_path, path, ["--start-offset", "0.25", "--playback-duration", "0.5",
                                                       "--max-rate"], topics, seconds=6.0)
    assert res.returncode == 0, res.stderr
    lo, hi = T0 + 250_000_000, T0 + 750_000_000
    for topic in topics:
        exp = [raw for t, raw in written[topic] if lo <= t < hi]
        assert exp
        assert_same(got[topic], exp, topic, TYPES[topic][1] == "best_effort")


def test_latched_topic_reaches_late_subscriber(tmp_path, bag):
    path, _ = bag
    rp = popen_module(MOD, str(path), "--keep-alive", "-q", "--no-wait", "--topics", "/camera/color/camera_info",
                      "/chatter")
    try:
        time.sleep(2.5)  # played to the end (1 s bag) before anyone subscribes
        out = tmp_path / "late.json"
        probe = popen_probe(out, {"/camera/color/camera_info": TYPES["/camera/color/camera_info"],
                                  "/chatter": TYPES["/chatter"]}, seconds=8.0, until=1)
        probe.wait(timeout=25)
        got = json.loads(out.read_text())
        assert len(got["/camera/color/camera_info"]) == 1
        assert not got.get("/chatter")  # volatile: nothing for a late subscriber
    finally:
        rp.send_signal(signal.SIGINT)
        rc = rp.wait(timeout=15)
    assert rc == 0  # --keep-alive ends normally on SIGINT


def test_pause_resume_and_set_rate_services(tmp_path):
    import rclpy
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from std_srvs.srv import Trigger

    write_test_bag(tmp_path / "p", seconds=30.0, tactile_hz=10)
    rclpy.init()
    node = rclpy.create_node("replay_test_client")
    got = []
    from std_msgs.msg import String
    node.create_subscription(String, "/chatter", lambda m: got.append(m.data), 1000)
    rp = popen_module(MOD, str(tmp_path / "p"), "--start-paused", "--topics", "/chatter", "-q")
    try:
        def call(srv_type, name, req=None, timeout=15.0):
            cli = node.create_client(srv_type, name)
            assert cli.wait_for_service(timeout_sec=timeout), name
            fut = cli.call_async(req or srv_type.Request())
            rclpy.spin_until_future_complete(node, fut, timeout_sec=timeout)
            node.destroy_client(cli)
            return fut.result()

        def spin_for(s):
            end = time.monotonic() + s
            while time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.05)

        assert call(Trigger, "/replay/pause").success is False  # already paused
        spin_for(1.0)
        assert got == []  # paused: nothing published
        assert call(Trigger, "/replay/resume").success
        spin_for(1.2)
        assert 5 <= len(got) <= 20  # ~10 Hz
        assert call(Trigger, "/replay/pause").success
        spin_for(0.3)
        n = len(got)
        spin_for(1.0)
        assert len(got) == n
        req = SetParameters.Request()
        req.parameters = [Parameter(name="rate", value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                                       double_value=0.0))]
        assert call(SetParameters, "/replay/set_rate", req).results[0].successful
        assert call(Trigger, "/replay/resume").success
        end = time.monotonic() + 20  # max rate: the remaining ~28 s play at once
        while rp.poll() is None and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.02)
        spin_for(0.5)
        assert rp.poll() == 0
        assert len(got) == 300
        assert got == [f"hello {i}" for i in range(300)]
    finally:
        if rp.poll() is None:
            rp.kill()
        node.destroy_node()
        rclpy.try_shutdown()


def test_missing_path_exits_nonzero_with_message(tmp_path, bag):
    res = run_module(MOD, str(tmp_path / "no_such_bag"), timeout=30)
    assert res.returncode == 3
    assert "bag not found" in res.stderr and "no_such_bag" in res.stderr
    res = run_module(MOD, str(bag[0]), "--qos-profile-overrides-path", str(tmp_path / "missing.yaml"), timeout=30)
    assert res.returncode == 2 and "QoS overrides file not found" in res.stderr


def test_corrupt_and_truncated_bags_never_hang(tmp_path):
    full = write_test_bag(tmp_path / "big", seconds=6.0)
    data = single_file(tmp_path / "big").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    res = run_module(MOD, str(cut), "--max-rate", "-q", "--no-wait", "--stats-json", str(tmp_path / "s.json"),
                     timeout=60)
    assert res.returncode == 0, res.stderr
    assert "damaged MCAP" in res.stderr and "skipped" in res.stderr
    stats = json.loads((tmp_path / "s.json").read_text())
    assert 0 < stats["messages"] < sum(map(len, full.values()))
    res = run_module(MOD, str(cut), "--max-rate", "-q", "--no-wait", "--strict", timeout=60)
    assert res.returncode == 5
    for name, blob in [("junk.mcap", b"\x89MCAP0\r\n" + bytes(range(256)) * 10), ("junk.db3", b"garbage" * 100),
                       ("head.mcap", data[:100])]:
        (tmp_path / name).write_bytes(blob)
        res = run_module(MOD, str(tmp_path / name), "--max-rate", timeout=60)
        assert res.returncode == 4, (name, res.stderr)
        assert "bag unreadable" in res.stderr


def test_loop_repeats_until_sigint(tmp_path, bag):
    path, written = bag
    out = tmp_path / "loop.json"
    probe = popen_probe(out, {"/chatter": TYPES["/chatter"]}, seconds=20.0, until=25)
    try:
        wait_ready(probe)
        rp = popen_module(MOD, str(path), "--loop", "--rate", "4", "-q", "--topics", "/chatter",
                          "--wait-for-subscribers", "/chatter", "--stats-json", str(tmp_path / "s.json"))
        probe.wait(timeout=30)  # 25 messages = 2.5 passes of the 10-message topic
        rp.send_signal(signal.SIGINT)
        rp.wait(timeout=15)
    finally:
        for p in (probe, rp):
            if p.poll() is None:
                p.kill()
    assert rp.returncode == 130
    got = json.loads(out.read_text())["/chatter"]
    one = [raw for _, raw in written["/chatter"]]
    assert all(same_payload(h, one[i % 10]) for i, (_, h) in enumerate(got[:25]))
    stats = json.loads((tmp_path / "s.json").read_text())
    assert stats["interrupted"] and stats["loops"] >= 2



def test_start_on_stdin_plays_only_after_the_start_line(tmp_path, bag):
    """What the pipeline does: start the replay with the nodes and release it later. Nothing
    is played before the line; EOF instead of a line exits without playing."""
    path, written = bag
    out = tmp_path / "go.json"
    probe = popen_probe(out, {"/chatter": TYPES["/chatter"]}, seconds=25.0, until=len(written["/chatter"]))
    rp = None
    try:
        wait_ready(probe)
        stats = tmp_path / "stats.json"
        rp = popen_module(MOD, str(path), "--start-on-stdin", "-q", "--topics", "/chatter", "--wait-for-subscribers",
                          "/chatter", "--stats-json", str(stats), stdin=subprocess.PIPE)
        time.sleep(3.0)                       # matched and waiting: nothing may arrive yet
        t_go = time.time()
        rp.stdin.write("go\n")
        rp.stdin.close()
        err = rp.stderr.read()
        rp.wait(timeout=30)
        probe.wait(timeout=30)
    finally:
        for p in (probe, rp):
            if p is not None and p.poll() is None:
                p.kill()
    assert rp.returncode == 0, err
    got = json.loads(out.read_text())["/chatter"]
    assert len(got) == len(written["/chatter"]) and min(w for w, _ in got) >= t_go
    assert "start line received after" in err
    assert json.loads(stats.read_text())["messages"] == len(written["/chatter"])
    # stdin closed without a line (its parent went away): no playback, exit 130
    rp = popen_module(MOD, str(path), "--start-on-stdin", "-q", "--stats-json", str(tmp_path / "eof.json"),
                      stdin=subprocess.PIPE)
    rp.stdin.close()
    err = rp.stderr.read()
    rp.wait(timeout=30)
    assert rp.returncode == 130 and "stdin closed before a start line; not playing" in err
    assert json.loads((tmp_path / "eof.json").read_text())["messages"] == 0
