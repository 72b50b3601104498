"""A user's own objects, whose physics does not follow their look: two decorrelated objects,
simulated and inferred with the README's commands (`simulate --random-objects`, `infer_bag
--json`). The sensing belief must measure stiffness and mass by touch where the paper's
look-based read-out recalls the catalogue's values."""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from cmlf_ros.core.belief.acceptance import TOLERANCE
from cmlf_ros.core.catalog import STIFFNESS_BY_SHAPE, SHAPES, random_object

REPO = Path(__file__).resolve().parents[1]
SEED = 7


@pytest.fixture(scope="module")
def bags(tmp_path_factory) -> list[Path]:
    out = tmp_path_factory.mktemp("decorrelated")
    proc = subprocess.run(["ros2", "run", "cmlf_ros", "simulate", "--random-objects", "2", "--seed", str(SEED),
                           "--out", str(out), "--no-progress"], capture_output=True, text=True, timeout=600, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    found = sorted(p for p in out.iterdir() if (p / "metadata.yaml").is_file())
    assert [p.name for p in found] == [f"random{SEED}_0__c00__r0", f"random{SEED}_1__c00__r0"]
    return found


def infer(bag: Path, tmp: Path, belief: str) -> dict:
    js = tmp / f"{bag.name}_{belief}.json"
    proc = subprocess.run(["ros2", "run", "cmlf_ros", "infer_bag", str(bag), "--belief", belief, "--every", "200",
                           "--json", str(js)], capture_output=True, text=True, timeout=600, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(js.read_text())


@pytest.mark.parametrize("i", [0, 1])
def test_touch_measures_what_the_look_does_not_predict(bags, tmp_path, i):
    obj = random_object(SEED, i)
    # the test is only meaningful if this object's stiffness is far from its shape's catalogue value
    assert abs(obj.stiffness - STIFFNESS_BY_SHAPE[SHAPES.index(obj.shape)]) > 4000
    sensing, paper = infer(bags[i], tmp_path, "sensing"), infer(bags[i], tmp_path, "paper")
    names = sensing["names"]
    final = {n: np.array(sensing["mean"][-1])[j] for j, n in enumerate(names)}
    truth = sensing["truth"]
    assert truth["stiffness"] == pytest.approx(obj.stiffness) and truth["mass"] == pytest.approx(obj.mass)
    assert round(final["shape"]) == truth["shape"]
    for n in ("size", "visual_texture", "stiffness", "mass"):
        assert abs(final[n] - truth[n]) <= TOLERANCE[n], f"{n}: {final[n]:.4g} vs truth {truth[n]:.4g}"
    k = names.index("stiffness")
    paper_err = abs(paper["mean"][-1][k] - truth["stiffness"])
    assert abs(final["stiffness"] - truth["stiffness"]) < paper_err / 3, "touch, not the look, sets the stiffness"
    # the std shrinks with the evidence: the final stiffness std is a fraction of the first step's
    assert sensing["std"][-1][k] < 0.3 * sensing["std"][0][k]
