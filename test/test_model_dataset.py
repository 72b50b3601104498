"""Dataset builder on a few short simulated episodes: shapes, dtypes, splits, train-only
normalisation, and the same features as calling the front-end core directly."""
from __future__ import annotations

import json

import numpy as np
import pytest

from cmlf_ros.training import build_dataset
from cmlf_ros.training.dataset import EpisodeStore, compute_normalisation


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("bds") / "ds"
    build_dataset.main(["--out", str(out), "--configs-per-object", "1", "--max-objects", "3", "--max-surprise", "1",
                        "--surprise-configs", "1", "--duration-scale", "0.15", "--workers", "1", "--no-progress"])
    return out


def test_builder_arrays(built):
    st = EpisodeStore.open(built)
    a = st.arr
    N = 4
    assert a["vision"].shape == (N, 99, 2, 128, 128) and a["vision"].dtype == np.uint8
    assert a["tactile"].shape == (N, 99, 80, 80) and a["tactile"].dtype == np.float16
    assert a["action"].shape == (N, 99, 3) and a["mask_v"].shape == (N, 99) and a["mask_t"].dtype == np.bool_
    assert sorted(a["split"].tolist()) == [0, 1, 2, 3]
    assert a["obj_index"][a["split"] == 3][0] >= 75          # the surprise object
    assert np.all((a["props_norm"] >= -1e-9) & (a["props_norm"] <= 1 + 1e-9))
    # short episodes: steps are observed at the start, then missing
    assert a["mask_t"][:, 0].all() and not a["mask_t"][:, -1].any()
    assert a["mask_v"][:, 0].all()
    # observed frames carry the masked object (non-zero gray somewhere, depth within [0, 1] m)
    v0 = a["vision"][0, 0].astype(np.float32) / 255
    assert v0[0].max() > 0.1 and 0.0 <= v0[1].max() <= 1.0
    assert np.abs(np.asarray(a["tactile"][0, 0], np.float32)).max() > 0.0
    meta = json.loads((built / "meta.json").read_text())
    assert meta["split_counts"] == {"train": 1, "val": 1, "test": 1, "surprise": 1}
    # normalisation from the training split only
    tr = st.indices("train")
    n = compute_normalisation(a["vision"], a["tactile"], a["mask_v"], a["mask_t"], tr)
    assert n == meta["normalisation"]
    n_all = compute_normalisation(a["vision"], a["tactile"], a["mask_v"], a["mask_t"], np.arange(N))
    assert n_all["tactile_max"] != n["tactile_max"]


def test_builder_matches_core_pipeline(built):
    """Features stored == episode_features() on the re-simulated episode (same seed)."""
    from cmlf_ros.core.catalog import get_object
    from cmlf_ros.sim.episode import simulate_episode
    from cmlf_ros.sim.protocol import get_config
    from cmlf_ros.core.episode_features import episode_features
    meta = json.loads((built / "meta.json").read_text())
    t = meta["trials"][0]
    ep = simulate_episode(get_object(t["object_id"]), get_config(t["config_id"]), seed=t["seed"],
                          repetition=t["repetition"], frame_rate_hz=3.0, duration_scale=0.15)
    f = episode_features(ep)
    st = EpisodeStore.open(built)
    np.testing.assert_allclose(st.arr["tactile"][0], f["tactile"].astype(np.float16))
    np.testing.assert_allclose(st.arr["vision"][0].astype(np.float32) / 255, f["vision"], atol=0.5 / 255 + 1e-6)
    np.testing.assert_array_equal(st.arr["mask_v"][0], f["mask_v"])
