"""`calibrate` as a user runs it: a rig's bags and a labels.yaml in, a model directory out that
`infer_bag` loads; bad labels get one line and exit code 2, never a traceback."""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
MODEL = REPO / "models" / "cmlf_w-cm"


def run(*args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    return subprocess.run(["ros2", "run", "cmlf_ros", *args], capture_output=True, text=True, timeout=timeout,
                          cwd=REPO)


@pytest.fixture(scope="module")
def rig_bags(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rig_bags")
    proc = run("simulate", "--objects", "cylinder_h120_t0", "cube_h150_t2", "--configs", "5", "--rig", "random",
               "--rig-seed", "21", "--out", str(out), "--workers", "2", "--no-progress")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert sorted(p.name for p in out.iterdir()) == ["cube_h150_t2__c05__r0", "cylinder_h120_t0__c05__r0"]
    assert (out / "cube_h150_t2__c05__r0" / "rig.yaml").is_file()
    return out


def calibrate(bags: Path, labels: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    return run("calibrate", "--bags", str(bags), "--labels", str(labels), "--model", str(MODEL), "--out", str(out),
               *extra)


@pytest.mark.parametrize("text, message", [
    ("sphere_h100_t0: {mass: 0.3}\n", "'sphere_h100_t0' name(s) no bag of --bags"),
    ("cube_h150_t2: {weight: 0.5}\n", "'cube_h150_t2': unknown property 'weight'; expected one of shape, size"),
    ("cube_h150_t2: {mass: 30}\n", "'cube_h150_t2.mass' = 30 is outside its physical range [0, 3]"),
    ("cube_h150_t2: {mass: heavy}\n", "'cube_h150_t2.mass' is 'heavy', expected a number"),
    ("- just a list\n", "expected a mapping of bag or object names to properties"),
])
def test_bad_labels_get_one_line_and_exit_2(rig_bags, tmp_path, text, message):
    labels = tmp_path / "labels.yaml"
    labels.write_text(text)
    proc = calibrate(rig_bags, labels, tmp_path / "out")
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert not (tmp_path / "out").exists()


def test_too_few_labelled_episodes_for_a_property(rig_bags, tmp_path):
    labels = tmp_path / "labels.yaml"
    labels.write_text("cube_h150_t2: {mass: 0.5, friction: 0.35}\ncylinder_h120_t0__c05__r0: {mass: 0.3}\n")
    proc = calibrate(rig_bags, labels, tmp_path / "out", "--min-episodes", "2")
    assert proc.returncode == 2, proc.stderr
    assert "too few labelled usable episodes for friction (1 < --min-episodes 2)" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_a_calibrated_model_is_written_and_loaded_by_infer_bag(rig_bags, tmp_path):
    labels = tmp_path / "labels.yaml"
    labels.write_text("cube_h150_t2: {mass: 0.5, visual_texture: 0.39}\n"
                      "cylinder_h120_t0__c05__r0: {mass: 0.3, visual_texture: 1.0, stiffness: 3000}\n")
    out = tmp_path / "my_rig"
    proc = calibrate(rig_bags, labels, out)
    assert proc.returncode == 0, proc.stderr[-2000:]
    cal = json.loads((out / "rig_calibration.json").read_text())
    assert cal["format"] == "cmlf-rig-calibration/1"
    assert cal["properties"]["mass"]["episodes"] == 2 and cal["properties"]["stiffness"]["episodes"] == 1
    assert cal["properties"]["friction"]["episodes"] == 0 and cal["properties"]["friction"]["offset"] == 0.0
    assert (out / "weights.pt").is_file() and (out / "belief.npz").is_file()
    again = calibrate(rig_bags, labels, out)
    assert again.returncode == 2 and "exists; pass --overwrite" in again.stderr
    bag = rig_bags / "cube_h150_t2__c05__r0"
    plain, calibrated = tmp_path / "plain.json", tmp_path / "calibrated.json"
    for model, js in ((MODEL, plain), (out, calibrated)):
        proc = run("infer_bag", str(bag), "--model", str(model), "--every", "200", "--json", str(js))
        assert proc.returncode == 0, proc.stderr[-2000:]
    a, b = json.loads(plain.read_text()), json.loads(calibrated.read_text())
    m = a["names"].index("mass")
    # both calibration bags pull the mass towards their labels: the calibrated model reads this bag differently
    assert abs(b["mean"][-1][m] - a["mean"][-1][m]) > 1e-4
    assert abs(b["mean"][-1][m] - 0.5) <= abs(a["mean"][-1][m] - 0.5) + 1e-3


def test_one_labelled_size_narrows_the_size_std_on_the_rigs_next_object(rig_bags, tmp_path):
    """The cube's label teaches the rig's depth scale: the cylinder's size std falls to about
    half (the offset's predictive std, 0.2 pseudo-episodes) and the truth stays within it."""
    labels = tmp_path / "labels.yaml"
    labels.write_text("cube_h150_t2: {size: 0.15}\n")
    out = tmp_path / "my_rig"
    proc = calibrate(rig_bags, labels, out, "--min-episodes", "1")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "size: 1 ep" in proc.stdout and "std x0.55" in proc.stdout, proc.stdout
    bag = rig_bags / "cylinder_h120_t0__c05__r0"
    got = {}
    for name, model in (("plain", MODEL), ("calibrated", out)):
        js = tmp_path / f"{name}.json"
        proc = run("infer_bag", str(bag), "--model", str(model), "--every", "200", "--json", str(js))
        assert proc.returncode == 0, proc.stderr[-2000:]
        got[name] = json.loads(js.read_text())
    j = got["plain"]["names"].index("size")
    (m0, s0), (m1, s1) = ((got[n]["mean"][-1][j], got[n]["std"][-1][j]) for n in ("plain", "calibrated"))
    assert s1 == pytest.approx(0.553 * s0, rel=0.05)         # the floor, 1.15 % of the size, scaled
    # the depth scale read 1.1 % small here: the error falls to within 1 mm and stays within 2 std
    assert abs(m1 - 0.120) <= min(0.001, 2 * s1) and abs(m1 - 0.120) < abs(m0 - 0.120)
