"""A rig the read-out was not fitted to, through the user's commands: `simulate --rig random` ->
`infer_bag` is honest (every mean in its range, the truth within its std); `calibrate` on 10 bags
of one rig -> `infer_bag` on 5 more bags of that rig errs less; a filter node started with the
calibrated model publishes what `infer_bag` computes with it."""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from cmlf_ros.core.belief.bounds import PHYSICAL_RANGES
from cmlf_ros.core.catalog import PROPERTY_RANGES, random_objects

REPO = Path(__file__).resolve().parents[1]
MODEL = REPO / "models" / "cmlf_w-cm"
RIG_SEED = 31                  # one unseen rig: every bag of this module is recorded on it
OBJECT_SEED = 77               # unseen decorrelated objects: their physics do not follow their look
NAMES = ("shape", "size", "visual_texture", "stiffness", "mass", "friction")


def run(*args: str, timeout: int = 900) -> subprocess.CompletedProcess:
    return subprocess.run(["ros2", "run", "cmlf_ros", *args], capture_output=True, text=True, timeout=timeout,
                          cwd=REPO)


@pytest.fixture(scope="module")
def rig_bags(tmp_path_factory) -> list[Path]:
    """15 bags of one rig, object i's bag at index i."""
    out = tmp_path_factory.mktemp("rig31")
    proc = run("simulate", "--random-objects", "15", "--seed", str(OBJECT_SEED), "--configs", "all", "--rig", "random",
               "--rig-seed", str(RIG_SEED), "--out", str(out), "--workers", "2", "--no-progress")
    assert proc.returncode == 0, proc.stderr[-2000:]
    bags = sorted((p for p in out.iterdir() if (p / "metadata.yaml").is_file()),
                  key=lambda p: int(p.name.split("__")[0].rsplit("_", 1)[1]))
    assert len(bags) == 15 and all((b / "rig.yaml").is_file() for b in bags)
    return bags


@pytest.fixture(scope="module")
def calibrated(rig_bags, tmp_path_factory) -> Path:
    """The shipped model calibrated with the first 10 bags and all their labels."""
    tmp = tmp_path_factory.mktemp("rig31_calibration")
    labels = {o.object_id: {"size": o.height, "visual_texture": o.brightness, "stiffness": o.stiffness,
                            "mass": o.mass, "friction": o.friction} for o in random_objects(15, OBJECT_SEED)[:10]}
    (tmp / "labels.yaml").write_text("\n".join(f"{k}: {json.dumps(v)}" for k, v in labels.items()) + "\n")
    bag_dir = tmp / "calibration_bags"
    bag_dir.mkdir()
    for b in rig_bags[:10]:
        (bag_dir / b.name).symlink_to(b)
    out = tmp / "rig31_model"
    proc = run("calibrate", "--bags", str(bag_dir), "--labels", str(tmp / "labels.yaml"), "--model", str(MODEL),
               "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "10 labelled episode(s) of 10 bag(s)" in proc.stdout
    return out


def infer(bag: Path, model: Path, js: Path) -> dict:
    proc = run("infer_bag", str(bag), "--model", str(model), "--every", "200", "--json", str(js))
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(js.read_text())


def normalised_errors(result: dict) -> np.ndarray:
    """(5,) |final error| / catalogue span of the five continuous properties."""
    mean = np.array(result["mean"][-1])
    truth = np.array([result["truth"][n] for n in NAMES])
    span = np.array([PROPERTY_RANGES[n][1] - PROPERTY_RANGES[n][0] for n in NAMES])
    return (np.abs(mean - truth) / span)[1:]


def test_a_shifted_rig_is_honest_without_calibration(rig_bags, tmp_path):
    res = [infer(b, MODEL, tmp_path / f"{b.name}.json") for b in rig_bags[10:]]
    z = []
    for r in res:
        mean, std = np.array(r["mean"]), np.array(r["std"])
        assert np.isfinite(mean).all() and np.isfinite(std).all()
        lo, hi = np.array(PHYSICAL_RANGES).T
        assert ((mean >= lo) & (mean <= hi)).all(), "a published mean left its physical range"
        truth = np.array([r["truth"][n] for n in NAMES])
        z.append(np.abs(mean[-1] - truth)[1:] / std[-1][1:])
    z = np.array(z)
    # the truth within 3 std for every property of every episode; the old belief missed by 5-4000 std here
    assert z.max() <= 3.0, f"error / std per episode and property:\n{np.round(z, 2)}"


def test_calibrating_on_ten_bags_lowers_the_error_on_five_more(rig_bags, calibrated, tmp_path):
    """The rig's own error (its depth scale: the size) falls by half on bags the calibration did
    not see; the errors that are each episode's own (the grasp for friction, docs/rigs.md) may
    not fall, but no property gets worse by more than a quarter plus 0.5 % of its span."""
    test_bags = rig_bags[10:]
    before = np.array([normalised_errors(infer(b, MODEL, tmp_path / f"u_{b.name}.json")) for b in test_bags])
    after = np.array([normalised_errors(infer(b, calibrated, tmp_path / f"c_{b.name}.json")) for b in test_bags])
    rms_before, rms_after = np.sqrt((before ** 2).mean(axis=0)), np.sqrt((after ** 2).mean(axis=0))
    report = f"normalised RMS error per property {NAMES[1:]}: {np.round(rms_before, 4)} -> {np.round(rms_after, 4)}"
    assert rms_after[0] < 0.5 * rms_before[0], report
    assert (rms_after <= 1.25 * rms_before + 0.005).all(), report


def test_a_node_with_the_calibrated_model_equals_infer_bag(rig_bags, calibrated, tmp_path):
    import yaml
    from cmlf_ros.tools.belief_report import read_belief
    from cmlf_ros.tools.infer_bag import infer_bag
    cfg_path = REPO / "src" / "cmlf_ros" / "config" / "pipeline.yaml"
    cfg = yaml.safe_load(cfg_path.read_text())
    cfg["pipeline"]["dds_profile"] = str(cfg_path.parent / cfg["pipeline"]["dds_profile"])
    replay = cfg["pipeline"].get("replay") or {}
    if replay.get("qos_overrides"):
        replay["qos_overrides"] = str(cfg_path.parent / replay["qos_overrides"])
    cfg["parameters"]["filter_node"]["ros__parameters"]["model"] = str(calibrated)
    (tmp_path / "pipeline.yaml").write_text(yaml.safe_dump(cfg))
    bag = rig_bags[12]
    proc = subprocess.run(["ros2", "run", "cmlf_ros", "pipeline", "--config", str(tmp_path / "pipeline.yaml"),
                           "--bag", str(bag), "--rate", "0", "--record", str(tmp_path / "run")],
                          capture_output=True, text=True, timeout=600, cwd=REPO)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    trace = read_belief(tmp_path / "run")
    belief, _, loaded = infer_bag(bag, calibrated)
    assert loaded.belief.calibration is not None
    ranges = loaded.alignment.ranges[:, 1] - loaded.alignment.ranges[:, 0]
    assert len(trace.steps) == len(belief.property_mean)
    dm = np.abs(trace.mean - belief.property_mean) / ranges
    ds = np.abs(trace.std - belief.property_std) / ranges
    assert dm.max() <= 1e-3 and ds.max() <= 1e-3, f"node vs infer_bag: mean {dm.max():.3g}, std {ds.max():.3g}"
