"""A `simulate --profile papillarray-realsense` bag through all four nodes (max-rate lossless
replay, the pipeline) with config/papillarray.yaml and config/realsense.yaml: every step of the
episode is published with both modalities, and the belief equals infer_bag on the same bag
within 1e-3 of each property's range. Its actions come only on phase change: the measured
width and lift (/gripper/joint_states, /gripper/pose) keep stiffness and mass at the truth."""
from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

from helpers.vendor_ws import vendor_env

REPO = Path(__file__).resolve().parents[1]
CFG = REPO / "src" / "cmlf_ros" / "config"


def rig_pipeline_config(path: Path) -> Path:
    """config/pipeline.yaml with the rig's params files merged in and the rig's topics waited for."""
    doc = yaml.safe_load((CFG / "pipeline.yaml").read_text())
    for extra in ("papillarray.yaml", "realsense.yaml"):
        for node, body in yaml.safe_load((CFG / extra).read_text()).items():
            doc["parameters"].setdefault(node, {}).setdefault("ros__parameters", {}).update(body["ros__parameters"])
    doc["parameters"]["tactile_restructurer_node"]["ros__parameters"]["reliable_inputs"] = True   # lossless replay
    rp = doc["pipeline"]["replay"]
    rp["wait_for_subscribers"] = ["/camera/points", "/hub_0/sensor_0", "/hub_0/sensor_1",
                                  "/camera/camera/color/image_raw", "/gripper/joint_states", "/gripper/action:4"]
    rp["qos_overrides"] = str(CFG / "replay_qos_lossless.yaml")
    doc["pipeline"]["dds_profile"] = str(CFG / doc["pipeline"]["dds_profile"])
    path.write_text(yaml.safe_dump(doc))
    return path


def record_bag(path: Path, actions: str = "on-change") -> Path:
    """The test's profile episode (cylinder_h120_t0, configuration 9, 10 % of the protocol)."""
    from cmlf_ros.core.catalog import get_object
    from cmlf_ros.sim.protocol import get_config
    from cmlf_ros.sim.rig_profile import record_profile_episode

    record_profile_episode("papillarray-realsense", get_object("cylinder_h120_t0"), get_config(9), 3, 0, path,
                           duration_scale=0.1, frame_rate_hz=3.0, actions=actions)
    return path


@pytest.fixture(scope="module")
def profile_bag(tmp_path_factory) -> Path:
    return record_bag(tmp_path_factory.mktemp("rig") / "episode")


@pytest.fixture(scope="module")
def profile_features(profile_bag):
    """episode_features of the on-change bag, as infer_bag makes them."""
    from cmlf_ros.bagio.episode_reader import read_episode_checked
    from cmlf_ros.core.episode_features import episode_features

    read = read_episode_checked(profile_bag)
    return read.episode, episode_features(read.episode)


def test_profile_bag_release_is_found_from_the_measured_width(profile_features, tmp_path):
    """Actions on phase change carry one width per phase: the release is found from
    /gripper/joint_states, within a step and 0.2 s of where 30 Hz actions put it."""
    from cmlf_ros.bagio.episode_reader import read_episode_checked
    from cmlf_ros.core.episode_features import episode_features
    from cmlf_ros.core.visual_observer import EpisodeObjectPose

    ep, f = profile_features
    ref = episode_features(read_episode_checked(record_bag(tmp_path / "episode_30hz", "30hz")).episode)
    assert f["info"]["release_ns"] is not None and ref["info"]["release_ns"] is not None
    k_on, k_ref = (int(np.searchsorted(g["t_k"], g["info"]["release_ns"])) for g in (f, ref))
    assert abs(k_on - k_ref) <= 1, (k_on, k_ref)
    # 0.09 s later: the width is the mean of the last 0.2 s of joint states
    assert abs(f["info"]["release_ns"] - ref["info"]["release_ns"]) <= 200_000_000
    # the actions' widths alone never open in PLACE: the object stayed on the tool
    alone = EpisodeObjectPose(np.eye(4))
    for st, a, ph in zip(ep.action_stamps_ns, ep.action, ep.phase):
        alone.on_action(int(st), int(ph), float(a[0]))
    assert alone.held(int(f["t_k"][-1])) and alone.release_ns is None


