"""The published belief on rigs it was not fitted to: uncalibrated, and calibrated with N episodes.

    python -m cmlf_ros.training.evaluate_rigs --rigs data/rig_eval --model models/cmlf_w-cm \\
        --nominal data/belief_eval --kinds data/rig_kind_gain data/rig_kind_offset ... --out models/eval/rigs

``--rigs`` is a dataset built with ``--rig random --episodes-per-rig K`` (unseen objects, unseen
rig seeds). Per rig, its first ``--pool`` episodes are the calibration pool and the others the
test episodes; a calibration with N = 1, 3, 5, 10, 20 labelled episodes of the pool
(``core/belief/rig_calibration.py``, what ``calibrate`` fits) is scored on that rig's test
episodes. ``--nominal`` gives the reference on the nominal rig (all three object sets), and
each ``--kinds`` dataset (``--rig random:KIND``) the uncalibrated figures for one kind of shift.
Figures: final-step NMSE x 100 (catalogue ranges), the truth within 1 and 2 std, published
means outside the physical range, and the ``rig_consistency`` alarm rate where an error exceeds
its tolerance and where none does. Writes ``rig_eval.json`` and ``rig_calibration_curve.png``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..core.belief import belief_over_episode, prior_std_floor
from ..core.belief.acceptance import TOLERANCE
from ..core.belief.bounds import PHYSICAL_RANGES
from ..core.belief.readout import PROPERTY_NAMES
from ..tools.calibrate import fit_from_rows, to_target_space
from .dataset import EpisodeStore
from .evaluate_belief import cmlf_readout, metrics, object_sets

CALIBRATION_N = (1, 3, 5, 10, 20)


def episode_beliefs(loaded, readout, store: EpisodeStore, idx: np.ndarray, prior=None) -> dict:
    """Per episode of `idx`: the belief (N, T, 6) mean / std, the final rig verdict, and the final
    evidence row (for calibration). `prior` the CMLF read-out (mean, std) if already computed."""
    pm, ps = prior if prior is not None else cmlf_readout(loaded, store, idx)
    floor = prior_std_floor(loaded.alignment)
    mean, std = np.zeros_like(pm), np.zeros_like(ps)
    alarm, ev = np.zeros(len(idx), bool), []
    for n, i in enumerate(idx):
        e = store.episode(int(i))
        steps = belief_over_episode(readout, e["vision"], e["tactile"], e["action"], store.arr["phase"][i],
                                    e["mask_v"], e["mask_t"], store.arr["sq"][i], pm[n], ps[n], floor,
                                    vis_ref=e["vis_ref"])
        mean[n], std[n] = [s.mean for s in steps], [s.std for s in steps]
        alarm[n] = not steps[-1].rig.consistent
        ev.append(steps[-1].evidence_row)
    return {"mean": mean, "std": std, "alarm": alarm, "evidence": np.array(ev), "prior": (pm, ps)}


def scores(res: dict, truth: np.ndarray, phase: np.ndarray, ranges: np.ndarray) -> dict:
    """metrics() plus the physical-range check and the alarm rates of the rig check."""
    out = metrics(res["mean"], res["std"], truth, phase, ranges)
    phys = np.array(PHYSICAL_RANGES)
    fin = res["mean"][:, -1]
    out["outside_physical_range"] = int(((fin < phys[:, 0]) | (fin > phys[:, 1]) | ~np.isfinite(fin)).sum())
    bad = np.zeros(len(truth), bool)
    for j, name in enumerate(PROPERTY_NAMES):
        bad |= np.abs(fin[:, j] - truth[:, j]) > TOLERANCE[name]
    out["episodes"] = int(len(truth))
    out["episodes_beyond_tolerance"] = int(bad.sum())
    out["alarm_where_beyond_tolerance"] = float(res["alarm"][bad].mean()) if bad.any() else None
    out["alarm_where_within_tolerance"] = float(res["alarm"][~bad].mean()) if (~bad).any() else None
    out["alarm_rate"] = float(res["alarm"].mean())
    return out


def _rows(readout, res: dict, truth: np.ndarray, sel: np.ndarray) -> list:
    rows = []
    for n in sel:
        z, s, _ = readout.predict(res["evidence"][n])
        zt, st = to_target_space(z, s)
        tt, _ = to_target_space(truth[n], np.zeros(6))
        rows.append((zt, st, tt, res["evidence"][n]))
    return rows


def _subset(res: dict, idx: np.ndarray) -> dict:
    """The episodes `idx` of :func:`episode_beliefs`' result (its per-episode arrays)."""
    return {k: v[idx] for k, v in res.items() if k != "prior"}


