"""Bags that carry the PapillArray driver's SensorState messages, read offline: decoded from
the definition stored in the bag, converted to SI, re-stamped from tus, 500 and 1000 Hz, batched
stamps, duplicates and gaps counted; infer_bag gives the belief of the suite's own bag."""
from __future__ import annotations

import json

import numpy as np
import pytest


@pytest.fixture(scope="module")
def episode():
    from cmlf_ros.core.catalog import get_object
    from cmlf_ros.sim.episode import simulate_episode
    from cmlf_ros.sim.protocol import get_config

    return simulate_episode(get_object("cylinder_h120_t0"), get_config(5), seed=2, frame_rate_hz=3.0,
                            duration_scale=0.1)


@pytest.fixture(scope="module")
def suite_bag(episode, tmp_path_factory):
    from cmlf_ros.sim.bag_writer import write_episode_bag

    return write_episode_bag(episode, tmp_path_factory.mktemp("suite") / "episode")


def _vendor_bag(episode, path, **driver):
    from cmlf_ros.sim.bag_writer import write_episode_bag
    from cmlf_ros.sim.papillarray_writer import DriverModel
    from cmlf_ros.sim.rig_profile import BagProfile

    topics = driver.pop("topics", ("/hub_0/sensor_0", "/hub_0/sensor_1"))
    return write_episode_bag(episode, path, profile=BagProfile(driver=DriverModel(**driver), tactile_topics=topics,
                                                               seed=4))


