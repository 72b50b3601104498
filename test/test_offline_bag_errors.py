"""The offline tools (infer_bag, belief_report, build_dataset --bags) on damaged and foreign bags
that the tests make themselves: one line naming the file and the problem, never a traceback;
exit 3 for a missing bag, 4 for an unreadable, damaged or incomplete one; topics a tool does not
need are ignored whatever their type; a bag without ground truth is still inferred."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from cmlf_ros.bagio.episode_check import check_episode_bag, episode_coverage
from cmlf_ros.bagio.episode_reader import EPISODE_TOPICS, read_episode_checked
from cmlf_ros.bagio.errors import EpisodeIncompleteError
from cmlf_ros.bagio.mcap_chunks import chunk_plan
from cmlf_ros.bagio.reader import BagReader
from cmlf_ros.bagio.typestore import typestore
from cmlf_ros.sim import bag_writer as bw
from cmlf_ros.core.catalog import get_object
from cmlf_ros.sim.episode import simulate_episode
from cmlf_ros.sim.protocol import get_config
from cmlf_ros.tools import belief_report, infer_bag
from cmlf_ros.training import build_dataset

FOREIGN = "foreign_msgs/msg/Gadget"   # a type no package here provides


def _mcap(bag: Path) -> Path:
    return next(bag.glob("*.mcap"))


def _copy_bag(src: Path, dst: Path, drop=(), extra_foreign: bool = False) -> Path:
    """`src` rewritten (zstd chunks, as the simulator writes them) without the topics in `drop`,
    with a 10 Hz topic of a type no package here has when `extra_foreign`."""
    ts = get_typestore(Stores.ROS2_JAZZY)      # a private store: the readers' store never learns FOREIGN
    ts.register(get_types_from_msg("float64 value\nstring note\n", FOREIGN))
    ts.register({k: v for k, v in typestore().fielddefs.items() if k.startswith("cmlf_msgs/")})
    Gadget = ts.types[FOREIGN]
    writer = bw._Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with BagReader(src) as bag, writer:
        conns = {name: writer.add_connection(name, info.msgtype, typestore=ts)
                 for name, info in bag.topics.items() if name not in drop}
        gadget = writer.add_connection("/gadget", FOREIGN, typestore=ts) if extra_foreign else None
        next_gadget = bag.start_ns
        for topic, t, raw in bag.messages(exclude=list(drop)):
            while gadget is not None and next_gadget <= t:
                writer.write(gadget, next_gadget, ts.serialize_cdr(Gadget(1.0, "?"), FOREIGN))
                next_gadget += 100_000_000
            writer.write(conns[topic], t, raw)
    return dst


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    """A full-length simulated episode bag (33 s, frames at 3 Hz, 6 zstd chunks) and damaged or
    foreign copies of it."""
    d = tmp_path_factory.mktemp("offline_bags")
    ep = simulate_episode(get_object("cylinder_h120_t0"), get_config(0), seed=3, frame_rate_hz=3.0)
    good = bw.write_episode_bag(ep, d / "good")
    data = _mcap(good).read_bytes()
    (d / "empty.mcap").write_bytes(b"")
    (d / "text.mcap").write_text("this is not a bag\n" * 50)
    (d / "cut60.mcap").write_bytes(data[: len(data) * 6 // 10])
    plan = chunk_plan(_mcap(good))
    assert plan is not None and len(plan.chunks) >= 4
    mid = plan.chunks[len(plan.chunks) // 2]
    zeroed = bytearray(data)
    zeroed[mid.offset + 60: mid.offset + 124] = bytes(64)   # inside the chunk's zstd data
    (d / "zeroed.mcap").write_bytes(bytes(zeroed))
    _copy_bag(good, d / "foreign", drop=("/ground_truth/object_properties",), extra_foreign=True)
    return d


def _run(tool, argv, capsys) -> tuple[int, str, str]:
    code = tool.main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize("name, code, text", [
    ("nowhere", 3, "bag not found: {p} does not exist"),
    ("empty.mcap", 4, "{p}: empty file (0 bytes)"),
    ("text.mcap", 4, "{p}: not an MCAP file"),
    ("cut60.mcap", 4, "{p}: episode incomplete: observations end at step "),
    ("zeroed.mcap", 4, "{p}: episode incomplete: observations end at step "),
])
def test_infer_bag_answers_bag_problems_in_one_line(bags, capsys, name, code, text):
    p = bags / name
    rc, out, err = _run(infer_bag, [p], capsys)
    assert rc == code
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("infer_bag: error: "), err
    assert text.format(p=p) in lines[0]
    assert "Traceback" not in err and out == ""
    if "incomplete" in text:
        assert " of 99 (" in lines[0]   # the episode's step count, then the damage the reader met


def test_incomplete_episodes_name_the_last_readable_step(bags):
    """Cut at 60 % of the file / a damaged chunk in the middle: the steps that the readable part
    reaches, fewer than 99 and more than none; --allow-partial reads them."""
    for name in ("cut60.mcap", "zeroed.mcap"):
        cov = check_episode_bag(bags / name, EPISODE_TOPICS)
        assert 0 < cov.steps < 99 and cov.expected == 99 and cov.damage
        with pytest.raises(EpisodeIncompleteError, match=f"observations end at step {cov.steps} of 99"):
            read_episode_checked(bags / name)
        r = read_episode_checked(bags / name, allow_partial=True)
        assert r.coverage.steps == cov.steps
        assert r.episode.frame_stamps_ns[-1] < r.episode.t0_ns + (cov.steps + 1) * 10**9 // 3
    intact = check_episode_bag(bags / "good", EPISODE_TOPICS)
    assert intact.complete and intact.steps == 99 and not intact.damage


def test_coverage_rule_counts_steps_to_the_ending_idle():
    """An episode ends at its IDLE action (a short episode has fewer than 99 steps); a readable
    part that stops before it reaches the steps up to its last message."""
    t0 = 10**12
    stamps = [t0 - 10**9, t0, t0 + 5 * 10**9, t0 + 6 * 10**9]
    phases = [0, 1, 2, 0]          # IDLE, PALPATION, GRASP, IDLE at t0 + 6 s: steps 0..18
    assert episode_coverage(stamps, phases, t0 + 7 * 10**9).steps == 19
    assert episode_coverage(stamps, phases, t0 + 7 * 10**9).complete
    cut = episode_coverage(stamps[:3], phases[:3], t0 + 5 * 10**9)   # the IDLE is lost
    assert (cut.steps, cut.expected, cut.complete) == (16, 99, False)
    assert episode_coverage([], [], None).steps == 0


def test_foreign_topic_and_no_ground_truth_still_infer(bags, capsys, tmp_path):
    """An extra topic of a type not installed here is never read; without
    /ground_truth/object_properties the belief is printed with '?' for the truth. The belief
    equals the one of the original bag."""
    out_json = tmp_path / "belief.json"
    rc, out, err = _run(infer_bag, [bags / "foreign", "--json", out_json], capsys)
    assert rc == 0, err
    assert "no /ground_truth/object_properties; estimates only" in err and "Traceback" not in err
    assert "final belief after step 98" in out and out.rstrip().endswith("?")
    got = json.loads(out_json.read_text())
    assert got["truth"] == {}
    ref, truth, _ = infer_bag.infer_bag(bags / "good")
    assert truth["shape"] == 0.0
    np.testing.assert_array_equal(np.asarray(got["mean"]), ref.property_mean.astype(np.float64))


def _properties(T, t: int, k: int):
    """An ObjectProperties of step k stamped t (rosbags types `T`)."""
    Header, Time, P = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"], T["cmlf_msgs/msg/PropertyEstimate"]
    Point, Quat = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    pose = T["geometry_msgs/msg/PoseWithCovariance"](T["geometry_msgs/msg/Pose"](Point(0, 0, 0), Quat(0, 0, 0, 1)),
                                                      np.zeros(36))
    props = [P(n, "1", float(k), 0.1) for n in ("shape", "size", "visual_texture", "stiffness", "mass", "friction")]
    empty = np.zeros(0, np.float32)
    return T["cmlf_msgs/msg/ObjectProperties"](Header(Time(t // 10**9, t % 10**9), "world"), k, "m", props, pose,
                                               empty, empty, empty, empty, True, True, 0.0, 0.0)


def _belief_bag(path: Path, steps: int, msgtype: str = belief_report.PROPERTIES_TYPE) -> Path:
    """A recorded /object_properties stream of `steps` beliefs, one small chunk per few messages
    (so that a truncated copy keeps a readable prefix), plus a topic of a foreign type."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(get_types_from_msg("float64 value\nstring note\n", FOREIGN))
    ts.register({k: v for k, v in typestore().fielddefs.items() if k.startswith("cmlf_msgs/")})
    T = ts.types
    writer = bw._Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    old = bw.CHUNK_BYTES
    bw.CHUNK_BYTES = 4000
    try:
        with writer:
            c = writer.add_connection("/object_properties", msgtype, typestore=ts)
            g = writer.add_connection("/gadget", FOREIGN, typestore=ts)
            for k in range(steps):
                t = 10**18 + k * 10**9 // 3
                if msgtype == belief_report.PROPERTIES_TYPE:
                    msg = _properties(T, t, k)
                else:
                    msg = T[msgtype](f"step {k}")
                writer.write(c, t, ts.serialize_cdr(msg, msgtype))
                writer.write(g, t, ts.serialize_cdr(T[FOREIGN](1.0, "?"), FOREIGN))
    finally:
        bw.CHUNK_BYTES = old
    return path