def test_profile_bag_through_the_nodes_equals_infer_bag(profile_bag, profile_features, tmp_path):
    from cmlf_ros.bagio.episode_reader import read_action_phases
    from cmlf_ros.core.step_grid import step_time_ns
    from cmlf_ros.tools.belief_report import read_belief, read_properties
    from cmlf_ros.tools.infer_bag import infer_bag

    bag = profile_bag
    belief, truth, loaded = infer_bag(bag)
    st, ph = read_action_phases(bag)
    t0 = int(st[np.flatnonzero(ph != 0)[0]])
    t_end = int(st[np.flatnonzero((ph == 0) & (st > t0))[0]])      # PLACE -> IDLE ends the episode
    n = sum(step_time_ns(t0, k) <= t_end for k in range(99))       # the steps the nodes publish
    # actions on phase change only (7 in all): the belief's width and lift are the measured ones.
    # Fixed physical tolerances: stiffness within 25 % of the truth, mass within 0.1 kg (3 kPa and
    # 0.3 kg true; 3.58 kPa and 0.30 kg read, 3.55 and 0.30 with 30 Hz actions, 14.1 kPa and
    # 0.68 kg with the on-change actions' own width and lift)
    names = list(loaded.alignment.names)
    final = belief.property_mean[n - 1]
    assert len(st) == 7
    assert abs(final[names.index("stiffness")] - truth["stiffness"]) <= 0.25 * truth["stiffness"], final
    assert abs(final[names.index("mass")] - truth["mass"]) <= 0.1, final
    out = tmp_path / "run"
    cmd = ["ros2", "run", "cmlf_ros", "pipeline", "-c", str(rig_pipeline_config(tmp_path / "pipeline.yaml")),
           "--bag", str(bag), "--rate", "0", "--record", str(out), "--record-topics", "/object_properties",
           "/cmlf/visual_obs"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=REPO, env=vendor_env())
    assert proc.returncode == 0, proc.stdout[-3000:]
    trace = read_belief(out, allow_partial=True)
    assert trace.steps.tolist() == list(range(n)), proc.stdout[-3000:]
    assert trace.visual_observed[:n].all() and trace.tactile_observed[:n].all(), proc.stdout[-3000:]
    ranges = loaded.alignment.ranges[:, 1] - loaded.alignment.ranges[:, 0]
    m = len(trace.steps)
    dm = np.abs(trace.mean - belief.property_mean[:m]) / ranges
    ds = np.abs(trace.std - belief.property_std[:m]) / ranges
    assert dm.max() <= 1e-3 and ds.max() <= 1e-3, (dm.max(0), ds.max(0))
    # the mask projector released the object where infer_bag did: its observations equal the
    # offline ones, the steps after the release included
    ep, f = profile_features
    k_rel = int(np.searchsorted(f["t_k"], f["info"]["release_ns"]))
    assert k_rel < n
    vis = {int(round((v.header.stamp.sec * 10**9 + v.header.stamp.nanosec - t0) * 3 / 1e9)): v
           for v in read_properties(out, "/cmlf/visual_obs")}
    assert sorted(vis) == list(range(n))
    for k, v in vis.items():
        gray = np.frombuffer(bytes(v.gray.data), np.float32).reshape(f["vision"][k, 0].shape)
        depth = np.frombuffer(bytes(v.depth.data), np.float32).reshape(f["vision"][k, 1].shape)
        assert bool(v.valid) == bool(f["mask_v"][k]), k
        assert np.abs(gray - f["vision"][k, 0]).max() <= 1e-3 and np.abs(depth - f["vision"][k, 1]).max() <= 1e-3, k
    # and the filter's published pose stays where the object was put down (mocap; 37 mm off with
    # the actions' widths alone, the object still on the retracting tool)
    props = {int(m.step): m for m in read_properties(out, "/object_properties")}
    ms = np.asarray(ep.mocap_stamps_ns)
    for k in range(k_rel, n):
        p = props[k].pose.pose.position
        true = np.asarray(ep.object_pose[int(np.searchsorted(ms, f["t_k"][k], side="right")) - 1][:3])
        assert np.linalg.norm([p.x - true[0], p.y - true[1], p.z - true[2]]) <= 0.01, (k, p, true)
