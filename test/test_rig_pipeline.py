"""A `simulate --profile papillarray-realsense` bag through all four nodes (max-rate lossless
replay, the pipeline) with config/papillarray.yaml and config/realsense.yaml: every step of the
episode is published with both modalities, and the belief equals infer_bag on the same bag
within 1e-3 of each property's range. Its actions come only on phase change: the measured
width and lift (/gripper/joint_states, /gripper/pose) keep stiffness and mass at the truth."""
from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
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


def test_profile_bag_through_the_nodes_equals_infer_bag(tmp_path):
    from cmlf_ros.bagio.episode_reader import read_action_phases
    from cmlf_ros.core.catalog import get_object
    from cmlf_ros.core.step_grid import step_time_ns
    from cmlf_ros.sim.protocol import get_config
    from cmlf_ros.sim.rig_profile import record_profile_episode
    from cmlf_ros.tools.belief_report import read_belief
    from cmlf_ros.tools.infer_bag import infer_bag

    bag = tmp_path / "episode"
    record_profile_episode("papillarray-realsense", get_object("cylinder_h120_t0"), get_config(9), 3, 0, bag,
                           duration_scale=0.1, frame_rate_hz=3.0)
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
           "--bag", str(bag), "--rate", "0", "--record", str(out), "--record-topics", "/object_properties"]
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
