"""Trainer / dataset / evaluator with a tiny model on a synthetic dataset (no simulator)."""
from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from cmlf_ros.core.model import CMLFFilter, load_model
from cmlf_ros.training import evaluate, trainer
from cmlf_ros.training.dataset import EpisodeStore, PreparedEpisodes, assign_splits, vision_from_uint8

sys.path.insert(0, str(Path(__file__).parent))
from model_helpers import write_synthetic_dataset

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    d = tmp_path_factory.mktemp("ds")
    write_synthetic_dataset(d, n=12, t=8)
    return d


def test_dataset_normalisation_from_train_only(ds):
    st = EpisodeStore.open(ds)
    tr = st.indices("train")
    assert len(tr) == 8 and len(st.indices("val")) == 2 and len(st.indices("test")) == 2
    assert st.arr["vision"].dtype == np.uint8 and st.arr["tactile"].dtype == np.float16
    assert isinstance(st.arr["vision"], np.memmap)
    n = st.normalisation
    tac = np.asarray(st.arr["tactile"][tr], np.float32)
    np.testing.assert_allclose(n["tactile_min"], tac.min(axis=(0, 1, 2)), rtol=1e-6)
    np.testing.assert_allclose(n["tactile_max"], tac.max(axis=(0, 1, 2)), rtol=1e-6)
    vis = [vision_from_uint8(st.arr["vision"][i][st.arr["mask_v"][i]]) for i in tr]
    np.testing.assert_allclose(n["visual_max"], np.max([v.max(axis=(0, 2, 3)) for v in vis], 0), rtol=1e-6)
    # statistics from train only: recomputing them over all episodes differs
    alltac = np.asarray(st.arr["tactile"], np.float32)
    assert not np.allclose(n["tactile_max"], alltac.max(axis=(0, 1, 2)))
    s = assign_splits(100, 0)
    assert (s == 0).sum() == 80 and (s == 1).sum() == 10 and (s == 2).sum() == 10


def test_train_resume_export_and_filter(ds, tmp_path):
    out, mdl = tmp_path / "run", tmp_path / "model"
    base = ["--data", str(ds), "--out", str(out), "--preset", "tiny", "--batch-size", "4", "--no-progress",
            "--lr", "3e-3"]
    trainer.main(base + ["--epochs", "3"])
    ck = torch.load(out / "checkpoint.pt", weights_only=True)
    assert ck["epoch"] == 3
    trainer.main(base + ["--epochs", "8", "--resume", "--export", str(mdl)])
    hist = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [h["epoch"] for h in hist] == list(range(1, 9))
    assert hist[-1]["recon_t"] < hist[0]["recon_t"]
    assert hist[0]["cm_gate"] == 0.0 and hist[-1]["cm_gate"] == 1.0  # switched on after 25 %
    lm = load_model(mdl)
    assert lm.alignment is not None and lm.meta["epochs"] == 8
    # the exported alignment records what the validation split chose, and is fit on every step
    choice = lm.meta["alignment_choice"]
    assert choice["last_steps"] == 0 and choice["uncertainty"] == lm.alignment.uncertainty
    assert f"{choice['align_on']}/{choice['grouping']}/{choice['ridge']:g}" in lm.meta["alignment_validation_nmse"]
    assert lm.config.align_on == choice["align_on"]
    st = EpisodeStore.open(ds)
    np.testing.assert_allclose(lm.model.tac_min.numpy(), st.normalisation["tactile_min"], rtol=1e-6)
    # online filter on SI inputs == batched pass on the dataset's prepared inputs
    i = int(st.indices("test")[0])
    e = st.episode(i)
    feat = evaluate.run_episodes(lm.model, st, [i])["feat"]   # the offline batch path (alignment, evaluation)
    prep = PreparedEpisodes(lm.model, st, [i])                  # the training cache (float16)
    with torch.no_grad():
        res = lm.model.forward_sequence(prep.vis.float(), prep.tac.float(), prep.action, prep.mask_v, prep.mask_t)
    f = CMLFFilter(lm)
    for t in range(e["action"].shape[0]):
        o = f.step(e["vision"][t] if e["mask_v"][t] else None, e["tactile"][t], e["action"][t])
        np.testing.assert_allclose(o.feature_mean, feat[0, t], atol=1e-5)
        np.testing.assert_allclose(o.feature_mean, res["feat_mu"][0, t].numpy(), atol=2e-2)
    assert o.property_mean.shape == (6,)
    # a fresh run (no --resume) into the same directory starts its epoch log over
    trainer.main(base + ["--epochs", "1"])
    assert [json.loads(line)["epoch"] for line in (out / "metrics.jsonl").read_text().splitlines()] == [1]


