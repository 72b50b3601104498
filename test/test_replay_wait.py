"""The replay waits for the bag's topics to have their subscribers before it plays: the rule
(bagio.subscriber_wait, with a fake clock) and the replay started before its subscriber, with
no wait flags."""
from __future__ import annotations

import json

from cmlf_ros.bagio.subscriber_wait import NODE_SUBSCRIBERS, SubscriberWait, default_wanted, parse_wanted
from test_replay_util import assert_same, popen_module, popen_probe, wait_ready, write_test_bag

MOD = "cmlf_ros.tools.replay"


class FakeClock:
    def __init__(self):
        self.ns = 0

    def __call__(self) -> int:
        return self.ns

    def advance(self, s: float) -> None:
        self.ns += int(s * 1e9)


def test_waits_for_every_count_then_settles():
    clock, counts = FakeClock(), {"/a": 0, "/b": 0}
    w = SubscriberWait({"/a": 1, "/b": 2}, counts.get, timeout_s=5.0, settle_s=0.5, time_fn=clock)
    assert not w.done()
    counts.update({"/a": 1, "/b": 1})
    clock.advance(1.0)
    assert not w.done() and w.result().missing == ["/b (1 of 2)"]
    counts["/b"] = 2
    assert not w.done()              # matched now: settling
    clock.advance(0.3)
    counts["/a"] = 0                 # went away again: the settle time starts over
    assert not w.done()
    counts["/a"] = 1
    assert not w.done()
    clock.advance(0.5)
    assert w.done() and w.result().missing == [] and w.result().waited_s == 1.8


def test_gives_up_at_the_timeout_and_says_what_was_missing():
    clock = FakeClock()
    w = SubscriberWait({"/gripper/action": 4}, lambda t: 3, timeout_s=2.0, time_fn=clock)
    clock.advance(1.9)
    assert not w.done()
    clock.advance(0.1)
    assert w.done() and w.result().missing == ["/gripper/action (3 of 4)"]


def test_default_and_explicit_wanted_counts():
    played = ["/gripper/action", "/tactile/left/state", "/mocap/object_pose", "/camera/color/image_raw/compressed"]
    assert default_wanted(played) == {"/gripper/action": 4, "/tactile/left/state": 1,
                                      "/camera/color/image_raw/compressed": 1}
    assert NODE_SUBSCRIBERS["/gripper/pose"] == 2
    wanted, ignored = parse_wanted(["/gripper/action:2", "/gripper/action", "/clock", "/nope:3"],
                                   ["/gripper/action", "/clock"])
    assert wanted == {"/gripper/action": 2, "/clock": 1} and ignored == ["/nope:3"]


def test_replay_started_before_its_subscriber_loses_nothing(tmp_path):
    """`replay BAG` with no wait flags, its subscriber started after it: the replay waits for the
    tactile topics' subscriber (the default wait), so the first samples arrive too."""
    written = write_test_bag(tmp_path / "bag", seconds=1.0)
    topics = {"/tactile/left/state": ("cmlf_msgs/msg/TactileSensorState", "best_effort"),
              "/tactile/right/state": ("cmlf_msgs/msg/TactileSensorState", "best_effort")}
    n = sum(len(written[t]) for t in topics)
    rp = popen_module(MOD, str(tmp_path / "bag"), "--topics", *topics, "-q", "--wait-timeout", "60")
    out = tmp_path / "probe.json"
    probe = popen_probe(out, topics, seconds=60, until=n)
    try:
        wait_ready(probe, timeout=60)
        probe.wait(timeout=90)
        _, err = rp.communicate(timeout=60)
    finally:
        for p in (probe, rp):
            if p.poll() is None:
                p.kill()
    assert rp.returncode == 0, err
    assert "waiting up to 60 s for subscribers: /tactile/left/state:1, /tactile/right/state:1" in err
    assert "subscribers matched after" in err and "too few subscribers" not in err
    got = json.loads(out.read_text())
    for topic in topics:
        recorded = [raw for _, raw in written[topic]]
        assert_same(got[topic], recorded, topic, best_effort=True)
        assert bytes.fromhex(got[topic][0][1])[: len(recorded[0])] == recorded[0]   # the very first sample


def test_replay_without_subscribers_plays_after_the_timeout_and_says_so(tmp_path):
    write_test_bag(tmp_path / "bag", seconds=0.2)
    rp = popen_module(MOD, str(tmp_path / "bag"), "-q", "--wait-timeout", "0.5")
    _, err = rp.communicate(timeout=60)
    assert rp.returncode == 0, err
    assert "too few subscribers after" in err
    for spec in ("/gripper/action (0 of 4)", "/tactile/left/state (0 of 1)", "/camera/color/camera_info (0 of 1)"):
        assert spec in err
    assert "no subscriber (not waited for): /chatter" in err
    rp = popen_module(MOD, str(tmp_path / "bag"), "-q", "--no-wait")
    _, err = rp.communicate(timeout=60)
    assert rp.returncode == 0 and "waiting up to" not in err and "too few subscribers" not in err
