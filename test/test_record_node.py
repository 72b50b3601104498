"""The record executable: topics that appear after it started, latched + best-effort QoS
recorded as offered, MCAP and sqlite3 bags that read back in rosbags and mcap, output-exists
handling. Two recorders (MCAP, sqlite3) record the same replay."""
import signal

import pytest

from test_replay_util import popen_module, run_module, same_payload, write_test_bag

REC = "cmlf_ros.nodes.record_node"
TOPICS = ["/camera/color/camera_info", "/tactile/left/state", "/chatter"]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    written = write_test_bag(d / "in", seconds=1.0)
    recs = {
        "mcap": popen_module(REC, "-o", str(d / "rec_mcap"), "--topics", *TOPICS, "/not/published"),
        "sqlite3": popen_module(REC, "-o", str(d / "rec_db3"), "--storage", "sqlite3", "--topics", *TOPICS,
                                "--ros-args", "-r", "__node:=record2"),
    }
    try:
        # the topics appear only now; the recorders subscribe when they see the publishers and
        # the replay waits for those subscriptions
        res = run_module("cmlf_ros.tools.replay", str(d / "in"), "-q", "--wait-for-subscribers",
                         *[f"{t}:2" for t in TOPICS],  # both recorders
                         "--wait-timeout", "30", timeout=90)
        assert res.returncode == 0, res.stderr
    finally:
        errs = {}
        for k, p in recs.items():
            p.send_signal(signal.SIGINT)
            errs[k] = p.communicate(timeout=20)[1]
    for k, p in recs.items():
        assert p.returncode == 0, errs[k]
    return d, written, errs


def test_record_mcap_reads_back(recorded):
    d, written, errs = recorded
    out = d / "rec_mcap"
    assert "wrote" in errs["mcap"] and "/chatter: 10" in errs["mcap"]
    from rosbags.highlevel import AnyReader
    from cmlf_ros.bagio.typestore import typestore
    with AnyReader([out], default_typestore=typestore()) as r:
        conns = {c.topic: c for c in r.connections}
        assert set(conns) == set(TOPICS)
        q = {t: c.ext.offered_qos_profiles[0] for t, c in conns.items()}
        assert q["/camera/color/camera_info"].durability.name == "TRANSIENT_LOCAL"
        assert q["/tactile/left/state"].reliability.name == "BEST_EFFORT"
        got = {}
        for c, _, raw in r.messages():
            got.setdefault(c.topic, []).append(raw)
            r.deserialize(raw, c.msgtype)  # decodes with the stored definition
    for topic in conns:
        rec = got[topic]
        assert len(rec) == len(written[topic]), topic
        assert all(same_payload(bytes(a).hex(), b) for a, (_, b) in zip(rec, written[topic]))
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    (f,) = out.glob("*.mcap")
    with f.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        n = sum(1 for _ in reader.iter_decoded_messages())
        schemas = {s.name for s in reader.get_summary().schemas.values()}
    assert n == sum(len(v) for v in got.values())
    assert "cmlf_msgs/msg/TactileSensorState" in schemas


def test_record_sqlite3(recorded):
    d, written, _ = recorded
    from cmlf_ros.bagio.reader import BagReader
    with BagReader(d / "rec_db3") as r:
        assert r.topics["/chatter"].count == len(written["/chatter"])
        assert r.topics["/camera/color/camera_info"].latched
        assert next((d / "rec_db3").glob("*.db3"))


def test_output_exists(tmp_path):
    out = tmp_path / "rec"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    res = run_module(REC, "-o", str(out), timeout=30)
    assert res.returncode == 1 and "exists" in res.stderr
    res = run_module(REC, "-o", str(out), "--overwrite", timeout=30)
    assert res.returncode == 1 and "not a rosbag2 directory" in res.stderr
