"""Evaluate the published belief and its ablation rows on the three object sets.

    python -m cmlf_ros.training.evaluate_belief --data data/belief_eval --model models/cmlf_w-cm \
        --decorrelated-prior runs/w-cm-decor --out models/eval/belief

Sets (DESIGN.md section 8), all from seeds that training never saw: *aligned* (catalogue
objects), *surprise* (the six surprise objects) and *decorrelated* (object index >= 81:
catalogue look, independent physics). Per set, property and row: final-step NMSE x 100
(properties normalised by the catalogue ranges), NMSE over all steps, coverage of the truth
by 1 and 2 published std at the final step, steps where the std grew, and the share of
episodes within the physical tolerance at the end of LIFT and at the final step.
Writes ``belief_eval.json``, ``ablation.md`` and ``belief_over_time.png`` into ``--out``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from ..core.belief import belief_over_episode, prior_std_floor
from ..core.belief.acceptance import TOLERANCE, acceptance_failures
from ..core.belief.friction_bound import NO_BOUND
from ..core.belief.readout import PROPERTY_NAMES
from ..core.model import load_model
from ..core.phases import LIFT
from .dataset import DatasetError, EpisodeStore
from .evaluate import run_episodes

# row name -> (prior: the model's read-out "paper" or the refit "decor"; evidence read-out: the
# model's "mixed" one, the same without the friction bound of held grasps "unbounded", or the
# "aligned"-only one; fusion options, None = the CMLF read-out alone)
_RAW = {"gate": "off", "hold_prior": False, "monotone_std": False}
ROWS: dict[str, tuple[str, str, dict | None]] = {
    "paper read-out (KRR, aligned training)": ("paper", "mixed", None),
    "KRR refit with decorrelated objects": ("decor", "mixed", None),
    "+ superquadric and texture evidence": ("paper", "unbounded", {**_RAW, "measure": (0, 1, 2)}),
    "+ touch evidence, aligned training only": ("paper", "aligned", _RAW),
    "+ decorrelated training of the evidence": ("paper", "unbounded", _RAW),
    "+ accumulation, chi-square gate": ("paper", "unbounded", {"gate": "chi2", "monotone_std": False}),
    "+ accumulation, marginal-likelihood gate": ("paper", "unbounded", {"monotone_std": False}),
    "+ friction bound of grasps that held": ("paper", "mixed", {"monotone_std": False}),
    "+ std kept from growing on agreeing evidence": ("paper", "mixed", {}),
    "same, prior from the refit KRR": ("decor", "mixed", {}),
    "evidence alone (no CMLF prior)": ("paper", "mixed", {"use_prior": False}),
}
DEFAULT_ROW = "+ std kept from growing on agreeing evidence"


def object_sets(store: EpisodeStore) -> dict[str, np.ndarray]:
    oi, split = store.arr["obj_index"], store.arr["split"]
    return {"aligned": np.flatnonzero((oi < 75) & (split != 3)), "surprise": np.flatnonzero(split == 3),
            "decorrelated": np.flatnonzero(oi >= 81)}


def cmlf_readout(loaded, store: EpisodeStore, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, T, 6) mean and std of the model's KRR read-out (batched pass, nominal input)."""
    res = run_episodes(loaded.model, store, idx)
    N, T, _ = res["feat"].shape
    mean, std = np.zeros((N, T, 6)), np.zeros((N, T, 6))
    for n in range(N):
        for t in range(T):
            mean[n, t], std[n, t] = loaded.alignment.predict_properties(res["feat"][n, t].astype(np.float64),
                                                                        res["feat_var"][n, t].astype(np.float64), t)
    return mean, std