def evaluate(loaded, rigs: str, pool: int, nominal: str | None, kinds: list[str]) -> dict:
    from tqdm import tqdm
    store = EpisodeStore.open(rigs)
    ranges = np.array(store.meta["properties"]["ranges"], float)
    seeds = np.array([t["rig_seed"] for t in store.meta["trials"]])
    idx_all = np.arange(len(seeds))
    base = replace(loaded.belief, calibration=None)
    res = episode_beliefs(loaded, base, store, idx_all)
    truth, phase = store.arr["props"], store.arr["phase"]
    rig_ids = sorted(set(seeds.tolist()))
    test = np.concatenate([np.flatnonzero(seeds == r)[pool:] for r in rig_ids])
    out: dict = {"rigs": rig_ids, "episodes": int(len(seeds)), "test_episodes": int(len(test)),
                 "uncalibrated_all": scores({**res}, truth, phase, ranges),
                 "uncalibrated_test": scores(_subset(res, test), truth[test], phase[test], ranges),
                 "uncalibrated_by_set": {}, "calibrated": {}}
    # the read-out was fitted on the catalogue's objects (other configurations, other rigs), and
    # its std is that of an object it never saw (readout_fit: folds by object): the sets say which
    sets = object_sets(store)
    sets["unseen"] = np.union1d(sets["surprise"], sets["decorrelated"])
    for set_name, idx in sets.items():
        if len(idx):
            out["uncalibrated_by_set"][set_name] = scores(_subset(res, idx), truth[idx], phase[idx], ranges)
    for N in tqdm(CALIBRATION_N, desc="calibration N", file=sys.stderr):
        if N > pool:
            continue
        mean, std, alarm = [], [], []
        for r in rig_ids:
            mine = np.flatnonzero(seeds == r)
            cal = fit_from_rows(_rows(base, res, truth, mine[:N]), base.rig_shrinkage, base.size_std_fraction)
            ro = replace(base, calibration=cal)
            t_idx = mine[pool:]
            pm, ps = res["prior"]
            got = episode_beliefs(loaded, ro, store, t_idx, (pm[t_idx], ps[t_idx]))
            mean.append(got["mean"])
            std.append(got["std"])
            alarm.append(got["alarm"])
        got = {"mean": np.concatenate(mean), "std": np.concatenate(std), "alarm": np.concatenate(alarm)}
        order = np.concatenate([np.flatnonzero(seeds == r)[pool:] for r in rig_ids])
        out["calibrated"][str(N)] = scores(got, truth[order], phase[order], ranges)
    if nominal:
        ns = EpisodeStore.open(nominal)
        out["nominal"] = {}
        for set_name, idx in object_sets(ns).items():
            r = episode_beliefs(loaded, base, ns, idx)
            out["nominal"][set_name] = scores(r, ns.arr["props"][idx], ns.arr["phase"][idx], ranges)
    out["kinds"] = {}
    for path in kinds:
        ks = EpisodeStore.open(path)
        kind = ks.meta["trials"][0]["rig"].partition(":")[2] or path
        idx = np.arange(len(ks.meta["trials"]))
        r = episode_beliefs(loaded, base, ks, idx)
        out["kinds"][kind] = scores(r, ks.arr["props"], ks.arr["phase"], ranges)
    return out


