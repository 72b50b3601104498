"""End to end: each bundled bag replayed at max rate through all nodes.

Checks one /object_properties per step, no dropped tactile sample, values equal to
offline batch inference on the same bag (no train/serve skew), and final estimates
within the tolerance the shipped model's card states (models/<id>/acceptance.json).
"""
from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from cmlf_ros.core.step_grid import NUM_STEPS
from cmlf_ros.tools.belief_report import read_belief, read_properties
from cmlf_ros.tools.infer_bag import infer_bag

REPO = Path(__file__).resolve().parents[1]
BAGS = sorted(p for p in (REPO / "bags").iterdir() if (p / "metadata.yaml").is_file())
MODEL = REPO / "models" / "cmlf_w-cm"   # the shipped default model (filter_node's default)
pytestmark = pytest.mark.skipif(not (MODEL / "config.json").is_file(), reason=f"no shipped model in {MODEL}")


def run_pipeline(bag: Path, out: Path) -> subprocess.CompletedProcess:
    cmd = ["ros2", "run", "cmlf_ros", "pipeline", "--bag", str(bag), "--rate", "0",
           "--record", str(out), "--record-topics", "/object_properties", "/cmlf/tactile_obs",
           "--grace-period", "10"]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=REPO)


@pytest.mark.parametrize("bag", BAGS, ids=[b.name for b in BAGS])
def test_bag_through_all_nodes_matches_offline_inference(bag, tmp_path):
    out = tmp_path / "run"
    proc = run_pipeline(bag, out)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    trace = read_belief(out)
    # one belief per step, in order, every step with both modalities fused
    assert trace.steps.tolist() == list(range(NUM_STEPS)), proc.stdout[-3000:]
    assert trace.visual_observed.all() and trace.tactile_observed.all()
    windows = read_properties(out, "/cmlf/tactile_obs")
    assert len(windows) == NUM_STEPS
    assert sum(int(w.missing_samples) for w in windows) == 0, "tactile samples were dropped"

    belief, truth, loaded = infer_bag(bag)
    ranges = loaded.alignment.ranges[:, 1] - loaded.alignment.ranges[:, 0]
    # compared in [0,1]-normalised units: 1e-4 of each property's range
    np.testing.assert_allclose(trace.mean / ranges, belief.property_mean / ranges, rtol=0, atol=1e-4)
    np.testing.assert_allclose(trace.std / ranges, belief.property_std / ranges, rtol=0, atol=1e-4)

    acceptance = json.loads((MODEL / "acceptance.json").read_text())
    names = list(loaded.alignment.names)
    for name, tol in acceptance["final_abs_error"].items():
        j = names.index(name)
        err = abs(trace.mean[-1, j] - truth[name])
        assert err <= tol, f"{bag.name}: final {name} error {err:.4g} > {tol} (model card tolerance)"
