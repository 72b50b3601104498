"""The record executable: a topic that appears late, latched + best-effort QoS recorded as
offered, bags read back in rosbags and mcap, sqlite3 storage, output-exists handling."""
import signal
import time

from test_replay_util import popen_module, run_module, same_payload, write_test_bag

REC = "cmlf_ros.nodes.record_node"


def _record_while_replaying(tmp_path, bag, out, *rec_args):
    rec = popen_module(REC, "-o", str(out), "--topics", "/camera/color/camera_info", "/tactile/left/state",
                       "/chatter", "/not/published", *rec_args)
    try:
        time.sleep(1.0)  # the topics do not exist yet: the recorder must pick them up when they appear
        # the recorder subscribes once it sees the publishers: the replay waits for it
        res = run_module("cmlf_ros.nodes.replay_node", str(bag), "-q", "--wait-for-subscribers",
                         "/camera/color/camera_info", "/tactile/left/state", "/chatter", "--wait-timeout", "30",
                         "--delay", "0.5", timeout=90)
        assert res.returncode == 0, res.stderr
        time.sleep(0.5)
    finally:
        rec.send_signal(signal.SIGINT)
        _, err = rec.communicate(timeout=20)
    assert rec.returncode == 0, err
    return err


def test_record_mcap_reads_back(tmp_path):
    written = write_test_bag(tmp_path / "in", seconds=1.0)
    out = tmp_path / "rec"
    err = _record_while_replaying(tmp_path, tmp_path / "in", out)
    assert "wrote" in err and "/chatter: 10" in err
    from rosbags.highlevel import AnyReader
    from cmlf_ros.bagio.typestore import typestore
    with AnyReader([out], default_typestore=typestore()) as r:
        conns = {c.topic: c for c in r.connections}
        assert set(conns) == {"/camera/color/camera_info", "/tactile/left/state", "/chatter"}
        q = {t: c.ext.offered_qos_profiles[0] for t, c in conns.items()}
        assert q["/camera/color/camera_info"].durability.name == "TRANSIENT_LOCAL"
        assert q["/tactile/left/state"].reliability.name == "BEST_EFFORT"
        got = {}
        for c, t, raw in r.messages():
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


def test_record_sqlite3_and_output_exists(tmp_path):
    write_test_bag(tmp_path / "in", seconds=0.5)
    out = tmp_path / "rec"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    res = run_module(REC, "-o", str(out), timeout=30)
    assert res.returncode == 1 and "exists" in res.stderr
    res = run_module(REC, "-o", str(out), "--overwrite", timeout=30)
    assert res.returncode == 1 and "not a rosbag2 directory" in res.stderr
    out2 = tmp_path / "rec2"
    _record_while_replaying(tmp_path, tmp_path / "in", out2, "--storage", "sqlite3")
    from cmlf_ros.bagio.reader import BagReader
    with BagReader(out2) as r:
        assert r.topics["/chatter"].count == 5
        assert next(out2.glob("*.db3"))
