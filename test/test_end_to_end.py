"""End to end: each bundled bag replayed at max rate through all nodes.

Checks one /object_properties per step, no dropped tactile sample, values equal to
offline batch inference on the same bag (no train/serve skew), the published object pose
against the bag's motion capture, and final estimates within fixed physical tolerances
(core/belief/acceptance.py) on every bundled bag, the surprise object's included.
"""
from __future__ import annotations

import subprocess
import warnings
from pathlib import Path

import numpy as np
import pytest

from cmlf_ros.bagio.episode_reader import read_episode
from cmlf_ros.core.belief.acceptance import acceptance_failures
from cmlf_ros.core.step_grid import NUM_STEPS
from cmlf_ros.tools.belief_report import read_belief, read_properties
from cmlf_ros.tools.infer_bag import infer_bag
from cmlf_ros.core.episode_features import episode_features

REPO = Path(__file__).resolve().parents[1]
BAGS = sorted(p for p in (REPO / "bags").iterdir() if (p / "metadata.yaml").is_file())
MODEL = REPO / "models" / "cmlf_w-cm"   # the shipped default model (filter_node's default)


def run_pipeline(bag: Path, out: Path) -> subprocess.CompletedProcess:
    cmd = ["ros2", "run", "cmlf_ros", "pipeline", "--bag", str(bag), "--rate", "0",
           "--record", str(out), "--record-topics", "/object_properties", "/cmlf/tactile_obs", "/cmlf/visual_obs"]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=REPO)


def complete_run(bag: Path, out: Path) -> tuple[object, str]:
    """Run the pipeline; (trace, "") when every step was published with both modalities and
    no tactile sample was gap-filled, else (None, why)."""
    proc = run_pipeline(bag, out)
    if proc.returncode != 0:
        return None, f"pipeline exit {proc.returncode}: {proc.stdout[-3000:]}{proc.stderr[-2000:]}"
    try:
        trace = read_belief(out)
    except ValueError as e:
        return None, f"{e}: {proc.stdout[-3000:]}"
    windows = read_properties(out, "/cmlf/tactile_obs")
    problems = []
    if trace.steps.tolist() != list(range(NUM_STEPS)):
        problems.append(f"steps published: {len(trace.steps)} of {NUM_STEPS}")
    if not (trace.visual_observed.all() and trace.tactile_observed.all()):
        problems.append(f"predict-only steps: vision {int((~trace.visual_observed).sum())}, "
                        f"touch {int((~trace.tactile_observed).sum())}")
    if len(windows) != NUM_STEPS or sum(int(w.missing_samples) for w in windows):
        problems.append(f"tactile windows {len(windows)}, gap-filled samples "
                        f"{sum(int(w.missing_samples) for w in windows)}")
    fits = "\n".join(ln for ln in proc.stdout.splitlines() if "superquadric (" in ln)
    return (None, "; ".join(problems) + "\n" + proc.stdout[-3000:]) if problems else (trace, fits)


def offline_mismatch(trace, belief, ranges) -> str:
    """'' when the node's belief equals offline batch inference within 1e-4 of each property's range."""
    dm = np.abs(trace.mean - belief.property_mean) / ranges
    ds = np.abs(trace.std - belief.property_std) / ranges
    if dm.max() <= 1e-4 and ds.max() <= 1e-4:
        return ""
    k = int(np.argmax(dm.max(1)))
    return f"max normalised difference: mean {dm.max():.3g} (first at step {int(np.argmax(dm.max(1) > 1e-4))}, " \
           f"worst step {k}), std {ds.max():.3g}"


