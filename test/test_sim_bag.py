"""Simulator bags: topics, rates, frames, QoS, determinism, the fast tactile CDR path, both readers
(rosbags and the independent mcap + mcap_ros2 decoder) on a fresh bag and on every committed bag; CLI."""
from __future__ import annotations

import hashlib
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from cmlf_ros.bagio.typestore import typestore
from cmlf_ros.sim import bag_writer as bw
from cmlf_ros.sim.tactile_cdr import tactile_cdr
from cmlf_ros.core.catalog import PROPERTY_NAMES, get_object
from cmlf_ros.sim.episode import simulate_episode
from cmlf_ros.sim.protocol import get_config
from cmlf_ros.tools import simulate as cli

REPO = Path(__file__).resolve().parents[1]
COMMITTED = (sorted(p for p in (REPO / "bags").iterdir() if (p / "metadata.yaml").is_file())
             if (REPO / "bags").is_dir() else [])
# the sample episodes the README, the demo and the end-to-end tests use
BUNDLED = ["cylinder_h120_t0__c05__r0", "hexagonal_prism_h175_t4__c05__r0", "surprise_2__c05__r0"]


def _episode(seed=1, rate=30.0):
    return simulate_episode(get_object("ellipsoid_h120_t3"), get_config(9), seed, duration_scale=0.05,
                            frame_rate_hz=rate)


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("simbags")
    e = _episode(1)
    a = bw.write_episode_bag(e, d / "a" / "ep")
    # determinism on 3 Hz-frame episodes (cheaper; the writer is the same)
    e3 = _episode(1, 3.0)
    b1 = bw.write_episode_bag(e3, d / "b1" / "ep")
    b2 = bw.write_episode_bag(_episode(1, 3.0), d / "b2" / "ep")
    c = bw.write_episode_bag(_episode(2, 3.0), d / "c" / "ep")
    return e, a, (b1, b2), c, e3


def _mcap(path: Path) -> Path:
    return next(path.glob("*.mcap"))


def test_same_seed_same_bytes_different_seed_differs(bags):
    _, _, (b1, b2), c, _ = bags
    h = [hashlib.sha256(_mcap(p).read_bytes()).hexdigest() for p in (b1, b2, c)]
    assert h[0] == h[1] and h[0] != h[2]
    assert (b1 / "metadata.yaml").read_text() == (b2 / "metadata.yaml").read_text()


def test_topics_rates_frames_qos(bags):
    e, a = bags[0], bags[1]
    stamps: dict[str, list[int]] = {}
    frames: dict[str, set] = {}
    with AnyReader([a], default_typestore=typestore()) as r:
        types = {c.topic: c.msgtype for c in r.connections}
        assert set(types) == set(bw.TOPICS)
        for conn in r.connections:
            prof = conn.ext.offered_qos_profiles
            assert prof, conn.topic
            durable = "TRANSIENT_LOCAL" in str(prof[0].durability)
            assert durable == (conn.topic in bw.LATCHED), conn.topic
        for conn, t, raw in r.messages():
            msg = r.deserialize(raw, conn.msgtype)
            st = msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec
            assert st == t                                 # bag time = header stamp
            stamps.setdefault(conn.topic, []).append(t)
            frames.setdefault(conn.topic, set()).add(msg.header.frame_id)
            if conn.topic == "/ground_truth/object_properties":
                assert [p.name for p in msg.properties] == list(PROPERTY_NAMES)
                assert all(p.std == 0.0 for p in msg.properties)
                assert msg.properties[3].mean == get_object("ellipsoid_h120_t3").stiffness
            if conn.topic == "/camera/depth/image_raw":
                assert msg.encoding == "16UC1" and (msg.width, msg.height) == (640, 240)
            if conn.topic == "/camera/points":
                assert [f.name for f in msg.fields] == ["x", "y", "z"] and msg.point_step == 12
    for topic, hz in (("/tactile/left/state", 600), ("/tactile/right/state", 600), ("/gripper/pose", 100),
                      (bw.JOINT_STATES_TOPIC, 100), ("/mocap/object_pose", 120), ("/gripper/action", 30),
                      (bw.COLOR_TOPIC, 30), ("/camera/depth/image_raw", 30)):
        st = np.array(stamps[topic])
        assert np.all(np.diff(st) > 0), topic
        rate = (st.size - 1) / ((st[-1] - st[0]) * 1e-9)
        assert abs(rate - hz) / hz < 0.005, (topic, rate)
    assert len(stamps["/tactile/left/state"]) == e.tactile[0].stamps_ns.size
    assert len(stamps["/camera/points"]) == len(e.clouds) and max(stamps["/camera/points"]) < e.t0_ns
    assert frames["/tactile/left/state"] == {"tactile_left"} and frames["/tactile/right/state"] == {"tactile_right"}
    assert frames["/gripper/action"] == {"tool0"} and frames["/gripper/pose"] == {"world"}
    assert frames["/camera/points"] == {"world"} and frames["/mocap/object_pose"] == {"world"}
    assert frames[bw.COLOR_TOPIC] == {"camera_color_optical_frame"}
    assert frames["/camera/color/camera_info"] == {"camera_color_optical_frame"}
    # the measured finger opening, read back into the Episode at the gripper pose's stamps
    from cmlf_ros.bagio.episode_reader import read_episode
    back, _ = read_episode(a)
    assert np.array_equal(back.width_stamps_ns, e.gripper_stamps_ns)
    assert np.array_equal(back.measured_width, e.measured_width)


