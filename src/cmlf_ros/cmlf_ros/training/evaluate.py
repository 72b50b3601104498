"""Evaluation of trained CMLF models: the paper's Table 1 on our data (DESIGN.md section 8).

    python -m cmlf_ros.training.evaluate --data data/ds --out out/eval \
        --models models/cmlf_joint models/cmlf_wo-cm models/cmlf_w-cm [--early-model runs/w-cm-early/model]

* NMSE x 100 of [0,1]-normalised properties, averaged over test episodes and all time steps
  (per-step predictions = the alignment applied to each step's latent mean), per property and
  overall (mean of the six), under nominal input, additive Gaussian noise sigma 0.2 / 0.4 and
  frame corruption c 0.15 / 0.35 - perturbations on the pre-processed, normalised 128x128 /
  80x80 inputs at test time only; a corrupted frame is a missing observation (predict-only),
  drawn independently per modality and step; the same perturbation draws for every model.
  Cells are mean +- std over test episodes.
* temporal NMSE curves (nominal), convergence summary, the surprise set, logistic-regression
  accuracy on final latents (5-fold), paired t-tests (per-episode NMSE) with Holm-Bonferroni,
  and late (25 %) vs early (10 %) cross-modal switch-on when --early-model is given.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..core.model import load_model
from ..core.model.cmlf import CMLF
from .dataset import EpisodeStore
from .eval_plots import heatmap, temporal_plot
from .eval_stats import convergence, fmt, holm, logreg_accuracy, paired, stars

CONDITIONS: tuple[tuple[str, str, float], ...] = (
    ("nominal", "none", 0.0), ("noise 0.2", "noise", 0.2), ("noise 0.4", "noise", 0.4),
    ("corruption 0.15", "corrupt", 0.15), ("corruption 0.35", "corrupt", 0.35))
INTRINSIC = (3, 4, 5)


@torch.no_grad()
def run_episodes(model: CMLF, store: EpisodeStore, idx, kind: str = "none", level: float = 0.0, seed: int = 0,
                 chunk: int = 6, cm_gate=None) -> dict[str, np.ndarray]:
    """Batched filter over episodes with a test-time perturbation -> feature means "feat" and
    variances "feat_var" (N,T,D), and the masks used (N,T)."""
    model.eval()
    feats, fvars, masks_v, masks_t = [], [], [], []
    rng = np.random.default_rng(seed)
    for s in range(0, len(idx), chunk):
        ids = idx[s:s + chunk]
        eps = [store.episode(int(i)) for i in ids]
        vis = torch.from_numpy(np.stack([e["vision"] for e in eps]))
        tac = torch.from_numpy(np.stack([e["tactile"] for e in eps]))
        act = torch.from_numpy(np.stack([e["action"] for e in eps]))
        mv = torch.from_numpy(np.stack([e["mask_v"] for e in eps]))
        mt = torch.from_numpy(np.stack([e["mask_t"] for e in eps]))
        B, T = act.shape[:2]
        vn = model.normalise_visual(vis.flatten(0, 1))
        tn = model.normalise_tactile(tac.flatten(0, 1))
        if kind == "noise":
            g = torch.Generator().manual_seed(int(rng.integers(2 ** 31)))
            vn = vn + level * torch.randn(vn.shape, generator=g)
            tn = tn + level * torch.randn(tn.shape, generator=g)
        elif kind == "corrupt":
            mv = mv & torch.from_numpy(rng.random((B, T)) >= level)
            mt = mt & torch.from_numpy(rng.random((B, T)) >= level)
        vp, tp = model.pool_visual(vn), model.pool_tactile(tn)
        res = model.forward_sequence(vp.view(B, T, *vp.shape[1:]), tp.view(B, T, *tp.shape[1:]), act, mv, mt,
                                     cm_gate=cm_gate)
        feats.append(res["feat_mu"].numpy())
        fvars.append(res["feat_var"].numpy())
        masks_v.append(mv.numpy())
        masks_t.append(mt.numpy())
    return {"feat": np.concatenate(feats), "feat_var": np.concatenate(fvars), "mask_v": np.concatenate(masks_v), "mask_t": np.concatenate(masks_t)}


def sq_errors(alignment, feat: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(N,T,D) features, (N,6) normalised truth -> (N,T,6) squared errors."""
    N, T, D = feat.shape
    pred = alignment.predict_norm(feat.reshape(-1, D)).reshape(N, T, 6)
    return (pred - truth[:, None, :]) ** 2