def test_stamp_repair_counts_and_respaces():
    from cmlf_ros.core.papillarray import StampRepair

    tus = 1_000 + 2_000 * np.arange(12)                  # 500 Hz controller clock (µs)
    tus = np.insert(tus, 5, tus[4])                       # one message published twice
    header = 5_000_000_000 + (tus // 8_000) * 8_000_000   # stamped per batch of 4 samples
    rep = StampRepair()
    stamps, keep = rep.update(header[:7], tus[:7])
    s2, k2 = rep.update(header[7:], tus[7:])
    stamps, keep = np.concatenate([stamps, s2]), np.concatenate([keep, k2])
    assert rep.counts.duplicates == 1 and not keep[5]
    assert rep.counts.batched == int(np.sum(np.diff(header) == 0))
    # after the first batch the samples are 2 ms apart again
    assert np.all(np.diff(stamps[keep][4:]) == 2_000_000)
    rep.update(np.array([6_000_000_000]), np.array([10]))  # tus went back: driver restart
    assert rep.counts.tus_resets == 1


@pytest.mark.parametrize("rate,batch,drop", [(500, 4, 0.0), (1000, 1, 0.02)])
def test_vendor_bag_windows_match_the_suite_bag(episode, suite_bag, tmp_path, rate, batch, drop):
    from cmlf_ros.bagio.episode_reader import read_episode_checked
    from cmlf_ros.core.episode_features import interaction_start_ns, step_times_ns
    from cmlf_ros.core.tactile_channels import pack_sensor_sample
    from cmlf_ros.core.tactile_restructure import restructure_window

    bag = _vendor_bag(episode, tmp_path / "v", rate_hz=rate, batch=batch, drop_prob=drop, duplicate_every=97)
    vend, ref = read_episode_checked(bag), read_episode_checked(suite_bag)
    assert any("duplicate messages (same tus) dropped" in n for n in vend.notes), vend.notes
    if batch > 1:
        assert any("batched stamps re-spaced from tus" in n for n in vend.notes), vend.notes
    for a, b in zip(vend.episode.tactile, ref.episode.tactile):
        assert abs(len(a.stamps_ns) / len(b.stamps_ns) - rate / 600 * (1 - drop)) < 0.01
        assert np.allclose(a.pillar_disp.max(), b.pillar_disp.max(), rtol=0.05)   # mm -> m
        assert np.abs(a.global_torque).max() < 0.05                               # N·mm -> N·m

    def windows(ep):
        L, R = ep.tactile
        t0 = interaction_start_ns(ep.action_stamps_ns, ep.phase)
        return [restructure_window(L.stamps_ns, pack_sensor_sample(L.pillar_force, L.global_force, L.global_torque),
                                   R.stamps_ns, pack_sensor_sample(R.pillar_force, R.global_force, R.global_torque),
                                   int(t)) for t in step_times_ns(t0, 25)[2:]]
    wv, wr = windows(vend.episode), windows(ref.episode)
    err = max(float(np.abs(a.data - b.data).max()) for a, b in zip(wv, wr))
    top = max(float(np.abs(b.data).max()) for b in wr)
    assert err < 0.03 * top, (err, top)   # the same forces, resampled differently
    missing = sum(w.missing_samples for w in wv)
    assert sum(w.missing_samples for w in wr) == 0
    if drop == 0:
        assert missing == 0
    else:   # ~2 % of 1000 Hz samples lost, counted in 600 Hz samples: ~2 % of 400 per window
        assert 0.3 * 0.02 * 400 * len(wv) < missing < 2.5 * 0.02 * 400 * len(wv), missing


def test_unmapped_vendor_topics_are_named(episode, tmp_path):
    from cmlf_ros.bagio.episode_reader import read_episode_checked
    from cmlf_ros.bagio.errors import EpisodeBagError

    bag = _vendor_bag(episode, tmp_path / "v", topics=("/hub_1/sensor_0", "/hub_1/sensor_1"))
    with pytest.raises(EpisodeBagError, match=r"SensorState on /hub_1/sensor_0, /hub_1/sensor_1, but not on "
                                              r"/hub_0/sensor_0, /hub_0/sensor_1.*--tactile-topics"):
        read_episode_checked(bag)
    r = read_episode_checked(bag, tactile_topics=("/hub_1/sensor_1", "/hub_1/sensor_0"))  # right, left swapped
    assert r.episode.tactile[0].stamps_ns.size > 1000


def test_infer_bag_on_a_vendor_bag_equals_the_suite_bag(episode, suite_bag, tmp_path):
    from cmlf_ros.tools.infer_bag import main

    bag = _vendor_bag(episode, tmp_path / "v", rate_hz=1000, topics=("/hub_2/sensor_0", "/hub_2/sensor_1"))
    assert main([str(bag), "--tactile-topics", "/hub_2/sensor_0", "/hub_2/sensor_1",
                 "--json", str(tmp_path / "v.json"), "--every", "50"]) == 0
    assert main([str(suite_bag), "--json", str(tmp_path / "s.json"), "--every", "50"]) == 0
    v, s = (json.loads((tmp_path / f).read_text()) for f in ("v.json", "s.json"))
    mv, ms, sd = np.array(v["mean"][-1]), np.array(s["mean"][-1]), np.array(s["std"][-1])
    assert np.all(np.abs(mv - ms) <= 0.25 * sd), (mv, ms, sd)


def test_simulated_driver_layout_is_the_test_package_layout():
    """The simulator writes the layout of test/vendor_ws's stand-in package, field for field."""
    from pathlib import Path

    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    from cmlf_ros.sim.papillarray_writer import register_vendor_types

    msg = Path(__file__).parent / "vendor_ws" / "src" / "papillarray_ros2_v2" / "msg"
    pkg = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for name in ("PillarState", "SensorState"):
        types.update(get_types_from_msg((msg / f"{name}.msg").read_text(), f"papillarray_ros2_v2/msg/{name}"))
    pkg.register(types)
    sim = get_typestore(Stores.ROS2_JAZZY)
    register_vendor_types(sim)
    for name in ("PillarState", "SensorState"):
        t = f"papillarray_ros2_v2/msg/{name}"
        assert pkg.fielddefs[t] == sim.fielddefs[t]


def test_columnar_decode_equals_message_decode(episode, tmp_path):
    """The columnar fast path gives what message-by-message decoding gives; a message with 8
    pillars and one with its pillars out of order go the slow way (dropped and named, sorted)."""
    from cmlf_ros.bagio.reader import BagReader
    from cmlf_ros.bagio.vendor_tactile import _columnar, bag_typestore, read_vendor_stream
    from cmlf_ros.core.papillarray import SENSOR_STATE_TYPE, concat, from_message

    bag = _vendor_bag(episode, tmp_path / "v", rate_hz=500)
    with BagReader(bag) as b:
        store = bag_typestore(b.topics)
        raws = [raw for _, _, raw in b.messages(topics=["/hub_0/sensor_0"])]
    msg = store.deserialize_cdr(raws[10], SENSOR_STATE_TYPE)
    msg.pillars = msg.pillars[::-1]                         # pillars 8..0: a valid message
    raws[10] = bytes(store.serialize_cdr(msg, SENSOR_STATE_TYPE))
    msg = store.deserialize_cdr(raws[20], SENSOR_STATE_TYPE)
    msg.pillars = msg.pillars[:8]
    raws[20] = bytes(store.serialize_cdr(msg, SENSOR_STATE_TYPE))
    fast, rows = _columnar(store, raws)
    assert 10 not in rows and 20 not in rows and len(rows) == len(raws) - 2
    slow = concat([from_message(store.deserialize_cdr(raws[i], SENSOR_STATE_TYPE)) for i in rows[:3000]])
    for f in slow.__dataclass_fields__:
        a, s = getattr(fast.take(np.arange(3000)), f), getattr(slow, f)
        assert a.dtype == s.dtype and np.array_equal(a, s), f
    r = read_vendor_stream(bag, "/hub_0/sensor_0", raws, store, 0, "tactile_left")
    assert r.malformed == 1 and r.first_problem == "message 20: 8 pillars, expected 9"
    assert r.stream.stamps_ns.size == len(raws) - 1
    ref = from_message(store.deserialize_cdr(raws[11], SENSOR_STATE_TYPE))   # neighbour of the reversed one
    assert np.allclose(r.stream.pillar_force[11], ref.force_n[0])
