"""Training on recorded bags (build_dataset --bags): labels from the ground-truth topic, object
indices for objects the catalog does not have, the same features as the nodes' core path, a
model trained on it, and errors for paths and bags that cannot be used."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from cmlf_ros.bagio.episode_reader import read_episode
from cmlf_ros.core.model import load_model
from cmlf_ros.sim import bag_writer as bw
from cmlf_ros.core.catalog import PROPERTY_NAMES, get_object, surprise_objects
from cmlf_ros.sim.episode import simulate_episode
from cmlf_ros.sim.protocol import get_config
from cmlf_ros.training import build_dataset, trainer
from cmlf_ros.training.dataset import EpisodeStore
from cmlf_ros.core.episode_features import episode_features


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Five short episode bags in one directory: a catalog object twice, an object the catalog
    does not have (the catalog cylinder made stiffer) twice, and a surprise object."""
    d = tmp_path_factory.mktemp("recordings")
    known = get_object("cylinder_h120_t0")
    custom = dataclasses.replace(known, stiffness=known.stiffness * 1.37)
    surprise = surprise_objects()[0]
    objs = {"a_known": known, "b_custom": custom, "c_custom": custom, "d_surprise": surprise, "e_known": known}
    for i, (name, obj) in enumerate(objs.items()):
        ep = simulate_episode(obj, get_config(i), seed=i, duration_scale=0.15, frame_rate_hz=3.0)
        bw.write_episode_bag(ep, d / name)
    return d, objs


@pytest.fixture(scope="module")
def built(recorded, tmp_path_factory):
    d, _ = recorded
    out = tmp_path_factory.mktemp("bagds") / "ds"
    assert build_dataset.main(["--out", str(out), "--bags", str(d), "--workers", "1", "--no-progress"]) == 0
    return out


def test_labels_and_object_indices_come_from_the_ground_truth(recorded, built):
    d, objs = recorded
    st = EpisodeStore.open(built)
    meta = json.loads((built / "meta.json").read_text())
    names = [p.split("/")[-1] for p in (t["bag"] for t in meta["trials"])]
    assert names == sorted(objs)                                      # bag order, every bag once
    idx = dict(zip(names, st.arr["obj_index"].tolist()))
    assert idx["a_known"] == idx["e_known"] == objs["a_known"].index
    assert idx["b_custom"] == idx["c_custom"] == 81                   # the first index past the catalog
    assert idx["d_surprise"] == objs["d_surprise"].index
    split = dict(zip(names, st.arr["split"].tolist()))
    assert split["d_surprise"] == 3 and sorted(v for k, v in split.items() if k != "d_surprise") == [0, 0, 1, 2]
    for i, n in enumerate(names):
        want = objs[n].properties()
        np.testing.assert_allclose(st.arr["props"][i], [want[p] for p in PROPERTY_NAMES], rtol=1e-6)
    assert meta["trials"][names.index("b_custom")]["object_id"] == "bag_object_0"
    assert meta["build"]["shape_class_accuracy"] is not None
    assert meta["build"]["outside_catalog_ranges"] == []                # 1.37 x the cylinder's stiffness is in range


def test_features_are_the_core_path_on_the_bag(recorded, built):
    d, _ = recorded
    f = episode_features(read_episode(d / "b_custom")[0])
    st = EpisodeStore.open(built)
    i = 1                                                              # b_custom, in bag order
    np.testing.assert_array_equal(st.arr["tactile"][i], f["tactile"].astype(np.float16))
    np.testing.assert_allclose(st.arr["vision"][i].astype(np.float32) / 255, f["vision"], atol=0.5 / 255 + 1e-6)
    np.testing.assert_array_equal(st.arr["mask_v"][i], f["mask_v"])
    np.testing.assert_array_equal(st.arr["action"][i], f["action"])


def test_trainer_widens_the_object_embedding(built, tmp_path):
    mdl = tmp_path / "model"
    trainer.main(["--data", str(built), "--out", str(tmp_path / "run"), "--preset", "tiny", "--epochs", "1",
                  "--batch-size", "2", "--no-progress", "--export", str(mdl)])
    lm = load_model(mdl)
    assert lm.model.cfg.num_objects == 82 and lm.model.embedding.num_embeddings == 82


def test_unusable_paths_and_unlabelled_bags_stop_the_build(tmp_path, capsys):
    from rosbags.rosbag2 import StoragePlugin, Writer

    from cmlf_ros.bagio.typestore import typestore

    out = tmp_path / "ds"
    assert build_dataset.main(["--out", str(out), "--bags", str(tmp_path / "nowhere"), "--no-progress"]) == 3
    assert "--bags " + str(tmp_path / "nowhere") + ": not a bag" in capsys.readouterr().err
    ts = typestore()
    String = ts.types["std_msgs/msg/String"]
    bag = tmp_path / "unlabelled"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/chatter", String.__msgtype__, typestore=ts)
        w.write(c, 1, ts.serialize_cdr(String("hi"), String.__msgtype__))
    assert build_dataset.main(["--out", str(out), "--bags", str(bag), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "1 of 1 bags have no complete /ground_truth/object_properties" in err and "unlabelled" in err
    assert not (out / "meta.json").exists()