def metrics(mean: np.ndarray, std: np.ndarray, truth: np.ndarray, phase: np.ndarray,
            ranges: np.ndarray) -> dict[str, dict[str, float]]:
    """mean/std (N, T, 6) SI, truth (N, 6), phase (N, T) -> per property figures."""
    span = ranges[:, 1] - ranges[:, 0]
    err = mean - truth[:, None, :]
    nerr = err / span
    z = np.abs(err[:, -1]) / np.maximum(std[:, -1], 1e-12)
    grew = (std[:, 1:] > std[:, :-1] * (1 + 1e-9) + 1e-12).sum(axis=1)         # (N, 6)
    # end of LIFT: the last step before ROTATE begins (the last LIFT step if no ROTATE)
    end_lift = np.array([int(np.flatnonzero(p == LIFT).max()) if (p == LIFT).any() else p.size - 1 for p in phase])
    out: dict = {"accepted": float(np.mean([not acceptance_failures(mean[n, -1], std[n, -1], dict(
        zip(PROPERTY_NAMES, truth[n]))) for n in range(len(truth))]))}
    for j, name in enumerate(PROPERTY_NAMES):
        tol = TOLERANCE[name]
        e_lift = np.abs(err[np.arange(len(err)), end_lift, j])
        out[name] = {
            "nmse_final_x100": float(np.mean(nerr[:, -1, j] ** 2) * 100),
            "nmse_all_steps_x100": float(np.mean(nerr[:, :, j] ** 2) * 100),
            "within_1std": float(np.mean(z[:, j] <= 1.0)), "within_2std": float(np.mean(z[:, j] <= 2.0)),
            "std_growth_steps": int(grew[:, j].sum()), "episodes_with_std_growth": int((grew[:, j] > 0).sum()),
            "within_tolerance_end_of_lift": float(np.mean(e_lift <= tol)),
            "within_tolerance_final": float(np.mean(np.abs(err[:, -1, j]) <= tol)),
        }
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, help="evaluation dataset (unseen seeds)")
    p.add_argument("--model", required=True, help="model with alignment.npz (paper read-out) and belief.npz")
    p.add_argument("--decorrelated-prior", default="", help="the same model with its alignment refit on data "
                                                            "with decorrelated objects (default: --model)")
    p.add_argument("--aligned-evidence", default="", help="a model whose belief.npz was fitted on aligned "
                                                          "objects only (rows 'aligned training only')")
    p.add_argument("--out", required=True)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    t0 = time.time()
    try:
        store = EpisodeStore.open(a.data)
        for need in ("phase", "sq"):
            if need not in store.arr:
                raise DatasetError(f"dataset {a.data} has no {need}.npy; rebuild it with build_dataset")
    except DatasetError as e:
        print(f"evaluate_belief: error: {e}", file=sys.stderr)
        return 2
    paper = load_model(a.model)
    if paper.belief is None:
        print(f"evaluate_belief: error: {a.model} has no belief.npz (run training.fit_belief)", file=sys.stderr)
        return 2
    decor = load_model(a.decorrelated_prior) if a.decorrelated_prior else paper
    readouts = {"mixed": paper.belief, "unbounded": replace(paper.belief, friction_bound=NO_BOUND.copy()),
                "aligned": replace(load_model(a.aligned_evidence).belief, friction_bound=NO_BOUND.copy())
                if a.aligned_evidence else None}
    sets = object_sets(store)
    ranges = np.array(store.meta["properties"]["ranges"], float)
    results: dict = {"data": a.data, "model": a.model, "decorrelated_prior": a.decorrelated_prior or a.model,
                     "episodes": {k: int(len(v)) for k, v in sets.items()}, "rows": {}}
    curves: dict = {}
    from tqdm import tqdm
    for set_name, idx in sets.items():
        if not len(idx):
            continue
        priors = {"paper": cmlf_readout(paper, store, idx)}
        priors["decor"] = priors["paper"] if decor is paper else cmlf_readout(decor, store, idx)
        truth = store.arr["props"][idx]
        phase = store.arr["phase"][idx]
        for row, (src, ev_src, opts) in ROWS.items():
            if readouts[ev_src] is None:
                continue
            pm, ps = priors[src]
            if opts is None:
                mean, std = pm, ps
            else:
                mean, std = np.zeros_like(pm), np.zeros_like(ps)
                for n, i in enumerate(tqdm(idx, desc=f"{set_name}: {row[:24]}", file=sys.stderr, leave=False)):
                    e = store.episode(int(i))
                    steps = belief_over_episode(readouts[ev_src], e["vision"], e["tactile"], e["action"],
                                                store.arr["phase"][i], e["mask_v"], e["mask_t"], store.arr["sq"][i],
                                                pm[n], ps[n], prior_std_floor(paper.alignment if src == "paper"
                                                                              else decor.alignment),
                                                vis_ref=e["vis_ref"], **opts)
                    mean[n] = [s.mean for s in steps]
                    std[n] = [s.std for s in steps]
            results["rows"].setdefault(row, {})[set_name] = metrics(mean, std, truth, phase, ranges)
            span = ranges[:, 1] - ranges[:, 0]
            curves.setdefault(set_name, {})[row] = (((mean - truth[:, None]) / span) ** 2).mean(axis=0) * 100
    results["seconds"] = round(time.time() - t0, 1)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "belief_eval.json").write_text(json.dumps(results, indent=2) + "\n")
    (out / "ablation.md").write_text(ablation_markdown(results, " ".join(argv if argv is not None else sys.argv[1:])))
    plot_curves(curves, out / "belief_over_time.png")
    print(ablation_markdown(results, ""))
    print(f"evaluate_belief: {sum(results['episodes'].values())} episodes in {results['seconds']} s -> {out}",
          file=sys.stderr)
    return 0


