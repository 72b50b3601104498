"""The paper-faithful Table 1 over several training seeds per variant, with paired tests.

    python -m cmlf_ros.training.evaluate_seeds --data data/cmlf_ds --out models/eval/seeds \
        --models models/cmlf_w-cm runs/seeds/w-cm-s1/model ... [--early-models runs/seeds/w-cm-early-s0/model ...]

Each model is grouped by its variant (``config.json``) and labelled by its training seed.
Per model, condition (nominal, noise, corruption as in :mod:`.evaluate`) and test episode:
NMSE x 100 over all steps. Reported:

* ``table1_seeds.md``: per property and condition, the mean over seeds of each seed's test
  mean, +- the spread (std) between seeds;
* ``paired_tests.md``: for each pair of variants, condition and property, a paired t-test over
  test episodes on the per-episode NMSE averaged over seeds (Holm-Bonferroni within each
  (condition, property) family), and in how many seed pairs (same seed index) the first
  variant is lower;
* ``findings.md``: the paper's four findings, each with its numbers and a verdict;
* ``table1_seeds.png``: the overall NMSE per variant and condition, seeds as dots;
* ``seeds_summary.json``: every number above.

Per-model results are cached in ``OUT/per_model/`` (keyed by the weights file), so adding
seeds later evaluates only the new models.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from ..core.model import load_model
from .dataset import EpisodeStore
from .eval_stats import fmt, holm, paired, stars
from .evaluate import CONDITIONS, episode_nmse

ORDER = ("w-cm", "wo-cm", "joint", "baseline")
EARLY = "w-cm (early 10%)"
PAIRS = (("w-cm", "wo-cm"), ("wo-cm", "joint"), ("w-cm", "joint"), ("w-cm", "baseline"))


def model_results(d: str, store: EpisodeStore, test_idx: np.ndarray, sur_idx: np.ndarray, conds, seed: int,
                  cache_dir: Path) -> dict[str, np.ndarray]:
    """condition (and "surprise") -> (N, 7) per-episode NMSE of model `d`, cached in `cache_dir`
    as .npz keyed by the weights file's size and mtime, the episodes and the perturbation seed,
    so that adding seeds re-evaluates only the new models."""
    w = Path(d) / "weights.pt"
    st = w.stat()
    key = f"{w.resolve()}|{st.st_size}|{st.st_mtime_ns}|{store.root}|{seed}|{len(test_idx)}|{len(sur_idx)}"
    f = cache_dir / (hashlib.sha1(key.encode()).hexdigest()[:16] + ".npz")
    want = [c for c, _, _ in conds] + (["surprise"] if len(sur_idx) else [])
    if f.exists():
        with np.load(f, allow_pickle=False) as z:
            if all(c in z for c in want):
                return {c: z[c] for c in want}
    lm = load_model(d)
    res = {c: episode_nmse(lm, store, test_idx, kind, level, seed) for c, kind, level in conds}
    if len(sur_idx):
        res["surprise"] = episode_nmse(lm, store, sur_idx, "none", 0.0, seed)
    cache_dir.mkdir(parents=True, exist_ok=True)
    np.savez(f, **res)
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--models", nargs="+", required=True, help="model directories, several seeds per variant")
    p.add_argument("--early-models", nargs="*", default=[], help="w-cm models with early (10 %%) switch-on")
    p.add_argument("--out", required=True)
    p.add_argument("--seed", type=int, default=0, help="seed of the test-time perturbations")
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    t0 = time.time()
    store = EpisodeStore.open(a.data)
    names = list(store.meta["properties"]["names"]) + ["overall"]
    test_idx, sur_idx = store.indices("test"), store.indices("surprise")
    groups: dict[str, dict[int, str]] = {}
    for d, label in [(d, None) for d in a.models] + [(d, EARLY) for d in a.early_models]:
        cfg = json.loads((Path(d) / "config.json").read_text())
        seed = int(cfg["meta"]["args"]["seed"])
        groups.setdefault(label or cfg["model"]["variant"], {})[seed] = d
    from tqdm import tqdm
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    per: dict[str, dict[str, dict[int, np.ndarray]]] = {}     # variant -> condition -> seed -> (N, 7)
    jobs = [(v, s, d) for v, ss in groups.items() for s, d in sorted(ss.items())]
    for v, s, d in tqdm(jobs, desc="models", file=sys.stderr):
        conds = CONDITIONS if v != EARLY else CONDITIONS[:1]
        for cname, arr in model_results(d, store, test_idx, sur_idx, conds, a.seed, out / "per_model").items():
            per.setdefault(v, {}).setdefault(cname, {})[s] = arr
    variants = [v for v in ORDER if v in per]
    summary = {"test_episodes": int(len(test_idx)), "surprise_episodes": int(len(sur_idx)),
               "seeds": {v: sorted(per[v]["nominal"]) for v in per}, "models": {v: groups[v] for v in groups},
               "table": {}, "tests": [], "findings": {}}
    # ------------------------------------------------------------ Table 1 over seeds
    md = [f"NMSE x 100 on {len(test_idx)} test episodes: mean over training seeds of each seed's test mean "
          "± its spread (std) between seeds; seeds per variant in brackets; lowest mean per column in bold", "",
          "| property | method | " + " | ".join(c for c, _, _ in CONDITIONS) + " |",
          "|---|---|" + "---|" * len(CONDITIONS)]
    for j, pn in enumerate(names):
        cell = {(v, c): np.array([x[:, j].mean() for x in per[v][c].values()]) for v in variants
                for c, _, _ in CONDITIONS}
        best = {c: min(cell[(v, c)].mean() for v in variants) for c, _, _ in CONDITIONS}
        for v in variants:
            row = []
            for c, _, _ in CONDITIONS:
                m = cell[(v, c)]
                s = fmt(m.mean(), m.std())
                row.append(f"**{s}**" if m.mean() == best[c] else s)
                summary["table"].setdefault(c, {}).setdefault(v, {})[pn] = {"mean": float(m.mean()),
                                                                            "seed_std": float(m.std()),
                                                                            "per_seed": m.tolist()}
            md.append(f"| {pn} | {v} ({len(per[v]['nominal'])}) | " + " | ".join(row) + " |")
    (out / "table1_seeds.md").write_text("\n".join(md) + "\n")
    plot_overall(summary["table"], variants, out / "table1_seeds.png")
    # ------------------------------------------------------------ paired tests
    tests = []
    for c in [c for c, _, _ in CONDITIONS] + (["surprise"] if len(sur_idx) else []):
        for j, pn in enumerate(names):
            fam = []
            for x, y in PAIRS:
                if x not in per or y not in per:
                    continue
                ax = np.mean([m[:, j] for m in per[x][c].values()], axis=0)
                ay = np.mean([m[:, j] for m in per[y][c].values()], axis=0)
                t, pv = paired(ax, ay)
                common = sorted(set(per[x][c]) & set(per[y][c]))
                wins = sum(per[x][c][s][:, j].mean() < per[y][c][s][:, j].mean() for s in common)
                fam.append({"condition": c, "property": pn, "comparison": f"{x} vs {y}",
                            "mean_diff": float((ax - ay).mean()), "t": t, "p": pv,
                            "seed_wins": f"{wins}/{len(common)}"})
            for r, pa in zip(fam, holm([r["p"] for r in fam])):
                r["p_holm"], r["sig"] = pa, stars(pa)
            tests += fam
    summary["tests"] = tests
    tmd = ["Paired t-tests over test episodes on the NMSE averaged over seeds (first minus second; negative = "
           "first better), Holm-Bonferroni within each (condition, property) family; seed wins = seed pairs "
           "(same training seed) in which the first variant has the lower test mean", "",
           "| condition | property | comparison | mean diff | t | p (Holm) | | seed wins |",
           "|---|---|---|---|---|---|---|---|"]
    tmd += [f"| {r['condition']} | {r['property']} | {r['comparison']} | {r['mean_diff']:.2f} | {r['t']:.2f} | "
            f"{r['p_holm']:.3g} | {r['sig']} | {r['seed_wins']} |" for r in tests]
    (out / "paired_tests.md").write_text("\n".join(tmd) + "\n")
    findings = paper_findings(per, names, tests)
    summary["findings"] = findings
    (out / "findings.md").write_text(findings_markdown(findings))
    summary["seconds"] = round(time.time() - t0, 1)
    (out / "seeds_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print((out / "findings.md").read_text())
    print(f"evaluate_seeds: {len(jobs)} models in {summary['seconds']} s -> {out}", file=sys.stderr)
    return 0


def _overall(per, v: str, c: str) -> np.ndarray:
    """(N,) per-episode overall NMSE averaged over seeds."""
    return np.mean([m[:, -1] for m in per[v][c].values()], axis=0)


def _test(tests, c: str, comparison: str) -> dict:
    return next(r for r in tests if r["condition"] == c and r["property"] == "overall"
                and r["comparison"] == comparison)


def paper_findings(per, names, tests) -> dict:
    """The four findings of the paper, each a dict with its numbers and a verdict string."""
    f: dict = {}
    if all(v in per for v in ("w-cm", "wo-cm", "joint")):
        m = {v: float(_overall(per, v, "nominal").mean()) for v in ("w-cm", "wo-cm", "joint")}
        t1, t2 = _test(tests, "nominal", "w-cm vs wo-cm"), _test(tests, "nominal", "wo-cm vs joint")
        order = m["w-cm"] < m["wo-cm"] < m["joint"]
        sig = t1["p_holm"] < 0.05 and t2["p_holm"] < 0.05
        f["i_order"] = {"overall_nominal": m, "w-cm vs wo-cm": t1, "wo-cm vs joint": t2,
                        "verdict": "reproduces" if order and sig else
                        "order holds, not all steps significant" if order else "does not reproduce"}
    rob = {}
    for v in [v for v in ORDER if v in per]:
        nom = _overall(per, v, "nominal")
        rob[v] = {c: float((_overall(per, v, c) - nom).mean()) for c, _, _ in CONDITIONS[1:]}
    if "w-cm" in rob:
        ps, diff = {}, {}
        for c, _, _ in CONDITIONS[1:]:
            dw = _overall(per, "w-cm", c) - _overall(per, "w-cm", "nominal")
            for v in rob:
                if v != "w-cm":
                    dv = _overall(per, v, c) - _overall(per, v, "nominal")
                    ps[f"{c}: w-cm vs {v}"] = paired(dw, dv)[1]
                    diff[f"{c}: w-cm vs {v}"] = float((dw - dv).mean())
        adj = dict(zip(ps, holm(list(ps.values()))))
        better = [k for k in adj if adj[k] < 0.05 and diff[k] < 0]
        worse = [k for k in adj if adj[k] < 0.05 and diff[k] > 0]
        f["ii_robustness"] = {"increase_over_nominal": rob, "p_holm": adj, "w-cm minus other": diff,
                              "w-cm degrades less": better, "w-cm degrades more": worse,
                              "verdict": "reproduces" if len(better) == len(adj) else
                              "partly: w-cm never degrades significantly more" if not worse else
                              "partly: w-cm degrades significantly more in " + "; ".join(worse)}
    if "surprise" in per.get("w-cm", {}):
        hurt = {v: {"test": float(_overall(per, v, "nominal").mean()),
                    "surprise": float(_overall(per, v, "surprise").mean())}
                for v in per if v != EARLY and "surprise" in per[v]}
        ratio = {v: h["surprise"] / max(h["test"], 1e-12) for v, h in hurt.items()}
        vs = _test(tests, "surprise", "w-cm vs wo-cm") if "wo-cm" in hurt else None
        worse = vs is not None and vs["mean_diff"] > 0 and vs["p_holm"] < 0.05
        f["iii_surprise"] = {"overall": hurt, "ratio_surprise_to_test": ratio, "w-cm vs wo-cm": vs,
                             "verdict": "reproduces: w-cm is worse than wo-cm on the surprise set" if worse else
                             "w-cm degrades most, not significantly more than wo-cm"
                             if max(ratio, key=ratio.get) == "w-cm" else
                             "does not reproduce: the surprise set hurts every variant, w-cm not more than wo-cm"}
    if EARLY in per and "w-cm" in per:
        # the same training seeds on both sides
        common = sorted(set(per["w-cm"]["nominal"]) & set(per[EARLY]["nominal"]))
        late = np.mean([per["w-cm"]["nominal"][s][:, -1] for s in common], axis=0)
        early = np.mean([per[EARLY]["nominal"][s][:, -1] for s in common], axis=0)
        t, pv = paired(late, early)
        wins = sum(per["w-cm"]["nominal"][s][:, -1].mean() < per[EARLY]["nominal"][s][:, -1].mean() for s in common)
        f["iv_switch_on"] = {"late": float(late.mean()), "early": float(early.mean()), "t": t, "p": pv,
                             "seed_wins_late": f"{wins}/{len(common)}",
                             "verdict": "reproduces" if late.mean() < early.mean() and pv < 0.05 else
                             "late lower, not significant" if late.mean() < early.mean() else "does not reproduce"}
    return f


def plot_overall(table: dict, variants: list[str], path: Path) -> None:
    """Bars: overall NMSE per variant and condition (mean over seeds); dots: the seeds."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    conds = [c for c, _, _ in CONDITIONS]
    fig, ax = plt.subplots(figsize=(9, 3.8))
    w = 0.8 / len(variants)
    for i, v in enumerate(variants):
        x = np.arange(len(conds)) + (i - (len(variants) - 1) / 2) * w
        cells = [table[c][v]["overall"] for c in conds]
        ax.bar(x, [c["mean"] for c in cells], w, label=f"{v} ({len(cells[0]['per_seed'])} seeds)", alpha=0.8)
        for xi, c in zip(x, cells):
            ax.plot([xi] * len(c["per_seed"]), c["per_seed"], "k.", ms=4)
    ax.set_xticks(range(len(conds)), conds)
    ax.set_ylabel("overall NMSE x 100 (test split)")
    ax.set_title("Table 1 over training seeds: bars = mean over seeds, dots = seeds")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def findings_markdown(f: dict) -> str:
    lines = ["# The paper's findings over training seeds", ""]
    if "i_order" in f:
        d = f["i_order"]
        m = d["overall_nominal"]
        lines += [f"**(i) w-CM < wo-CM < Joint: {d['verdict']}.** Overall nominal NMSE x 100: "
                  f"w-cm {m['w-cm']:.2f}, wo-cm {m['wo-cm']:.2f}, joint {m['joint']:.2f}; "
                  f"w-cm vs wo-cm p = {d['w-cm vs wo-cm']['p_holm']:.3g} "
                  f"(seed wins {d['w-cm vs wo-cm']['seed_wins']}), wo-cm vs joint p = "
                  f"{d['wo-cm vs joint']['p_holm']:.3g} (seed wins {d['wo-cm vs joint']['seed_wins']}).", ""]
    if "ii_robustness" in f:
        d = f["ii_robustness"]
        inc = "; ".join(f"{v}: " + ", ".join(f"{c} +{x:.2f}" for c, x in r.items())
                        for v, r in d["increase_over_nominal"].items())
        lines += [f"**(ii) robustness to noise and corruption: {d['verdict']}.** Increase of the overall NMSE over "
                  f"nominal: {inc}. Paired tests of w-cm's increase against each other variant's (Holm): "
                  + ", ".join(f"{k} {d['w-cm minus other'][k]:+.2f} (p = {p:.3g})" for k, p in d["p_holm"].items())
                  + ".", ""]
    if "iii_surprise" in f:
        d = f["iii_surprise"]
        vs = d["w-cm vs wo-cm"]
        lines += [f"**(iii) the surprise set hurts w-CM: {d['verdict']}.** Overall NMSE test -> surprise: "
                  + ", ".join(f"{v} {h['test']:.2f} -> {h['surprise']:.2f} (x{d['ratio_surprise_to_test'][v]:.1f})"
                              for v, h in d["overall"].items())
                  + (f"; on the surprise set w-cm minus wo-cm {vs['mean_diff']:+.2f}, p = {vs['p_holm']:.3g} "
                     f"(seed wins of w-cm {vs['seed_wins']})" if vs else "") + ".", ""]
    if "iv_switch_on" in f:
        d = f["iv_switch_on"]
        lines += [f"**(iv) late cross-modal switch-on beats early: {d['verdict']}.** Over the seeds trained both ways "
                  f"({d['seed_wins_late'].split('/')[1]}), overall nominal NMSE late (25 %) "
                  f"{d['late']:.2f}, early (10 %) {d['early']:.2f}; paired t = {d['t']:.2f}, p = {d['p']:.3g}; late "
                  f"lower in {d['seed_wins_late']} seeds.", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