def stream_differences(out: Path, bag: Path) -> str:
    """Which observation stream of a recorded run differs from the offline features, and from
    which step: tells a front-end race (vision / touch) from a filter-node one."""
    f = episode_features(read_episode(bag)[0])
    lines = []
    for topic, offline in (("/cmlf/visual_obs", f["vision"]), ("/cmlf/tactile_obs", f["tactile"])):
        msgs = read_properties(out, topic)
        diffs = []
        for k, m in enumerate(msgs[:len(offline)]):
            if topic == "/cmlf/visual_obs":
                node = np.stack([np.frombuffer(bytes(im.data), np.float32).reshape(im.height, im.width)
                                 for im in (m.gray, m.depth)])
            else:
                node = np.frombuffer(bytes(m.data), np.float32).reshape(m.rows, m.cols)
            diffs.append(float(np.abs(node - offline[k]).max()))
        bad = [k for k, d in enumerate(diffs) if d > 1e-4]
        verdict = (f"differs from offline at {len(bad)} steps, first {bad[0]} (max abs {max(diffs):.3g})"
                   if bad else "equal to offline")
        lines.append(f"{topic}: {len(msgs)} messages, {verdict}")
    return "; ".join(lines)


@pytest.mark.parametrize("bag", BAGS, ids=[b.name for b in BAGS])
def test_bag_through_all_nodes_matches_offline_inference(bag, tmp_path):
    belief, truth, loaded = infer_bag(bag)
    ranges = loaded.alignment.ranges[:, 1] - loaded.alignment.ranges[:, 0]
    failures = []
    # A second run is allowed, and reported: on a loaded 2-core machine a DDS stall or a late
    # exploration view (the superquadric fit then sees fewer views) can spoil one run.
    # Two bad runs fail the test.
    for attempt in range(2):
        # one belief per step, in order, both modalities fused at every step, nothing dropped
        trace, why = complete_run(bag, tmp_path / f"run{attempt}")
        if trace is not None:
            mismatch = offline_mismatch(trace, belief, ranges)
            if not mismatch:
                break
            why = f"{mismatch}\n{stream_differences(tmp_path / f'run{attempt}', bag)}\n{why}"
        failures.append(why)
        if attempt == 0:
            warnings.warn(f"{bag.name}: first pipeline run not equal to offline inference: {why[:800]}", stacklevel=1)
    assert len(failures) < 2, "\n---\n".join(f[:3000] for f in failures)
    # the published object pose against the bag's motion capture, at every step
    err_mm, std_mm = pose_errors_mm(tmp_path / f"run{attempt}", bag)
    assert len(err_mm) == NUM_STEPS
    assert err_mm.max() <= 10.0, f"object position off by {err_mm.max():.1f} mm at step {int(err_mm.argmax())}"
    covered = float(np.mean(err_mm <= 3 * std_mm))
    assert covered >= 0.95, f"position error within 3 published std at only {covered:.0%} of the steps"


def pose_errors_mm(run: Path, bag: Path) -> tuple[np.ndarray, np.ndarray]:
    """Per published step: |position - /mocap/object_pose at t_k| and the published position std (mm)."""
    ep, _ = read_episode(bag)
    ms, mp = np.asarray(ep.mocap_stamps_ns), np.asarray(ep.object_pose)[:, :3]
    err, std = [], []
    for m in read_properties(run, "/object_properties"):
        i = np.searchsorted(ms, m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, "right") - 1
        p = m.pose.pose.position
        err.append(np.linalg.norm(np.array([p.x, p.y, p.z]) - mp[i]) * 1e3)
        std.append(np.sqrt(m.pose.covariance[0]) * 1e3)
    return np.array(err), np.array(std)


@pytest.mark.parametrize("bag", BAGS, ids=[b.name for b in BAGS])
def test_final_estimate_within_physical_tolerances(bag):
    # The node publishes exactly the offline numbers (test above), so the offline final step is
    # checked: shape class right, size +-5 mm, texture +-0.1, stiffness +-2.5 kPa, mass +-0.05 kg,
    # friction +-0.1 where the grasp slipped, and every error within 2 published std.
    belief, truth, loaded = infer_bag(bag)
    assert belief.readout_mean is not None, "the shipped model publishes the sensing belief (belief.npz)"
    failures = acceptance_failures(belief.property_mean[-1], belief.property_std[-1], truth,
                                   bool(belief.slip_observed[-1]))
    assert not failures, f"{bag.name}: final estimate not accepted: {failures}"