def episode_nmse(lm, store: EpisodeStore, idx, kind: str = "none", level: float = 0.0, seed: int = 0) -> np.ndarray:
    """(N, 7) NMSE x 100 per episode over all steps of loaded model `lm`: the six properties
    and their mean, under a test-time perturbation (see :func:`run_episodes`)."""
    r = run_episodes(lm.model, store, idx, kind, level, seed=seed)
    e = (sq_errors(lm.alignment, r["feat"], store.arr["props_norm"][idx]) * 100.0).mean(1)
    return np.concatenate([e, e.mean(1, keepdims=True)], 1)


def std_coverage(alignment, feat: np.ndarray, feat_var: np.ndarray, truth: np.ndarray) -> dict[str, list]:
    """How often the truth lies within 1 and 2 published std: (N,T,D) latent means (and
    variances, needed for the UT), (N,6) normalised truth -> per-property fractions over
    episodes and steps (0.683 / 0.954 for a calibrated Gaussian)."""
    N, T, D = feat.shape
    if alignment.uncertainty == "calibrated":
        pred = alignment.predict_norm(feat.reshape(-1, D)).reshape(N, T, 6)
        std = np.broadcast_to(alignment.calibrated_std(np.arange(T))[None], pred.shape)
    else:
        pred, std = np.zeros((N, T, 6)), np.zeros((N, T, 6))
        for i in range(N):
            for t in range(T):
                pred[i, t], std[i, t] = alignment.predict_properties_norm(feat[i, t], feat_var[i, t], t)
    z = np.abs(pred - truth[:, None, :]) / np.maximum(std, 1e-12)
    return {"within_1std": (z <= 1).mean((0, 1)).tolist(), "within_2std": (z <= 2).mean((0, 1)).tolist()}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description="Table 1 replica and analyses for trained CMLF models.")
    p.add_argument("--data", required=True)
    p.add_argument("--models", nargs="+", required=True, help="model directories (labels = their variant)")
    p.add_argument("--out", required=True)
    p.add_argument("--early-model", default="", help="w-cm trained with early (10 %%) cross-modal switch-on")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--max-test", type=int, default=0)
    p.add_argument("--skip-logreg", action="store_true")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    store = EpisodeStore.open(args.data)
    names = store.meta["properties"]["names"]
    test_idx = store.indices("test")
    if args.max_test:
        test_idx = test_idx[: args.max_test]
    sur_idx = store.indices("surprise")
    truth = store.arr["props_norm"]
    models: dict[str, Any] = {}
    for d in args.models:
        lm = load_model(d)
        if lm.alignment is None:
            raise SystemExit(f"model {d} has no alignment.npz")
        models[lm.config.variant] = lm
    if args.early_model:
        models["w-cm (early 10%)"] = load_model(args.early_model)
    order = [v for v in ("joint", "baseline", "wo-cm", "w-cm", "w-cm (early 10%)") if v in models]
    t0 = time.time()
    # ---------------------------------------------------------------- Table 1
    per_ep: dict[tuple[str, str], np.ndarray] = {}      # (cond, variant) -> (N, 7) NMSE x100 per episode
    temporal: dict[str, np.ndarray] = {}
    final_err: dict[str, Any] = {}
    final_err_all: dict[str, Any] = {}   # over every aligned episode (train, val, test): the tail
    calib: dict[str, dict[str, list]] = {}
    al_idx = np.concatenate([store.indices(s) for s in ("train", "val", "test")])
    nominal_all: dict[str, dict[str, np.ndarray]] = {}  # variant -> run_episodes of the aligned episodes (test nominal + logreg)
    pos = {int(i): j for j, i in enumerate(al_idx)}

    def final_abs_errors(lm, feat: np.ndarray, idx: np.ndarray) -> dict[str, dict[str, float]]:
        fin = lm.alignment.predict_norm(feat[:, -1])
        span = lm.alignment.ranges[:, 1] - lm.alignment.ranges[:, 0]
        err = np.abs(fin - truth[idx]) * span                             # (N,6) SI
        return {names[j]: {"p50": float(np.percentile(err[:, j], 50)), "p95": float(np.percentile(err[:, j], 95)),
                           "max": float(err[:, j].max()), "n": int(len(idx))} for j in range(6)}

    for v in order:
        lm = models[v]
        if not args.skip_logreg:
            nominal_all[v] = run_episodes(lm.model, store, al_idx, "none", 0.0, seed=args.seed)
            final_err_all[v] = final_abs_errors(lm, nominal_all[v]["feat"], al_idx)
        for cname, kind, level in CONDITIONS:
            if kind == "none" and v in nominal_all:
                sel = [pos[int(i)] for i in test_idx]
                r = {k: nominal_all[v][k][sel] for k in ("feat", "feat_var")}
            else:
                r = run_episodes(lm.model, store, test_idx, kind, level, seed=args.seed)
            se = sq_errors(lm.alignment, r["feat"], truth[test_idx]) * 100.0   # (N,T,6)
            e = se.mean(1)
            per_ep[(cname, v)] = np.concatenate([e, e.mean(1, keepdims=True)], 1)
            if kind == "none":
                calib[v] = std_coverage(lm.alignment, r["feat"], r["feat_var"], truth[test_idx])
                temporal[v] = se.mean(0)                                      # (T,6)
                final_err[v] = final_abs_errors(lm, r["feat"], test_idx)
            print(f"[eval] {v:>16} {cname:<16} overall NMSE x100 = {per_ep[(cname, v)][:, 6].mean():.2f}",
                  file=sys.stderr, flush=True)
    rows = list(names) + ["overall"]
    table_vars = [v for v in order if v != "w-cm (early 10%)"]
    with open(out / "table1.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["property", "method"] + [f"{c} mean" for c, _, _ in CONDITIONS] + [f"{c} std" for c, _, _ in
                                                                                     CONDITIONS])
        for j, pn in enumerate(rows):
            for v in table_vars:
                ms = [per_ep[(c, v)][:, j].mean() for c, _, _ in CONDITIONS]
                ss = [per_ep[(c, v)][:, j].std() for c, _, _ in CONDITIONS]
                w.writerow([pn, v] + [f"{x:.4f}" for x in ms] + [f"{x:.4f}" for x in ss])
    md = [f"NMSE x 100 on {len(test_idx)} test episodes (mean ± std over episodes; lower is better; "
          "best per column in bold)", "",
          "| property | method | " + " | ".join(c for c, _, _ in CONDITIONS) + " |",
          "|---|---|" + "---|" * len(CONDITIONS)]
    wins: dict[str, bool] = {}
    for j, pn in enumerate(rows):
        best = {c: min(per_ep[(c, v)][:, j].mean() for v in table_vars) for c, _, _ in CONDITIONS}
        for v in table_vars:
            cells = []
            for c, _, _ in CONDITIONS:
                m = per_ep[(c, v)][:, j].mean()
                s = fmt(m, per_ep[(c, v)][:, j].std())
                cells.append(f"**{s}**" if m == best[c] else s)
            md.append(f"| {pn} | {v} | " + " | ".join(cells) + " |")
        if pn == "overall" and "w-cm" in table_vars:
            for c, _, _ in CONDITIONS:
                wins[c] = bool(per_ep[(c, "w-cm")][:, j].mean() == best[c])
    (out / "table1.md").write_text("\n".join(md) + "\n")
    heatmap(per_ep, rows, table_vars, CONDITIONS, out / "table1_heatmap.png")
    # ---------------------------------------------------------------- temporal curves
    temporal_plot(temporal, names, out / "temporal_nmse.png")
    T = next(iter(temporal.values())).shape[0]
    conv: dict[str, dict[str, Any]] = {}
    for v, curve in temporal.items():
        third = max(1, T // 3)
        conv[v] = {"first_third_nmse": {names[j]: float(curve[:third, j].mean()) for j in range(6)},
                   "steps_to_converge": {names[j]: convergence(curve[:, j]) for j in range(6)},
                   "final_nmse": {names[j]: float(curve[-1, j]) for j in range(6)}}
    with open(out / "temporal_nmse.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["step", "method"] + list(names))
        for v, curve in temporal.items():
            for k in range(T):
                w.writerow([k, v] + [f"{x:.4f}" for x in curve[k]])
    # ---------------------------------------------------------------- surprise set
    sur: dict[str, np.ndarray] = {}
    if len(sur_idx):
        for v in order:
            sur[v] = episode_nmse(models[v], store, sur_idx, seed=args.seed)
        smd = [f"Surprise set ({len(sur_idx)} episodes of {len(np.unique(store.arr['obj_index'][sur_idx]))} objects "
               "with inverted property links), nominal NMSE x 100", "",
               "| method | " + " | ".join(rows) + " |", "|---|" + "---|" * len(rows)]
        for v in order:
            smd.append(f"| {v} | " + " | ".join(fmt(sur[v][:, j].mean(), sur[v][:, j].std())
                                               for j in range(len(rows))) + " |")
        (out / "surprise.md").write_text("\n".join(smd) + "\n")
    # ---------------------------------------------------------------- logistic regression
    obj = store.arr["obj_index"][al_idx]
    labels = {"object (75)": obj, "shape (5)": obj // 15, "height (3)": (obj // 5) % 3, "texture (5)": obj % 5}
    lr: dict[str, dict[str, Any]] = {}
    for v in nominal_all:
        lm = models[v]
        fin = nominal_all[v]["feat"][:, -1]
        D = fin.shape[1]
        sets = {"all": fin}
        if lm.config.separate:
            sets.update({"y^V": fin[:, : D // 2], "y^T": fin[:, D // 2:]})
        lr[v] = {f"{sn} / {ln}": logreg_accuracy(x, lab, args.seed) for sn, x in sets.items()
                 for ln, lab in labels.items()}
    lmd = ["Logistic-regression accuracy on final-step latents (5-fold stratified CV, "
           f"{len(al_idx)} aligned episodes; None = a class has < 5 episodes)", "",
           "| method | features / labels | accuracy |", "|---|---|---|"]
    for v, d in lr.items():
        for k, a in d.items():
            lmd.append(f"| {v} | {k} | {'None' if a is None else f'{a:.3f}'} |")
    (out / "logreg.md").write_text("\n".join(lmd) + "\n")
    # ---------------------------------------------------------------- paired t-tests
    tt_rows = []
    others = [v for v in table_vars if v != "w-cm"]
    if "w-cm" in table_vars and others:
        for c, _, _ in CONDITIONS:
            for j, pn in enumerate(rows):
                ps, ts = [], []
                for v in others:
                    t, p = paired(per_ep[(c, "w-cm")][:, j], per_ep[(c, v)][:, j])
                    ts.append(t)
                    ps.append(p)
                for v, t, p, pa in zip(others, ts, ps, holm(ps)):
                    tt_rows.append({"condition": c, "property": pn, "comparison": f"w-cm vs {v}",
                                    "mean_diff": float((per_ep[(c, "w-cm")][:, j] - per_ep[(c, v)][:, j]).mean()),
                                    "t": t, "p": p, "p_holm": pa, "sig": stars(pa)})
        with open(out / "ttests.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(tt_rows[0]))
            w.writeheader()
            w.writerows(tt_rows)
        tmd = ["Paired t-tests on per-episode NMSE (w-cm minus other; negative = w-cm better), Holm-Bonferroni "
               "within each (condition, property) family", "",
               "| condition | property | comparison | mean diff | t | p (Holm) | |", "|---|---|---|---|---|---|---|"]
        for r in tt_rows:
            tmd.append(f"| {r['condition']} | {r['property']} | {r['comparison']} | {r['mean_diff']:.2f} | "
                       f"{r['t']:.2f} | {r['p_holm']:.3g} | {r['sig']} |")
        (out / "ttests.md").write_text("\n".join(tmd) + "\n")
    # ---------------------------------------------------------------- switch-on
    sw_md = []
    if "w-cm (early 10%)" in models and "w-cm" in models:
        a, b = per_ep[("nominal", "w-cm")], per_ep[("nominal", "w-cm (early 10%)")]
        pa = holm([paired(a[:, j], b[:, j])[1] for j in range(len(rows))])
        sw_md = ["Cross-modal switch-on: late (25 %, shipped w-cm) vs early (10 %), nominal NMSE x 100", "",
                 "| property | late 25 % | early 10 % | p (Holm) |", "|---|---|---|---|"]
        for j, pn in enumerate(rows):
            sw_md.append(f"| {pn} | {fmt(a[:, j].mean(), a[:, j].std())} | {fmt(b[:, j].mean(), b[:, j].std())} | "
                         f"{pa[j]:.3g} {stars(pa[j])} |")
        (out / "switch_on.md").write_text("\n".join(sw_md) + "\n")
    # ---------------------------------------------------------------- uncertainty calibration
    cmd = [f"Share of (test episode, step) where the truth lies within 1 / 2 published std (nominal; a calibrated "
           f"Gaussian gives 0.683 / 0.954); uncertainty mode of each model's alignment in brackets", "",
           "| method | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for v in order:
        c1, c2 = calib[v]["within_1std"], calib[v]["within_2std"]
        cmd.append(f"| {v} ({models[v].alignment.uncertainty}) | "
                   + " | ".join(f"{a:.2f} / {b:.2f}" for a, b in zip(c1, c2)) + " |")
    (out / "calibration.md").write_text("\n".join(cmd) + "\n")
    # ---------------------------------------------------------------- summary
    summary = {
        "test_episodes": int(len(test_idx)), "surprise_episodes": int(len(sur_idx)),
        "table1": {c: {v: {rows[j]: float(per_ep[(c, v)][:, j].mean()) for j in range(len(rows))}
                       for v in order} for c, _, _ in CONDITIONS},
        "w-cm_lowest_overall": wins, "convergence": conv, "logreg": lr,
        "final_abs_error_si": final_err, "final_abs_error_si_aligned": final_err_all, "std_coverage": calib,
        "surprise": {v: {rows[j]: float(sur[v][:, j].mean()) for j in range(len(rows))} for v in sur},
        "seconds": time.time() - t0,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    report = ["# CMLF evaluation", "", "## Table 1", "", *md, "", "![heatmap](table1_heatmap.png)", "",
              "## Temporal NMSE (nominal)", "", "![temporal](temporal_nmse.png)", "",
              "| method | property | mean NMSE first third | steps to converge (≤1.1× final) | final NMSE |",
              "|---|---|---|---|---|"]
    for v, d in conv.items():
        for pn in names:
            report.append(f"| {v} | {pn} | {d['first_third_nmse'][pn]:.2f} | {d['steps_to_converge'][pn]} | "
                          f"{d['final_nmse'][pn]:.2f} |")
    for fn in ("calibration.md", "surprise.md", "logreg.md", "ttests.md", "switch_on.md"):
        if (out / fn).exists():
            report += ["", f"## {fn[:-3]}", "", (out / fn).read_text()]
    (out / "report.md").write_text("\n".join(report) + "\n")
    print(f"[eval] wrote {out}/report.md in {time.time() - t0:.0f} s; w-cm lowest overall per column: {wins}",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