def test_belief_report_answers_bag_problems(tmp_path, capsys):
    good = _belief_bag(tmp_path / "rec", 99)
    rc, out, err = _run(belief_report, [good], capsys)
    assert rc == 0 and "final belief after step 98 (99 steps published" in out, err
    cut = tmp_path / "cut.mcap"
    data = _mcap(good).read_bytes()
    cut.write_bytes(data[: len(data) * 6 // 10])
    rc, out, err = _run(belief_report, [cut], capsys)
    assert rc == 4 and out == ""
    assert err.startswith(f"belief_report: error: {cut}: episode incomplete: beliefs end at step ")
    assert " of 99 (" in err and len(err.strip().splitlines()) == 1
    rc, out, err = _run(belief_report, [cut, "--allow-partial"], capsys)
    assert rc == 0 and "warning" in err and "steps published" in out
    wrong = _belief_bag(tmp_path / "wrong", 3, msgtype="std_msgs/msg/String")
    rc, _, err = _run(belief_report, [wrong], capsys)
    assert rc == 4 and f"{wrong}: /object_properties has type std_msgs/msg/String" in err
    rc, _, err = _run(belief_report, [tmp_path / "nope"], capsys)
    assert rc == 3 and err.strip() == f"belief_report: error: bag not found: {tmp_path / 'nope'} does not exist"
    rc, _, err = _run(belief_report, [good, "--truth", tmp_path / "nope"], capsys)
    assert rc == 3
    (tmp_path / "e.mcap").write_bytes(b"")
    rc, _, err = _run(belief_report, [tmp_path / "e.mcap"], capsys)
    assert rc == 4 and "empty file" in err and "Traceback" not in err


def test_build_dataset_skips_and_lists_unusable_bags(bags, tmp_path, capsys):
    d = tmp_path / "in"
    d.mkdir()
    for name in ("good", "cut60.mcap", "zeroed.mcap", "empty.mcap", "text.mcap"):
        (d / name).symlink_to(bags / name)
    out = tmp_path / "ds"
    rc, _, err = _run(build_dataset, ["--out", out, "--bags", d, "--workers", 1, "--no-progress"], capsys)
    assert rc == 0, err
    assert "skipping 4 of 5 bags" in err
    for name in ("cut60.mcap", "zeroed.mcap"):
        assert f"{(d / name).resolve()}: episode incomplete: observations end at step" in err
    assert "empty file" in err and "not an MCAP file" in err
    meta = json.loads((out / "meta.json").read_text())
    assert [Path(t["bag"]).name for t in meta["trials"]] == ["good"]

    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "cut60.mcap").symlink_to(bags / "cut60.mcap")
    rc, _, err = _run(build_dataset, ["--out", tmp_path / "ds2", "--bags", bad, "--no-progress"], capsys)
    assert rc == 4 and "none of the 1 bags is a usable episode" in err and "Traceback" not in err
    assert not (tmp_path / "ds2" / "meta.json").exists()
