"""Replay of a bag written by the simulator (cmlf_ros.sim.bag_writer): every topic the bag
holds arrives with the recorded bytes, latched topics included, /clock follows bag time."""
import json

import pytest

from test_replay_util import assert_same, popen_probe, run_module, wait_ready

@pytest.fixture(scope="module")
def simbag(tmp_path_factory):
    from cmlf_ros.sim.bag_writer import write_episode_bag
    from cmlf_ros.core.catalog import get_object
    from cmlf_ros.sim.episode import simulate_episode
    from cmlf_ros.sim.protocol import get_config

    ep = simulate_episode(get_object("cube_h150_t2"), get_config(0), seed=1, frame_rate_hz=3.0, duration_scale=0.1)
    return write_episode_bag(ep, tmp_path_factory.mktemp("sim") / "episode")


def test_sim_bag_replays_byte_identical(simbag, tmp_path):
    from cmlf_ros.bagio.reader import BagReader, replay_qos

    with BagReader(simbag) as r:
        assert not r.skipped
        t_lo = r.start_ns
        t_hi = r.start_ns + 1_500_000_000
        recorded = {}
        for topic, _, raw in r.messages(stop_ns=t_hi):
            recorded.setdefault(topic, []).append(bytes(raw))
        topics = {}
        for name, info in r.topics.items():
            q = replay_qos(info.qos)
            topics[name] = (info.msgtype, "latched" if q.latched else ("reliable" if q.reliable else "best_effort"))
    assert "/tactile/right/state" in recorded and "/camera/color/camera_info" in recorded
    out = tmp_path / "probe.json"
    want = {k: v for k, v in topics.items() if k in recorded}
    probe = popen_probe(out, want, seconds=20, until=sum(map(len, recorded.values())), clock=True)
    try:
        wait_ready(probe)
        res = run_module("cmlf_ros.tools.replay", str(simbag), "--playback-duration", "1.5",
                         "-q", "--wait-for-subscribers", *want, "--wait-timeout", "15", timeout=60)
        probe.wait(timeout=40)
    finally:
        if probe.poll() is None:
            probe.kill()
    assert res.returncode == 0, res.stderr
    got = json.loads(out.read_text())
    for topic, msgs in recorded.items():
        assert_same(got.get(topic, []), msgs, topic, want[topic][1] == "best_effort")
    clk = [c for _, c in got["/clock"]]
    assert clk == sorted(clk) and t_lo <= clk[0] and clk[-1] <= t_hi