def ablation_markdown(results: dict, command: str) -> str:
    lines = []
    if command:
        lines += ["# Published belief: ablation on the three object sets", "",
                  f"`python -m cmlf_ros.training.evaluate_belief {command}`", "",
                  f"Episodes: {results['episodes']}. Final-step NMSE x 100 per property "
                  "(shape / size / texture / stiffness / mass / friction), then the truth within 1 and 2 std "
                  "(share of final estimates, min-max over the five continuous properties), then the share of episodes "
                  "whose final estimate passes the acceptance rule (core/belief/acceptance.py).", ""]
    for set_name in results["episodes"]:
        lines += [f"## {set_name}", "",
                  "| row | shape | size | texture | stiffness | mass | friction | 1 std | 2 std | accepted |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for row, per in results["rows"].items():
            if set_name not in per:
                continue
            m = per[set_name]
            c1 = [m[n]["within_1std"] for n in PROPERTY_NAMES[1:]]   # shape: a class, its error is 0 or >= 1
            c2 = [m[n]["within_2std"] for n in PROPERTY_NAMES[1:]]
            cells = " | ".join(f"{m[n]['nmse_final_x100']:.3g}" for n in PROPERTY_NAMES)
            name = f"**{row}**" if row == DEFAULT_ROW else row
            lines.append(f"| {name} | {cells} | {min(c1):.2f}-{max(c1):.2f} | {min(c2):.2f}-{max(c2):.2f} | "
                         f"{m['accepted']:.2f} |")
        lines.append("")
    return "\n".join(lines) + "\n"


def plot_curves(curves: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(curves), figsize=(5 * len(curves), 3.6), sharey=True, squeeze=False)
    for ax, (set_name, rows) in zip(axes[0], curves.items()):
        for row, c in rows.items():
            if row in ("paper read-out (KRR, aligned training)", DEFAULT_ROW, "KRR refit with decorrelated objects"):
                ax.plot(c[:, 3:].mean(axis=1), label=f"{row}: stiffness/mass/friction")
        ax.set_title(set_name)
        ax.set_xlabel("filter step (3 Hz)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("NMSE x 100 (mean of the intrinsic properties)")
    axes[0][-1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
