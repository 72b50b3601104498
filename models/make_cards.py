#!/usr/bin/env python3
"""Write models/<model>/MODEL_CARD.md from the model's config.json, its training run
(runs/<name>/metrics.jsonl, result.json), the dataset meta and the evaluation summary.

    python models/make_cards.py --data data/cmlf_ds --eval models/eval --runs runs
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHIPPED = {"w-cm": "cmlf_w-cm", "wo-cm": "cmlf_wo-cm", "joint": "cmlf_joint"}
DEFAULT_NOTES = (
    "Trained on simulator data only; a short, time-boxed CPU training (see epochs above), one seed (the spread over three "
    "seeds of each variant is in models/eval/seeds/table1_seeds.md). In the aligned "
    "catalogue stiffness follows the shape class, and the models learned it that way (stiffness error tracks shape "
    "error step by step; the surprise set shows what happens when the links break). Shape, and with it stiffness, "
    "gets worse once the gripper occludes the object. The calibrated std is per step, the same for every episode; "
    "how often the truth lies within 1 / 2 std on the test split is in models/eval/calibration.md.")
UNITS = {"shape": "class", "size": "m", "visual_texture": "1", "stiffness": "Pa", "mass": "kg", "friction": "1"}


def card(variant: str, mdir: Path, run: Path, data_meta: dict, ev: dict, eval_dir: Path, notes: str) -> str:
    cfg = json.loads((mdir / "config.json").read_text())
    meta = cfg.get("meta", {})
    a = meta.get("args", {})
    hist = [json.loads(l) for l in (run / "metrics.jsonl").read_text().splitlines()] if (run / "metrics.jsonl").exists() else []
    res = json.loads((run / "result.json").read_text()) if (run / "result.json").exists() else {}
    import torch
    sd = torch.load(mdir / "weights.pt", weights_only=True)
    n_params = sum(v.numel() for k, v in sd.items() if not k.startswith(("vis_", "tac_", "cm_gate")))
    sizes = {f.name: f.stat().st_size for f in sorted(mdir.iterdir()) if f.is_file()}
    b = data_meta.get("build", {})
    cmd_args = " ".join(f"--{k.replace('_', '-')} {v}" for k, v in a.items()
                        if k not in ("no_progress", "resume") and v not in ("", 0, 0.0, False) and not isinstance(v, bool))
    lines = [f"# Model card: {cfg['model_id']} ({variant})", "",
             f"Cross-Modal Latent Filter, variant `{variant}`, preset `{cfg['model']['preset']}` "
             f"({n_params / 1e3:.0f} k parameters), n_z = {cfg['model']['n_z']}, n_y = {cfg['model']['n_y']}. "
             "See docs/model.md for the architecture and the online API.", "",
             "## Files", "", "| file | bytes |", "|---|---|", *[f"| {k} | {v} |" for k, v in sizes.items()], "",
             "`weights.pt`: state_dict (`torch.load(weights_only=True)`); `config.json`: model config, input shapes, "
             "per-channel min/max normalisation of the training split, property names/units/ranges; "
             "`alignment.npz`: RBF kernel-ridge arrays (`np.load(allow_pickle=False)`).", "",
             "## Data", "",
             f"Simulator episodes (cmlf_ros.sim, source sha1 `{b.get('sim_sha1', '?')[:12]}`), pre-processed by "
             "cmlf_ros.core.episode_features (the front end's core functions), built with", "",
             "```", "python -m cmlf_ros.training.build_dataset --out data/cmlf_ds --configs-per-object "
             f"{b.get('args', {}).get('configs_per_object')} --reps {b.get('args', {}).get('reps')} --surprise-configs "
             f"{b.get('args', {}).get('surprise_configs')} --workers {b.get('args', {}).get('workers')}", "```", "",
             f"{data_meta.get('num_episodes')} episodes of 99 steps (3 Hz, 33 s): splits {data_meta.get('split_counts')} "
             f"(split by trial = object x configuration; 75 aligned objects x 6 of the 16 configurations, 1 repetition; "
             f"surprise = 6 objects x 4 configurations). Build time {b.get('seconds')} s with 2 workers on the shared "
             f"2-core machine; visual observations valid {b.get('visual_valid_frac', 0):.3f}, superquadric shape "
             f"class accuracy {b.get('shape_class_accuracy', 0):.2f}.", "",
             "## Training", "", "```", "bash models/train_all.sh   # runs all variants in parallel; this model's line:",
             f"python -m cmlf_ros.training.trainer {cmd_args}", "```", "",
             f"Epochs completed: {meta.get('epochs')} (of {a.get('epochs')} planned; time box {a.get('max_minutes')} min). "
             f"Measured training time: {meta.get('train_seconds')} s "
             f"({meta.get('train_seconds', 0) / 60:.1f} min) with 1 thread, while the other runs of models/train_all.sh "
             f"ran in parallel on the 2 shared cores; "
             + (f"mean {sum(h['seconds'] for h in hist) / len(hist):.0f} s/epoch over {len(hist)} epochs of "
                f"{meta.get('train_episodes')} training episodes." if hist else ""), "",
             ]
    if hist:
        lines += ["| epoch | s | loss | recon_v | recon_t | kl_z | kl_y | beta | cm gate | val loss |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for h in hist:
            lines.append(f"| {h['epoch']} | {h['seconds']:.0f} | {h['loss']:.1f} | {h['recon_v']:.1f} | "
                         f"{h['recon_t']:.1f} | {h['kl_z']:.2f} | {h['kl_y']:.2f} | {h['beta']:.2f} | "
                         f"{h['cm_gate']:.0f} | {h.get('val', {}).get('loss', float('nan')):.1f} |")
        lines.append("")
    lines += ["## Property alignment", "", meta.get("alignment", "(not recorded)") + ".", ""]
    if meta.get("alignment_refit"):
        lines += [f"Alignment written by `{meta['alignment_refit']}` (the same `training.alignment_fit` code the "
                  "trainer's `--export` runs).", ""]
    ch = meta.get("alignment_choice", {})
    if ch.get("uncertainty") == "calibrated":
        lines += ["The published std per property is the alignment's held-out RMS error at that step index "
                  "(validation split), not the unscented transform: this model's latent variances are much wider "
                  "than the spread of latent means the regressor was fit on, so the UT returned the training mean "
                  "with ~0 std (held-out Gaussian NLL per property and step: "
                  + ", ".join(f"{k} {v:.2f}" for k, v in meta.get("alignment_uncertainty_nll", {}).items()) + ").", ""]
    if ev:
        t1 = ev["table1"]
        conds = list(t1)
        props = list(next(iter(t1.values()))[variant])
        lines += ["## Evaluation (test split, " + f"{ev['test_episodes']} episodes)", "",
                  "NMSE x 100 of [0,1]-normalised properties, averaged over test episodes and all 99 steps "
                  f"(full tables, t-tests, curves: `models/eval/report.md`).", "",
                  "| property | " + " | ".join(conds) + " |", "|---|" + "---|" * len(conds)]
        for p in props:
            lines.append(f"| {p} | " + " | ".join(f"{t1[c][variant][p]:.2f}" for c in conds) + " |")
        lines.append("")
        if variant in ev.get("surprise", {}):
            s = ev["surprise"][variant]
            lines += [f"Surprise set ({ev['surprise_episodes']} episodes), nominal: " +
                      ", ".join(f"{k} {v:.2f}" for k, v in s.items()), ""]
        fe = ev.get("final_abs_error_si", {}).get(variant)
        fa = ev.get("final_abs_error_si_aligned", {}).get(variant, {})
        if fe:
            n_all = next(iter(fa.values()), {}).get("n", "?")
            lines += ["### Tolerance of the final estimate (step 98, absolute error in SI units)", "",
                      f"| property | unit | test median | test p95 | test max | max over all {n_all} aligned "
                      "episodes |", "|---|---|---|---|---|---|"]
            for p, d in fe.items():
                tol = fa.get(p, {}).get("max", float("nan"))
                lines.append(f"| {p} | {UNITS.get(p, '')} | {d['p50']:.4g} | {d['p95']:.4g} | {d['max']:.4g} "
                             f"| {tol:.4g} |")
            lines += ["", "These are the paper read-out's errors. The published belief (next section) is "
                      "accepted with fixed physical tolerances instead (core/belief/acceptance.py), checked "
                      "on every bundled bag by the end-to-end test.", ""]
    lines += belief_section(mdir)
    lines += ["## Limitations", "", notes, ""]
    return "\n".join(lines)


def belief_section(mdir: Path) -> list[str]:
    """The published belief's read-out (belief.json of fit_belief) and its ablation table."""
    bj = mdir / "belief.json"
    if not bj.exists():
        return ["## Published belief", "", "No `belief.npz`: filter_node publishes the paper read-out.", ""]
    b = json.loads(bj.read_text())
    data = " + ".join(b["data"]) if isinstance(b["data"], list) else b["data"]
    out = ["## Published belief", "",
           f"`belief.npz`: the evidence read-out of docs/belief.md, fitted on {b['episodes']} episodes "
           f"({b['decorrelated_episodes']} of decorrelated objects) of `{data}` in {b['seconds']} s:", "",
           f"```\n{b['command']}\n```", "",
           "Cross-validated RMS error per step (stiffness in log Pa): " +
           ", ".join(f"{k} {v:.3g}" for k, v in b["cv_rms_target_space"].items()) + ".", ""]
    ab = REPO / "models" / "eval" / "belief" / "ablation.md"
    if ab.exists():
        out += ["Ablation on unseen seeds (`models/eval/belief/ablation.md`, the default row in bold):", "",
                *[("#" + ln if ln.startswith("## ") else ln) for ln in ab.read_text().splitlines()
                  if not ln.startswith("# ")], ""]
    return out