def test_30hz_and_3hz_give_the_same_step_frames(bags):
    e30, e3 = bags[0], bags[4]
    st = e30.frame_stamps_ns
    assert abs((st.size - 1) / ((st[-1] - st[0]) * 1e-9) - 30.0) < 0.15
    pos = np.searchsorted(st, e3.frame_stamps_ns)
    assert len(pos) > 20 and np.array_equal(st[pos], e3.frame_stamps_ns)
    for k in (0, len(pos) // 2, len(pos) - 1):
        assert np.array_equal(e30.color[pos[k]], e3.color[k])
        assert np.array_equal(e30.depth[pos[k]], e3.depth[k], equal_nan=True)
        assert np.array_equal(e30.true_mask[pos[k]], e3.true_mask[k])
    for a, b in zip(e30.tactile, e3.tactile):
        assert np.array_equal(a.pillar_force, b.pillar_force)


def test_fast_tactile_cdr_matches_rosbags_serializer(bags):
    e = bags[0]
    s = e.tactile[1]
    ts = typestore()
    T = ts.types
    fast = tactile_cdr(s, s.frame_id)
    for i in (0, s.stamps_ns.size // 2, s.stamps_ns.size - 1):
        st = int(s.stamps_ns[i])
        pillars = [T["cmlf_msgs/msg/PillarState"](
            id=p, dx=float(s.pillar_disp[i, p, 0]), dy=float(s.pillar_disp[i, p, 1]), dz=float(s.pillar_disp[i, p, 2]),
            fx=float(s.pillar_force[i, p, 0]), fy=float(s.pillar_force[i, p, 1]), fz=float(s.pillar_force[i, p, 2]),
            in_contact=bool(s.in_contact[i, p]), slip_state=int(s.slip_state[i, p])) for p in range(9)]
        g, tq = s.global_force[i], s.global_torque[i]
        msg = T["cmlf_msgs/msg/TactileSensorState"](
            header=T["std_msgs/msg/Header"](
                stamp=T["builtin_interfaces/msg/Time"](sec=st // 10 ** 9, nanosec=st % 10 ** 9),
                frame_id=s.frame_id),
            sensor_id=s.sensor_id, pillars=pillars, gfx=float(g[0]), gfy=float(g[1]), gfz=float(g[2]),
            gtx=float(tq[0]), gty=float(tq[1]), gtz=float(tq[2]), is_contact=bool(s.is_contact[i]))
        assert bytes(ts.serialize_cdr(msg, "cmlf_msgs/msg/TactileSensorState")) == fast[i]


def _check_with_mcap(path: Path, every: int = 1) -> Counter:
    """Decode with mcap + mcap_ros2 (cmlf_msgs through the schemas stored in the bag)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    counts: Counter = Counter()
    dec = DecoderFactory()
    decoders = {}
    with open(_mcap(path), "rb") as f:
        reader = make_reader(f)
        summ = reader.get_summary()
        assert {s.name for s in summ.schemas.values()} >= {"cmlf_msgs/msg/TactileSensorState",
                                                             "cmlf_msgs/msg/InteractionAction",
                                                             "cmlf_msgs/msg/ObjectProperties"}
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] += 1
            always = channel.topic.startswith(("/ground", "/camera/p", "/camera/color/c"))
            if counts[channel.topic] % every and not always:
                continue
            fn = decoders.get(schema.id) or decoders.setdefault(schema.id, dec.decoder_for("cdr", schema))
            msg = fn(message.data)
            assert msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec == message.log_time
            if channel.topic.startswith("/tactile"):
                assert len(msg.pillars) == 9 and msg.header.frame_id.startswith("tactile_")
            if channel.topic == "/ground_truth/object_properties":
                assert [p.name for p in msg.properties] == list(PROPERTY_NAMES)
    return counts


def test_fresh_bag_reads_with_mcap_ros2(bags):
    e, a = bags[0], bags[1]
    counts = _check_with_mcap(a)
    assert counts["/tactile/left/state"] == e.tactile[0].stamps_ns.size
    assert counts["/gripper/action"] == e.action_stamps_ns.size


@pytest.mark.parametrize("path", COMMITTED, ids=[p.name for p in COMMITTED])
def test_committed_bag_reads_with_both_readers(path):
    counts_rb: Counter = Counter()
    with AnyReader([path], default_typestore=typestore()) as r:
        # recorded before the simulator wrote /gripper/joint_states (30 Hz actions: not needed)
        assert {c.topic for c in r.connections} == set(bw.TOPICS) - {bw.JOINT_STATES_TOPIC}
        for conn, t, raw in r.messages():
            counts_rb[conn.topic] += 1
            if conn.topic.startswith(("/tactile", "/mocap", "/gripper/pose")) and counts_rb[conn.topic] % 50:
                continue                         # every 50th high-rate sample decoded (keeps the test fast)
            msg = r.deserialize(raw, conn.msgtype)
            assert msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec == t
    counts_mc = _check_with_mcap(path, every=50)
    assert counts_rb == counts_mc
    assert counts_rb["/tactile/left/state"] > 600 * 33 and counts_rb[bw.COLOR_TOPIC] > 30 * 33


def test_committed_bags_are_the_bundled_ones_within_the_size_budget():
    assert [p.name for p in COMMITTED] == BUNDLED
    total = sum(bw.bag_size_bytes(p) for p in COMMITTED)
    assert 0 < total <= 80e6


def test_interrupted_write_leaves_nothing(tmp_path, monkeypatch):
    e = _episode(3, 3.0)

    def boom(*args, **kwargs):
        yield iter([(0, 0, "/camera/pose", b"")])
        raise KeyboardInterrupt

    monkeypatch.setattr(bw, "_streams", boom)
    with pytest.raises(KeyboardInterrupt):
        bw.write_episode_bag(e, tmp_path / "x")
    assert list(tmp_path.iterdir()) == []          # no bag, no partial folder


def test_write_refuses_existing(tmp_path, bags):
    (tmp_path / "x").mkdir()
    with pytest.raises(FileExistsError):
        bw.write_episode_bag(bags[0], tmp_path / "x")


def test_cli(tmp_path, capsys):
    assert cli.main(["--list-objects"]) == 0
    out = capsys.readouterr().out
    assert "hexagonal_prism_h175_t4" in out and "surprise_5" in out
    assert cli.main(["--objects", "nope", "--out", str(tmp_path)]) == 2
    assert "valid ids" in capsys.readouterr().err
    assert cli.main(["--configs", "16", "--out", str(tmp_path)]) == 2
    assert "valid configurations" in capsys.readouterr().err
    args = ["--objects", "cube_h120_t0", "--configs", "2", "--duration-scale", "0.05", "--no-progress",
            "--out", str(tmp_path)]
    assert cli.main(args) == 0
    bag = tmp_path / cli.episode_name("cube_h120_t0", 2, 0)
    assert (bag / "metadata.yaml").is_file()
    assert "1 episode(s)" in capsys.readouterr().out
    assert cli.main(args) == 2                                   # refuses the existing output
    assert "--overwrite" in capsys.readouterr().err


def test_overwrite(tmp_path, bags):
    e = simulate_episode(get_object("cube_h120_t0"), get_config(0), 5, duration_scale=0.05, frame_rate_hz=3.0)
    p = bw.write_episode_bag(e, tmp_path / "ep")
    (p / "stale").write_text("x")
    bw.write_episode_bag(e, p, overwrite=True)
    assert not (p / "stale").exists() and (p / "metadata.yaml").is_file()
    assert sorted(x.name for x in tmp_path.iterdir()) == ["ep"]


def test_episode_frames_are_stacked_outside_huge_pages():
    """read_episode's frame stacks (~1.1 GB per bag) live in 4 kB pages: on the dev VMs a fresh
    transparent huge page costs ~7 ms to fault in (bagio.episode_reader.stack_small_pages)."""
    from cmlf_ros.bagio.episode_reader import stack_small_pages

    small = [np.full((4, 5), i, np.float32) for i in range(3)]
    assert np.array_equal(stack_small_pages(small), np.stack(small))
    frames = [np.full((240, 640, 3), i, np.uint8) for i in range(160)]   # 74 MB: the mmap path
    out = stack_small_pages(frames)
    assert out.shape == (160, 240, 640, 3) and out.dtype == np.uint8 and out.flags.writeable
    assert np.array_equal(out, np.stack(frames)) and not np.shares_memory(out, frames[0])
    smaps = Path("/proc/self/smaps")
    if not smaps.exists():
        return
    addr = out.ctypes.data + out.nbytes // 2   # the middle: the data pointer's page can be a VMA of its own
    flags = None
    for line in smaps.read_text().splitlines():
        head = line.split()[0]
        if "-" in head and all(c in "0123456789abcdef-" for c in head):
            lo, hi = (int(x, 16) for x in head.split("-"))
            inside = lo <= addr < hi
        elif inside and line.startswith("THPeligible:"):
            flags = line.split()[1]
            break
    assert flags == "0"   # the kernel will not back this mapping with huge pages


def test_frame_store_decodes_into_one_array_and_takes_by_stamp():
    """read_episode writes frames straight into one preallocated array per topic and hands it
    out without a copy when every frame is used in recorded order."""
    from cmlf_ros.bagio.episode_reader import EpisodeBagError, FrameStore

    st = FrameStore("/camera/depth/image_raw", capacity=3)
    for i, t in enumerate((10, 20, 30)):
        st.add(t, np.full((4, 5), i, np.float32))
    whole = st.take([10, 20, 30])
    assert np.shares_memory(whole, st.frames) and [float(f[0, 0]) for f in whole] == [0.0, 1.0, 2.0]
    sub = st.take([30, 10])                       # a subset or another order: a copy
    assert not np.shares_memory(sub, st.frames) and [float(f[0, 0]) for f in sub] == [2.0, 0.0]
    st.add(40, np.full((4, 5), 3, np.float32))    # past the announced count: grows, keeps the frames
    assert [float(f[0, 0]) for f in st.take([10, 20, 30, 40])] == [0.0, 1.0, 2.0, 3.0]
    st.add(20, np.full((4, 5), 9, np.float32))    # a repeated stamp: the later frame wins
    assert float(st.take([20])[0][0, 0]) == 9.0
    with pytest.raises(EpisodeBagError, match=r"/camera/depth/image_raw: frame 5 is 6x4, the first was 5x4"):
        st.add(50, np.zeros((4, 6), np.float32))
