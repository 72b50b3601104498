"""bagio.reader on small bags written with rosbags: dir / .mcap / .db3, filters, time window,
QoS, damaged files."""
from pathlib import Path

import pytest

from cmlf_ros.bagio.reader import (BagCorruptError, BagFormatError, BagNotFoundError, BagReader,
                                   QosProfile, apply_qos_override, replay_qos)
from test_replay_util import T0, single_file, write_test_bag


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("bags")
    m = write_test_bag(d / "m", seconds=1.0, unknown_type=True)
    s = write_test_bag(d / "s", seconds=1.0, storage="db3")
    return d, m, s


def _read(path, **kw):
    with BagReader(path) as r:
        out = {}
        last = 0
        for topic, t, raw in r.messages(**kw):
            assert t >= last
            last = t
            out.setdefault(topic, []).append((t, bytes(raw)))
        return r, out


@pytest.mark.parametrize("which", ["dir_mcap", "file_mcap", "dir_db3", "file_db3"])
def test_reads_everything_in_time_order(bags, which):
    d, m, s = bags
    path = {"dir_mcap": d / "m", "file_mcap": single_file(d / "m"), "dir_db3": d / "s",
            "file_db3": single_file(d / "s")}[which]
    expected = m if "mcap" in which else s
    r, got = _read(path)
    assert got == expected
    assert r.start_ns == T0 and r.message_count == sum(map(len, expected.values()))
    assert r.topics["/tactile/left/state"].msgtype == "cmlf_msgs/msg/TactileSensorState"
    assert r.topics["/tactile/left/state"].count == 600
    cam = r.topics["/camera/color/camera_info"]
    assert cam.latched and cam.qos[0] == QosProfile("reliable", "transient_local", "keep_last", 1)
    assert r.topics["/tactile/left/state"].qos[0].reliability == "best_effort"
    assert not r.skipped


def test_filters_and_window(bags):
    d, m, _ = bags
    _, got = _read(d / "m", topics=["/tactile/*", "/chatter"], exclude=["/tactile/right/state"])
    assert set(got) == {"/tactile/left/state", "/chatter"}
    lo, hi = T0 + 300_000_000, T0 + 600_000_000
    _, got = _read(d / "m", topics=["/chatter"], start_ns=lo, stop_ns=hi)
    assert got["/chatter"] == [x for x in m["/chatter"] if lo <= x[0] < hi] and len(got["/chatter"]) == 3


def test_qos_parsing_from_rosbag2_yaml_string():
    text = ("- history: 1\n  depth: 5\n  reliability: 2\n  durability: 1\n  deadline: {sec: 0, nsec: 0}\n"
            "  lifespan: {sec: 0, nsec: 0}\n  liveliness: 1\n  liveliness_lease_duration: {sec: 0, nsec: 0}\n"
            "  avoid_ros_namespace_conventions: false\n")
    (q,) = QosProfile.parse(text)
    assert q == QosProfile("best_effort", "transient_local", "keep_last", 5)
    assert QosProfile.parse([{"reliability": "reliable", "durability": "volatile", "depth": 3}])[0].depth == 3
    assert QosProfile.parse("") == [] and QosProfile.parse(": not yaml [") == []
    a, b = QosProfile("reliable", "transient_local", depth=1), QosProfile("best_effort", "volatile", depth=7)
    assert replay_qos([a]).latched and replay_qos([a], min_depth=50).depth == 50
    mixed = replay_qos([a, b])
    assert not mixed.latched and mixed.reliability == "best_effort" and mixed.depth == 7
    o = apply_qos_override(mixed, {"reliability": "reliable", "depth": 1000, "durability": 1})
    assert o == QosProfile("reliable", "transient_local", "keep_last", 1000)


def test_errors(tmp_path):
    with pytest.raises(BagNotFoundError, match="does not exist"):
        BagReader(tmp_path / "nope")
    (tmp_path / "x.txt").write_text("hi")
    with pytest.raises(BagFormatError):
        BagReader(tmp_path / "x.txt")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagFormatError):
        BagReader(tmp_path / "empty")
    (tmp_path / "g.mcap").write_bytes(b"\x89MCAP0\r\n" + b"x" * 1000)
    with pytest.raises(BagCorruptError):
        BagReader(tmp_path / "g.mcap")
    (tmp_path / "g.db3").write_bytes(b"SQLite format 3\x00" + b"\x00" * 500)
    with pytest.raises(BagCorruptError):
        BagReader(tmp_path / "g.db3")


def test_truncated_mcap_plays_readable_prefix(tmp_path):
    full = write_test_bag(tmp_path / "big", seconds=6.0)  # several 1 MB chunks
    data = single_file(tmp_path / "big").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 6 // 10])
    r, got = _read(cut)
    n = sum(map(len, got.values()))
    assert 0 < n < sum(map(len, full.values()))
    assert r.skipped and "damaged MCAP" in r.skipped[0].reason
    for topic, msgs in got.items():  # a correct prefix of every topic
        assert msgs == full[topic][: len(msgs)]
    assert r.topics["/camera/color/camera_info"].latched  # QoS from the channel metadata


def test_directory_with_broken_metadata_falls_back(tmp_path):
    full = write_test_bag(tmp_path / "b", seconds=0.5)
    (tmp_path / "b" / "metadata.yaml").write_text("rosbag2_bagfile_information: [broken\n")
    r, got = _read(tmp_path / "b")
    assert got == full
    assert "metadata.yaml" in r.skipped[0].what


