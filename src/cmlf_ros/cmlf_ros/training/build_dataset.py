"""Dataset builder: simulator episodes (in memory) -> the front end's core pre-processing
(:mod:`.episode_features`) -> memory-mapped arrays on disk (:mod:`.dataset`).

    python -m cmlf_ros.training.build_dataset --out data/cmlf_ds --configs-per-object 4 --reps 1 \
        --surprise-configs 4 --workers 2

Trials: every aligned object x ``--configs-per-object`` interaction configurations (object i
uses configs (i*5 + j) mod 16, so all 16 configs are covered) x ``--reps`` repetitions; the
trials are split at random into train / val / test = 80 / 10 / 10 (split by trial, so every
object can appear in several splits with different configs / placements). The six
surprise objects x ``--surprise-configs`` x reps form the surprise split. Normalisation
statistics come from the training split only.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from .dataset import DatasetWriter, assign_splits, vision_to_uint8

SPLIT_SURPRISE = 3


def trial_list(args) -> list[dict[str, Any]]:
    from ..sim.catalog import aligned_objects, surprise_objects
    objs = aligned_objects()
    if args.max_objects:
        objs = objs[: args.max_objects]
    trials = []
    for o in objs:
        for j in range(args.configs_per_object):
            for r in range(args.reps):
                trials.append({"object_id": o.object_id, "config_id": (o.index * 5 + j) % 16, "repetition": r,
                               "surprise": False})
    sur = surprise_objects()[: args.max_surprise] if args.max_surprise >= 0 else surprise_objects()
    for o in sur:
        for j in range(args.surprise_configs):
            for r in range(args.reps):
                trials.append({"object_id": o.object_id, "config_id": (o.index * 3 + j) % 16, "repetition": r,
                               "surprise": True})
    for t in trials:
        t["seed"] = zlib.crc32(f"{args.seed}:{t['object_id']}:{t['config_id']}:{t['repetition']}".encode())
    return trials


def simulate_trial(job: tuple[int, dict[str, Any], float]) -> tuple[int, dict[str, Any]]:
    i, t, duration_scale = job
    import torch  # noqa: F401  (keep worker threads low)
    torch.set_num_threads(1)
    from ..sim.catalog import PROPERTY_NAMES, PROPERTY_RANGES, get_object
    from ..sim.episode import simulate_episode
    from ..sim.protocol import get_config
    from .episode_features import episode_features
    t_start = time.time()
    obj = get_object(t["object_id"])
    ep = simulate_episode(obj, get_config(t["config_id"]), seed=t["seed"], repetition=t["repetition"],
                          frame_rate_hz=3.0, duration_scale=duration_scale)
    t_sim = time.time() - t_start
    f = episode_features(ep)
    props = obj.properties()
    p = np.array([float(props[n]) for n in PROPERTY_NAMES])
    lo = np.array([PROPERTY_RANGES[n][0] for n in PROPERTY_NAMES])
    hi = np.array([PROPERTY_RANGES[n][1] for n in PROPERTY_NAMES])
    rec = {"vision_u8": vision_to_uint8(f["vision"]), "tactile": f["tactile"].astype(np.float16),
           "action": f["action"], "mask_v": f["mask_v"], "mask_t": f["mask_t"], "props": p,
           "props_norm": (p - lo) / (hi - lo), "obj_index": obj.index, "config_id": t["config_id"],
           "repetition": t["repetition"], "seed": t["seed"], "sim_s": t_sim, "total_s": time.time() - t_start,
           "shape_class": f["info"].get("shape_class", "")}
    return i, rec


def build(args) -> dict[str, Any]:
    from tqdm import tqdm
    from ..sim.catalog import PROPERTY_NAMES, PROPERTY_RANGES, PROPERTY_UNITS
    trials = trial_list(args)
    aligned = [i for i, t in enumerate(trials) if not t["surprise"]]
    split = np.full(len(trials), SPLIT_SURPRISE, np.uint8)
    split[aligned] = assign_splits(len(aligned), args.seed)
    writer = DatasetWriter(args.out, len(trials))
    jobs = [(i, t, args.duration_scale) for i, t in enumerate(trials)]
    t0 = time.time()
    sims, totals, ok_v, ok_t = [], [], [], []
    shape_hits = []

    def consume(i, rec):
        rec = dict(rec)
        rec["vision"] = rec.pop("vision_u8").astype(np.float32) / 255.0
        rec["split"] = split[i]
        writer.put(i, rec)
        sims.append(rec["sim_s"])
        totals.append(rec["total_s"])
        ok_v.append(float(np.mean(rec["mask_v"])))
        ok_t.append(float(np.mean(rec["mask_t"])))
        from ..sim.catalog import get_object
        shape_hits.append(rec["shape_class"] == get_object(trials[i]["object_id"]).shape)

    bar = tqdm(total=len(jobs), desc="episodes", file=sys.stderr, disable=args.no_progress)
    if args.workers > 1:
        ctx = mp.get_context("spawn")
        with ctx.Pool(args.workers) as pool:
            for i, rec in pool.imap_unordered(simulate_trial, jobs):
                consume(i, rec)
                bar.update(1)
    else:
        for job in jobs:
            consume(*simulate_trial(job))
            bar.update(1)
    bar.close()
    seconds = time.time() - t0
    meta = writer.finish({
        "properties": {"names": list(PROPERTY_NAMES), "units": list(PROPERTY_UNITS),
                       "ranges": [list(PROPERTY_RANGES[n]) for n in PROPERTY_NAMES]},
        "trials": trials,
        "build": {"args": vars(args), "seconds": round(seconds, 1), "sim_sha1": _sim_hash(), "mean_episode_s": float(np.mean(totals)),
                  "mean_sim_s": float(np.mean(sims)), "visual_valid_frac": float(np.mean(ok_v)),
                  "tactile_valid_frac": float(np.mean(ok_t)), "shape_class_accuracy": float(np.mean(shape_hits))},
    })
    size = sum(f.stat().st_size for f in Path(args.out).glob("*.npy"))
    print(f"built {len(trials)} episodes in {seconds:.0f} s ({np.mean(totals):.1f} s/episode/worker, sim "
          f"{np.mean(sims):.1f} s); splits {meta['split_counts']}; visual valid {np.mean(ok_v):.3f}, tactile valid "
          f"{np.mean(ok_t):.3f}, superquadric class acc {np.mean(shape_hits):.2f}; {size / 1e9:.2f} GB in {args.out}",
          file=sys.stderr)
    return meta


def _sim_hash() -> str:
    """sha1 over the simulator + front-end sources (which code produced the data)."""
    import hashlib
    h = hashlib.sha1()
    root = Path(__file__).resolve().parents[1]
    for f in sorted(list((root / "sim").glob("*.py")) + list((root / "core").glob("*.py"))):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def parse_args(argv=None):
    p = argparse.ArgumentParser(description="Build a CMLF training dataset from simulated episodes.")
    p.add_argument("--out", required=True)
    p.add_argument("--configs-per-object", type=int, default=4)
    p.add_argument("--reps", type=int, default=1)
    p.add_argument("--surprise-configs", type=int, default=4)
    p.add_argument("--max-objects", type=int, default=0, help="use only the first N aligned objects (0 = all 75)")
    p.add_argument("--max-surprise", type=int, default=-1, help="use only the first N surprise objects (-1 = all)")
    p.add_argument("--duration-scale", type=float, default=1.0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-progress", action="store_true")
    return p.parse_args(argv)


def main(argv=None) -> int:
    build(parse_args(argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
