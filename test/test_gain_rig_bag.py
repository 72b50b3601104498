"""The bag the rig work began with: the bundled cylinder's episode (configuration 5, truth
mu 0.10) recorded on rigs whose only difference is a per-pillar, per-axis gain error. With the
read-out of that time its friction read 625 +- 0.12 from step 30 on. Through the user's commands
(`simulate --rig random:gain` -> `infer_bag --json`), on three such rigs every published friction
of every step is finite and inside its physical range, and the final one lies within 2 std of
the truth."""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from cmlf_ros.core.belief.bounds import PHYSICAL_RANGES

REPO = Path(__file__).resolve().parents[1]
FRICTION = 5                   # index in the belief's property order
RIG_SEEDS = (3, 8, 13)


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ros2", "run", "cmlf_ros", *args], capture_output=True, text=True, timeout=600, cwd=REPO)


@pytest.mark.parametrize("rig_seed", RIG_SEEDS)
def test_friction_on_a_gain_error_rig_stays_physical_and_honest(rig_seed, tmp_path):
    proc = run("simulate", "--objects", "cylinder_h120_t0", "--configs", "5", "--rig", "random:gain",
               "--rig-seed", str(rig_seed), "--out", str(tmp_path / "bags"), "--no-progress")
    assert proc.returncode == 0, proc.stderr[-2000:]
    bag = next(p for p in (tmp_path / "bags").iterdir() if (p / "metadata.yaml").is_file())
    rig = (bag / "rig.yaml").read_text()
    assert "gain" in rig
    proc = run("infer_bag", str(bag), "--every", "200", "--json", str(tmp_path / "belief.json"))
    assert proc.returncode == 0, proc.stderr[-2000:]
    b = json.loads((tmp_path / "belief.json").read_text())
    mu, sd = np.array(b["mean"])[:, FRICTION], np.array(b["std"])[:, FRICTION]
    lo, hi = PHYSICAL_RANGES[FRICTION]
    assert np.isfinite(mu).all() and np.isfinite(sd).all() and (sd > 0).all()
    assert ((mu >= lo) & (mu <= hi)).all(), (mu.min(), mu.max())
    truth = b["truth"]["friction"]
    assert truth == pytest.approx(0.10)
    assert abs(mu[-1] - truth) <= 2.0 * sd[-1], (mu[-1], sd[-1])