def test_process_prefetch_same_messages(bags, tmp_path):
    from cmlf_ros.bagio.prefetch import ProcessPrefetch
    d, m, _ = bags
    p = ProcessPrefetch(d / "m", topics=["/chatter", "/tactile/*"], exclude=["/tactile/right/state"],
                        start_ns=T0 + 200_000_000)
    p.prime()
    got = list(p)
    p.close()
    assert p.error is None
    exp = sorted([(tp, t, raw) for tp in ("/chatter", "/tactile/left/state") for t, raw in m[tp]
                  if t >= T0 + 200_000_000], key=lambda x: x[1])
    assert [(tp, t) for tp, t, _ in got] == [(tp, t) for tp, t, _ in exp]
    assert [raw for *_, raw in got] == [raw for *_, raw in exp]
    p = ProcessPrefetch(tmp_path / "nope")
    p.prime()
    assert list(p) == [] and "bag not found" in str(p.error)
    p.close()


def _rosbags_messages(path, topics=None, start=None, stop=None):
    """What rosbags' own reader yields: [(stamp, topic, bytes)]."""
    from rosbags.rosbag2 import Reader

    with Reader(Path(path)) as r:
        conns = [c for c in r.connections if topics is None or c.topic in topics]
        return [(t, c.topic, bytes(raw)) for c, t, raw in r.messages(conns, start=start, stop=stop)]


@pytest.mark.parametrize("which", ["bundled_dir", "bundled_file", "test_dir"])
def test_chunk_reader_yields_what_rosbags_yields(bags, which):
    """An indexed MCAP is read chunk by chunk (bagio.mcap_chunks): the same messages, bytes and
    order as rosbags, for every topic, a topic subset and a time window."""
    from test_replay_util import REPO

    bundled = REPO / "bags" / "cylinder_h120_t0__c05__r0"
    path = {"bundled_dir": bundled, "bundled_file": single_file(bundled), "test_dir": bags[0] / "m"}[which]
    with BagReader(path) as r:
        assert r._sources[0]._chunks is not None          # the chunk reader is what runs
        got = list(r.messages())
        assert all(type(raw) is bytes for *_, raw in got)   # what Publisher.publish takes (not a memoryview)
        got = [(t, tp, raw) for tp, t, raw in got]
        ref = _rosbags_messages(path)
        assert got == ref and len(got) == r.message_count
        lo, hi = ref[len(ref) // 5][0], ref[len(ref) // 2][0]
        sel = ["/tactile/left/state", "/gripper/action"]
        got = [(t, tp, bytes(raw)) for tp, t, raw in r.messages(topics=sel, start_ns=lo, stop_ns=hi)]
        assert got == _rosbags_messages(path, set(sel), lo, hi) and got


def test_overlapping_chunks_are_read_by_rosbags(tmp_path):
    """Chunks that overlap in time (a writer that wrote one topic ahead of another) need a
    merge: the chunk reader declines and rosbags reads the file, in time order."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from cmlf_ros.bagio.mcap_chunks import chunk_plan
    from cmlf_ros.bagio.typestore import typestore

    ts = typestore()
    String = ts.types["std_msgs/msg/String"]
    path = tmp_path / "overlap"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        a = w.add_connection("/a", String.__msgtype__, typestore=ts)
        b = w.add_connection("/b", String.__msgtype__, typestore=ts)
        big = "x" * 300_000   # > 1 MB of /a first: several chunks
        for i in range(8):
            w.write(a, T0 + i * 10**8, ts.serialize_cdr(String(big), String.__msgtype__))
        for i in range(8):   # then /b over the same seconds
            w.write(b, T0 + 5 * 10**7 + i * 10**8, ts.serialize_cdr(String(f"b{i}"), String.__msgtype__))
    assert chunk_plan(single_file(path)) is None
    with BagReader(path) as r:
        assert r._sources[0]._chunks is None
        got = [(t, tp) for tp, t, _ in r.messages()]
    assert got == sorted(got) and len(got) == 16
    assert got == [(t, tp) for t, tp, _ in _rosbags_messages(path)]


def test_damaged_chunk_plays_the_chunks_before_it(tmp_path):
    """A damaged chunk record (here its header; the summary is intact) ends the read there:
    the chunks before it play, and BagReader.skipped says where it stopped. (The test bag's
    chunks are uncompressed and, as rosbags writes them, without a checksum, so damage inside
    a message's bytes would go unnoticed, by rosbags too.)"""
    from cmlf_ros.bagio.mcap_chunks import chunk_plan

    full = write_test_bag(tmp_path / "big", seconds=6.0)   # several 1 MB chunks
    f = single_file(tmp_path / "big")
    plan = chunk_plan(f)
    assert plan is not None and len(plan.chunks) >= 3
    third = plan.chunks[2]
    data = bytearray(f.read_bytes())
    data[third.offset] = 0x00   # the chunk's opcode
    f.write_bytes(bytes(data))
    r, got = _read(f)
    n = sum(map(len, got.values()))
    assert 0 < n < sum(map(len, full.values()))
    for topic, msgs in got.items():   # a correct prefix of every topic
        assert msgs == full[topic][: len(msgs)]
    assert len(r.skipped) == 1 and "read error after" in r.skipped[0].reason
    assert f"byte {third.offset}" in r.skipped[0].reason