def test_evaluator_outputs(ds, tmp_path):
    mdirs = []
    for v in ("joint", "wo-cm", "w-cm"):
        trainer.main(["--data", str(ds), "--out", str(tmp_path / v), "--preset", "tiny", "--variant", v,
                      "--epochs", "2", "--batch-size", "4", "--no-progress", "--export", str(tmp_path / f"m_{v}")])
        mdirs.append(str(tmp_path / f"m_{v}"))
    evaluate.main(["--data", str(ds), "--out", str(tmp_path / "eval"), "--models", *mdirs,
                   "--early-model", mdirs[-1]])
    ev = tmp_path / "eval"
    for f in ("table1.md", "table1.csv", "table1_heatmap.png", "temporal_nmse.png", "ttests.md", "logreg.md",
              "switch_on.md", "summary.json", "report.md", "calibration.md"):
        assert (ev / f).is_file(), f
    s = json.loads((ev / "summary.json").read_text())
    for v in ("joint", "wo-cm", "w-cm"):   # coverage of the published std: fractions, 2 std covers more than 1
        c1, c2 = (np.array(s["std_coverage"][v][k]) for k in ("within_1std", "within_2std"))
        assert c1.shape == (6,) and np.all((0 <= c1) & (c1 <= c2) & (c2 <= 1)), (v, c1, c2)
    assert set(s["table1"]) == {"nominal", "noise 0.2", "noise 0.4", "corruption 0.15", "corruption 0.35"}
    v = s["table1"]["nominal"]["w-cm"]["overall"]
    assert 0.0 <= v < 100.0
    assert s["table1"]["noise 0.4"]["w-cm"]["overall"] != v
    assert evaluate.holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ddp_two_process_gloo(ds, tmp_path):
    torchrun = shutil.which("torchrun") or str(Path(sys.executable).parent / "torchrun")
    env = dict(os.environ, PYTHONPATH=str(REPO / "src" / "cmlf_ros") + os.pathsep + os.environ.get("PYTHONPATH", ""),
               OMP_NUM_THREADS="1")
    out = tmp_path / "ddp"
    cmd = [torchrun, "--nproc_per_node", "2", "--master_port", str(_free_port()), "-m", "cmlf_ros.training.trainer",
           "--data", str(ds), "--out", str(out), "--preset", "tiny", "--epochs", "4", "--batch-size", "2",
           "--lr", "3e-3", "--no-progress", "--export", str(tmp_path / "ddp_model")]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    hist = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert len(hist) == 4  # written by rank 0 only
    assert hist[-1]["loss_mean_ranks"] < hist[0]["loss_mean_ranks"]
    assert torch.load(out / "checkpoint.pt", weights_only=True)["epoch"] == 4
    assert load_model(tmp_path / "ddp_model").alignment is not None


def test_seed_evaluation_pools_seeds_and_matches_the_single_model_table(ds, tmp_path):
    from cmlf_ros.training import evaluate_seeds
    mdirs = []
    for v in ("joint", "wo-cm", "w-cm"):
        for seed in (0, 1):
            m = tmp_path / f"m_{v}_s{seed}"
            trainer.main(["--data", str(ds), "--out", str(tmp_path / f"{v}_s{seed}"), "--preset", "tiny",
                          "--variant", v, "--epochs", "1", "--batch-size", "4", "--seed", str(seed),
                          "--no-progress", "--export", str(m)])
            mdirs.append(str(m))
    out = tmp_path / "seeds"
    assert evaluate_seeds.main(["--data", str(ds), "--out", str(out), "--models", *mdirs,
                                "--early-models", mdirs[-1]]) == 0
    s = json.loads((out / "seeds_summary.json").read_text())
    assert (out / "table1_seeds.png").stat().st_size > 10_000
    assert s["seeds"] == {"joint": [0, 1], "wo-cm": [0, 1], "w-cm": [0, 1], "w-cm (early 10%)": [1]}
    cell = s["table"]["nominal"]["w-cm"]["overall"]
    assert cell["mean"] == pytest.approx(np.mean(cell["per_seed"]))
    assert cell["per_seed"][0] != cell["per_seed"][1]          # two seeds, two different models
    # seed 0's number is the single-model evaluator's Table 1 cell for the same model
    evaluate.main(["--data", str(ds), "--out", str(tmp_path / "one"), "--models", mdirs[4], "--skip-logreg"])
    one = json.loads((tmp_path / "one" / "summary.json").read_text())
    assert cell["per_seed"][0] == pytest.approx(one["table1"]["nominal"]["w-cm"]["overall"], rel=1e-9)
    comps = {r["comparison"] for r in s["tests"]}
    assert comps == {"w-cm vs wo-cm", "wo-cm vs joint", "w-cm vs joint"}
    assert all(0.0 <= r["p_holm"] <= 1.0 and r["seed_wins"].endswith("/2") for r in s["tests"])
    text = (out / "findings.md").read_text()
    assert "(i) w-CM < wo-CM < Joint" in text and "(iv) late cross-modal switch-on" in text
    # a second run reads every model's numbers back from the per-model cache (the "early" model
    # here is the w-cm seed 1 directory: one file)
    assert len(list((out / "per_model").glob("*.npz"))) == 6
    assert evaluate_seeds.main(["--data", str(ds), "--out", str(out), "--models", *mdirs[:4]]) == 0
    again = json.loads((out / "seeds_summary.json").read_text())
    assert again["table"]["nominal"]["joint"] == s["table"]["nominal"]["joint"]
    assert set(again["seeds"]) == {"joint", "wo-cm"}
