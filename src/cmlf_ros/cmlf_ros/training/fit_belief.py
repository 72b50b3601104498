"""Fit the published belief's evidence read-out on a dataset and store it with a model.

    python -m cmlf_ros.training.fit_belief --data data/belief_train data/belief_train2 --model models/cmlf_w-cm

Every step of every episode of ``--splits`` (default train and val) of every ``--data`` dataset
gives one evidence row
(:func:`core.belief.episode_evidence`, the filter node's own per-step code) paired with its
episode's properties. Writes ``belief.npz`` (arrays) and ``belief.json`` (what it was fitted
on, cross-validated errors) into the model directory. The dataset needs the per-step phase and
the superquadric (datasets built by this version of build_dataset have them).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from ..core.belief import EVIDENCE_NAMES, EvidenceReadout, episode_evidence
from ..core.belief.readout import PROPERTY_NAMES
from ..core.catalog import FIRST_RANDOM_INDEX
from .dataset import DatasetError, EpisodeStore


def store_evidence(store: EpisodeStore, idx, progress: bool = True) -> np.ndarray:
    """(len(idx), T, NUM_EVIDENCE) evidence of dataset episodes `idx`."""
    from tqdm import tqdm
    for need in ("phase", "sq"):
        if need not in store.arr:
            raise DatasetError(f"dataset {store.root} has no {need}.npy: it was built before the belief's "
                               f"evidence was stored; rebuild it with build_dataset")
    out = []
    for i in tqdm(list(idx), desc="evidence", file=sys.stderr, disable=not progress):
        e = store.episode(int(i))
        out.append(episode_evidence(e["vision"], e["tactile"], e["action"], store.arr["phase"][i],
                                    e["mask_v"], e["mask_t"], store.arr["sq"][i], e["vis_ref"]))
    return np.stack(out) if out else np.zeros((0, 0, len(EVIDENCE_NAMES)))


def rig_shrinkage(ro: EvidenceReadout, store: EpisodeStore, progress: bool = True) -> np.ndarray:
    """(6,) per property: the final-step error variance of `ro` within one rig over its variance
    between rigs, on a dataset of several episodes per rig (its trials' ``rig_seed``); how many
    pseudo-episodes a rig calibration shrinks its correction by. In the read-out's target space."""
    seeds = np.array([t.get("rig_seed") for t in store.meta["trials"]], dtype=object)
    if any(s is None for s in seeds) or len(set(seeds.tolist())) < 2:
        raise DatasetError(f"dataset {store.root} is not built with --rig random --episodes-per-rig K (K > 1, "
                           f"two rigs at least)")
    idx = np.arange(len(seeds))
    E = store_evidence(store, idx, progress)[:, -1]
    mean, _ = ro.predict_rows(E)
    truth = store.arr["props"][idx].astype(float)
    log = [j for j, n in enumerate(PROPERTY_NAMES) if n == "stiffness"]
    mean[:, log], truth[:, log] = np.log(np.maximum(mean[:, log], 1e-9)), np.log(truth[:, log])
    r = truth - mean
    groups = [np.flatnonzero(seeds == s) for s in sorted(set(seeds.tolist()))]
    within = np.mean([r[g].var(axis=0, ddof=1) for g in groups], axis=0)
    n = np.mean([len(g) for g in groups])
    between = np.maximum(np.var([r[g].mean(axis=0) for g in groups], axis=0, ddof=1) - within / n, 1e-12)
    return np.clip(within / between, 0.2, 50.0)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, nargs="+", help="dataset directories (build_dataset); their "
                                                             "episodes are pooled")
    p.add_argument("--model", required=True, help="model directory that receives belief.npz / belief.json")
    p.add_argument("--splits", nargs="+", default=["train", "val"], choices=["train", "val", "test", "surprise"])
    p.add_argument("--aligned-only", action="store_true", help="leave out decorrelated / bag objects (index "
                                                               ">= 81): the ablation of decorrelated training")
    p.add_argument("--std-data", nargs="+", default=None, metavar="DIR",
                   help="of the --data datasets, those whose errors calibrate the std (default: all); the "
                        "randomised-rig datasets, so that the std covers the documented range of rigs")
    p.add_argument("--nominal-mean", nargs="*", default=[], metavar="PROPERTY",
                   help="properties whose regression is fitted on the datasets not in --std-data only (the "
                        "nominal rig's), e.g. visual_texture: its errors on other rigs still set the std")
    p.add_argument("--rig-groups", default=None, metavar="DIR",
                   help="a dataset of several episodes per random rig (build_dataset --episodes-per-rig K), not "
                        "fitted on: its final errors split into within- and between-rig variance, the shrinkage "
                        "of a rig calibration (docs/rigs.md)")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    t0 = time.time()
    evs, props, obj, for_std, dataset_of = [], [], [], [], []
    try:
        for root in a.data:
            store = EpisodeStore.open(root)
            idx = np.concatenate([store.indices(s) for s in a.splits])
            if a.aligned_only:
                idx = idx[store.arr["obj_index"][idx] < FIRST_RANDOM_INDEX]
            if not len(idx):
                raise DatasetError(f"dataset {root} has no episodes in splits {a.splits}")
            evs.append(store_evidence(store, idx, not a.no_progress))
            props.append(store.arr["props"][idx])
            obj.append(store.arr["obj_index"][idx])
            # a catalogue object is the same object in every dataset, a decorrelated one only in its own
            dataset_of.append(np.full(len(idx), len(dataset_of)))
            for_std.append(np.full(len(idx), a.std_data is None or root in a.std_data))
        if len({e.shape[1] for e in evs}) > 1:
            raise DatasetError(f"datasets {a.data} have different numbers of steps per episode "
                               f"({sorted({e.shape[1] for e in evs})})")
    except DatasetError as e:
        print(f"fit_belief: error: {e}", file=sys.stderr)
        return 2
    model_dir = Path(a.model)
    if not (model_dir / "config.json").is_file():
        print(f"fit_belief: error: {model_dir} is not a model directory (no config.json)", file=sys.stderr)
        return 2
    unknown = sorted(set(a.std_data or []) - set(a.data))
    if unknown:
        print(f"fit_belief: error: --std-data {unknown} not among --data {a.data}", file=sys.stderr)
        return 2
    ev, props, obj = np.concatenate(evs), np.concatenate(props), np.concatenate(obj)
    ds = np.concatenate(dataset_of)
    object_id = np.where(obj < FIRST_RANDOM_INDEX, obj, (ds + 1) * 100_000 + obj)
    for_std = np.repeat(np.concatenate(for_std), ev.shape[1])
    n, T, D = ev.shape
    Y = np.repeat(props, T, axis=0)
    episode = np.repeat(np.arange(n), T)
    bad = sorted(set(a.nominal_mean) - set(PROPERTY_NAMES[1:]))
    if bad:
        print(f"fit_belief: error: --nominal-mean {bad}: expected names of {PROPERTY_NAMES[1:]}", file=sys.stderr)
        return 2
    nominal_rows = ~for_std if a.std_data else np.ones_like(for_std)
    ro = EvidenceReadout.fit(ev.reshape(n * T, D), Y, episode, std_rows=for_std,
                             mean_rows={name: nominal_rows for name in a.nominal_mean},
                             fold_groups=np.repeat(object_id, T))
    if a.rig_groups:
        try:
            ro.rig_shrinkage = rig_shrinkage(ro, EpisodeStore.open(a.rig_groups), not a.no_progress)
        except DatasetError as e:
            print(f"fit_belief: error: --rig-groups: {e}", file=sys.stderr)
            return 2
    ro.save(model_dir / "belief.npz")
    info = {"data": [str(d) for d in a.data], "std_data": a.std_data or [str(d) for d in a.data],
            "nominal_mean": a.nominal_mean,
            "splits": a.splits, "episodes": int(n),
            "decorrelated_episodes": int((obj >= 81).sum()),
            "command": "python -m cmlf_ros.training.fit_belief " + " ".join(argv if argv is not None else sys.argv[1:]),
            "seconds": round(time.time() - t0, 1), **ro.meta,
            "sigma_final_per_bin": {k: v[:, -1].tolist() for k, v in ro.sigma.items()},
            "rig_groups": a.rig_groups, "rig_shrinkage": ro.rig_shrinkage.tolist(),
            "properties": list(PROPERTY_NAMES)}
    (model_dir / "belief.json").write_text(json.dumps(info, indent=2) + "\n")
    cv = ", ".join(f"{k} {v:.4g}" for k, v in ro.meta["cv_rms_target_space"].items())
    print(f"fit_belief: {n} episodes ({info['decorrelated_episodes']} decorrelated) in {info['seconds']} s; "
          f"cross-validated RMS (stiffness in log Pa): {cv}; shape errors {ro.meta['shape_errors']}/"
          f"{ro.meta['shape_episodes']}; wrote {model_dir / 'belief.npz'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