def replace_section(text: str, heading: str, new: list[str]) -> str:
    """`text` with the section that starts at `heading` (up to the next '## ' heading) replaced
    by the lines `new`; appended when the section is missing."""
    lines = text.splitlines()
    if heading not in lines:
        return "\n".join(lines + [""] + new) + "\n"
    i = lines.index(heading)
    # older cards carry the ablation's set names as '## ' headings inside the section
    inner = {"## aligned", "## surprise", "## decorrelated"}
    j = next((k for k in range(i + 1, len(lines)) if lines[k].startswith("## ") and lines[k] not in inner),
             len(lines))
    return "\n".join(lines[:i] + new + lines[j:]) + "\n"


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--data", default=str(REPO / "data" / "cmlf_ds"))
    p.add_argument("--eval", default=str(REPO / "models" / "eval"))
    p.add_argument("--runs", default=str(REPO / "runs"))
    p.add_argument("--notes", default="")
    p.add_argument("--belief-only", action="store_true",
                   help="rewrite only the cards' 'Published belief' section (after fit_belief / evaluate_belief; "
                        "needs no dataset or training runs)")
    a = p.parse_args()
    if a.belief_only:
        for name in SHIPPED.values():
            f = REPO / "models" / name / "MODEL_CARD.md"
            if f.exists():
                f.write_text(replace_section(f.read_text(), "## Published belief", belief_section(f.parent)))
                print(f"wrote {f} (belief section)")
        return 0
    data_meta = json.loads((Path(a.data) / "meta.json").read_text())
    data_meta.pop("trials", None)
    ev_f = Path(a.eval) / "summary.json"
    ev = json.loads(ev_f.read_text()) if ev_f.exists() else {}
    for v, name in SHIPPED.items():
        mdir = REPO / "models" / name
        if not (mdir / "config.json").exists():
            print(f"skip {name}: not trained")
            continue
        notes = a.notes or DEFAULT_NOTES
        (mdir / "MODEL_CARD.md").write_text(card(v, mdir, Path(a.runs) / v, data_meta, ev, Path(a.eval), notes))
        print(f"wrote {mdir / 'MODEL_CARD.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