def table(out: dict) -> str:
    head = ("| rig | " + " | ".join(PROPERTY_NAMES)
            + " | within 1 std | within 2 std | outside range | alarm (err > tol / ok) |")
    lines = [head, "|" + "---|" * (len(PROPERTY_NAMES) + 5)]

    def row(name: str, m: dict) -> None:
        cells = " | ".join(f"{m[n]['nmse_final_x100']:.3g}" for n in PROPERTY_NAMES)
        c1 = [m[n]["within_1std"] for n in PROPERTY_NAMES[1:]]
        c2 = [m[n]["within_2std"] for n in PROPERTY_NAMES[1:]]
        a1, a0 = m["alarm_where_beyond_tolerance"], m["alarm_where_within_tolerance"]
        alarm = f"{'-' if a1 is None else f'{a1:.2f}'} / {'-' if a0 is None else f'{a0:.2f}'}"
        lines.append(f"| {name} | {cells} | {min(c1):.2f}-{max(c1):.2f} | {min(c2):.2f}-{max(c2):.2f} | "
                     f"{m['outside_physical_range']} | {alarm} |")
    for set_name, m in out.get("nominal", {}).items():
        row(f"nominal, {set_name}", m)
    row("random rigs, uncalibrated (all)", out["uncalibrated_all"])
    row("random rigs, uncalibrated (test)", out["uncalibrated_test"])
    for set_name, m in out.get("uncalibrated_by_set", {}).items():
        what = "objects the read-out never saw (surprise + decorrelated)" if set_name == "unseen" else set_name
        row(f"random rigs, uncalibrated, {what}", m)
    for N, m in out["calibrated"].items():
        row(f"calibrated, N = {N}", m)
    for kind, m in out["kinds"].items():
        row(f"only {kind}, uncalibrated", m)
    return "\n".join(lines) + "\n"


def plot(out: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    Ns = [int(n) for n in out["calibrated"]]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for name in PROPERTY_NAMES[1:]:
        y = [out["calibrated"][str(n)][name]["nmse_final_x100"] for n in Ns]
        line, = axes[0].plot(Ns, y, "o-", label=name)
        axes[0].axhline(out["uncalibrated_test"][name]["nmse_final_x100"], color=line.get_color(), ls=":", lw=1)
        axes[1].plot(Ns, [out["calibrated"][str(n)][name]["within_2std"] for n in Ns], "o-", label=name)
    axes[0].set_yscale("log")
    axes[0].set_ylabel("final NMSE x 100 (dotted: uncalibrated)")
    axes[1].set_ylabel("truth within 2 std")
    axes[1].axhline(0.9, color="k", ls="--", lw=1)
    for ax in axes:
        ax.set_xscale("log")
        ax.set_xlabel("labelled calibration episodes N")
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7)
    fig.suptitle(f"{len(out['rigs'])} unseen random rigs, {out['test_episodes']} unseen test episodes")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    import torch
    from ..core.model import load_model
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rigs", required=True, help="dataset of random rigs (build_dataset --rig random "
                                                 "--episodes-per-rig K)")
    p.add_argument("--model", required=True)
    p.add_argument("--nominal", default=None, help="dataset of the nominal rig (the reference)")
    p.add_argument("--kinds", nargs="*", default=[], help="datasets of one kind of shift each (--rig random:KIND)")
    p.add_argument("--pool", type=int, default=20, help="calibration episodes per rig (the rest are test)")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    t0 = time.time()
    loaded = load_model(a.model)
    out = evaluate(loaded, a.rigs, a.pool, a.nominal, a.kinds)
    out["seconds"] = round(time.time() - t0, 1)
    out["command"] = "python -m cmlf_ros.training.evaluate_rigs " + " ".join(argv if argv is not None else sys.argv[1:])
    d = Path(a.out)
    d.mkdir(parents=True, exist_ok=True)
    (d / "rig_eval.json").write_text(json.dumps(out, indent=2) + "\n")
    (d / "rig_eval.md").write_text(f"`{out['command']}`\n\nFinal-step NMSE x 100\n\n" + table(out))
    plot(out, d / "rig_calibration_curve.png")
    print(table(out))
    print(f"evaluate_rigs: {out['episodes']} rig episodes in {out['seconds']} s -> {d}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
