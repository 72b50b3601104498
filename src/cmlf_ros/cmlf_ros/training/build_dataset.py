"""Dataset builder: simulator episodes (in memory) or recorded episode bags -> the front end's
core pre-processing (:mod:`.episode_features`) -> memory-mapped arrays on disk (:mod:`.dataset`).

    python -m cmlf_ros.training.build_dataset --out data/cmlf_ds --configs-per-object 4 --reps 1 \
        --surprise-configs 4 --workers 2
    python -m cmlf_ros.training.build_dataset --out data/my_ds --bags recordings/ [more bags ...]

From bags (``--bags``): every PATH is an episode bag (a rosbag2 directory, or one .mcap / .db3)
or a directory of them. A bag is decoded with :func:`bagio.episode_reader.read_episode` and goes
through the same core functions as the nodes. Its labels are its
``/ground_truth/object_properties`` (all six properties required; a bag without them stops the
build: training needs labels). A bag that cannot be used (unreadable, damaged, not an episode,
or an episode whose readable part ends early: :mod:`bagio.episode_check`) is skipped and listed;
the build stops (exit 4) when no bag is usable, and exits 3 when a PATH does not exist. The object index that the
hierarchical prior's embedding needs: the catalog index when the properties are a catalog
object's, else a new index (81, 82, ...) per distinct property set; the trainer widens the
embedding to fit. Bags of the catalog's surprise objects form the surprise split; the others
are split 80 / 10 / 10 at random, as simulated trials are.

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

from ..tools.bag_cli import add_width_joint_args, width_joint_from
from .dataset import DatasetError, DatasetWriter, assign_splits, vision_to_uint8

SPLIT_SURPRISE = 3


def trial_list(args) -> list[dict[str, Any]]:
    from ..core.catalog import FIRST_RANDOM_INDEX, aligned_objects, random_objects, surprise_objects
    objs = aligned_objects()
    if args.max_objects:
        objs = objs[: args.max_objects]
    trials = []
    for o in objs:
        for j in range(args.configs_per_object):
            for r in range(args.reps):
                trials.append({"object_id": o.object_id, "config_id": (o.index * 5 + j) % 16, "repetition": r,
                               "surprise": False, "shape": o.shape})
    for o in random_objects(args.random_objects, args.random_seed):
        i = o.index - FIRST_RANDOM_INDEX
        for r in range(args.reps):
            trials.append({"object_id": o.object_id, "config_id": (i * 5) % 16, "repetition": r,
                           "surprise": False, "shape": o.shape})
    sur = surprise_objects()[: args.max_surprise] if args.max_surprise >= 0 else surprise_objects()
    for o in sur:
        for j in range(args.surprise_configs):
            for r in range(args.reps):
                trials.append({"object_id": o.object_id, "config_id": (o.index * 3 + j) % 16, "repetition": r,
                               "surprise": True, "shape": o.shape})
    # a random rig per group of --episodes-per-rig trials (1: every trial on its own rig), the
    # groups drawn across the object sets so that every rig sees aligned, decorrelated and surprise objects
    slot = np.random.default_rng([args.seed, 0x716]).permutation(len(trials))
    for i, t in enumerate(trials):
        t["seed"] = zlib.crc32(f"{args.seed}:{t['object_id']}:{t['config_id']}:{t['repetition']}".encode())
        t["rig"] = args.rig
        t["rig_seed"] = None if args.rig_seed is None else int(args.rig_seed + slot[i] // max(args.episodes_per_rig, 1))
    return trials


def episode_record(f: dict[str, Any], props: dict[str, float], obj_index: int, trial: dict[str, Any],
                   t_start: float, t_sim: float) -> dict[str, Any]:
    """One episode's features (:func:`.episode_features.episode_features`) and labels as the
    writer stores them; `props` in SI, normalised with the catalog ranges."""
    from ..core.catalog import PROPERTY_NAMES, PROPERTY_RANGES
    p = np.array([float(props[n]) for n in PROPERTY_NAMES])
    lo = np.array([PROPERTY_RANGES[n][0] for n in PROPERTY_NAMES])
    hi = np.array([PROPERTY_RANGES[n][1] for n in PROPERTY_NAMES])
    return {"vision_u8": vision_to_uint8(f["vision"]), "tactile": f["tactile"].astype(np.float16),
            "action": f["action"], "phase": f["phase"], "sq": f["info"]["superquadric"], "mask_v": f["mask_v"], "vis_ref": f["vis_ref"], "mask_t": f["mask_t"], "props": p,
            "props_norm": (p - lo) / (hi - lo), "obj_index": int(obj_index), "config_id": trial["config_id"],
            "repetition": trial["repetition"], "seed": trial["seed"], "sim_s": t_sim,
            "total_s": time.time() - t_start, "shape_class": f["info"].get("shape_class", "")}


def simulate_trial(job: tuple[int, dict[str, Any], float]) -> tuple[int, dict[str, Any]]:
    i, t, duration_scale = job
    import torch  # noqa: F401  (keep worker threads low)
    torch.set_num_threads(1)
    from ..core.catalog import get_object
    from ..sim.episode import simulate_episode
    from ..sim.protocol import get_config
    from ..core.episode_features import episode_features
    t_start = time.time()
    obj = get_object(t["object_id"])
    from ..sim.rig import rig_named
    from ..sim.rig_apply import apply_rig
    ep = simulate_episode(obj, get_config(t["config_id"]), seed=t["seed"], repetition=t["repetition"],
                          frame_rate_hz=3.0, duration_scale=duration_scale)
    ep = apply_rig(ep, rig_named(t.get("rig", "nominal"), t.get("rig_seed")), t["seed"])
    t_sim = time.time() - t_start
    return i, episode_record(episode_features(ep), obj.properties(), obj.index, t, t_start, t_sim)


# ---------------------------------------------------------------------------- recorded bags
class BagPathError(DatasetError):
    """A --bags PATH does not exist."""

    exit_code = 3


class NoUsableBagError(DatasetError):
    """None of the --bags is a usable episode."""

    exit_code = 4


def find_bags(paths: list[str]) -> list[Path]:
    """Episode bags named by `paths`: each a bag (a directory with metadata.yaml, or an .mcap /
    .db3 file) or a directory whose entries are bags. Sorted, each once; BagPathError for a path
    that does not exist, DatasetError for one that is neither."""
    def is_bag(p: Path) -> bool:
        return (p.is_dir() and (p / "metadata.yaml").is_file()) or (p.is_file() and p.suffix in (".mcap", ".db3"))

    found: list[Path] = []
    for text in paths:
        p = Path(text)
        if is_bag(p):
            found.append(p)
        elif p.is_dir() and (inner := sorted(q for q in p.iterdir() if is_bag(q))):
            found.extend(inner)
        else:
            error = DatasetError if p.exists() else BagPathError
            raise error(f"--bags {text}: not a bag (a directory with metadata.yaml, an .mcap or a .db3 "
                        f"file) nor a directory of bags" + ("" if p.exists() else " (does not exist)"))
    return sorted(dict.fromkeys(p.resolve() for p in found))


def bag_trials(bags: list[Path], width_joint=None) -> list[dict[str, Any]]:
    """One trial per usable bag from its ground truth (read, and the episode's completeness
    checked, before any episode is decoded, so that a bag without labels stops the build before
    it starts and an unusable one is skipped and listed). Object index: the catalog's for a
    catalog object, else 81, 82, ... per distinct property set in bag order. `width_joint` (a
    ``core.width_joint.WidthJoint``, None: the default) travels with each trial to the worker."""
    from ..bagio.episode_check import check_episode_bag
    from ..bagio.episode_reader import EPISODE_TOPICS, match_object, read_ground_truth
    from ..core.catalog import PROPERTY_NAMES, SHAPES, aligned_objects, surprise_objects
    from ..tools.bag_cli import BAG_PROBLEMS
    n_catalog = len(aligned_objects()) + len(surprise_objects())
    trials, unlabelled, unusable, new_objects = [], [], [], {}
    for b in bags:
        try:
            props = read_ground_truth(b)
        except BAG_PROBLEMS as e:
            unusable.append(str(e))
            continue
        missing = [n for n in PROPERTY_NAMES if n not in props]
        if missing:
            unlabelled.append(f"{b} (no {', '.join(missing)})")
            continue
        try:
            check_episode_bag(b, EPISODE_TOPICS).check(b)
        except BAG_PROBLEMS as e:
            unusable.append(str(e))
            continue
        obj = match_object(props)
        if obj is not None:
            index, object_id, surprise, shape = obj.index, obj.object_id, obj.surprise, obj.shape
        else:
            key = tuple(round(float(props[n]), 9) for n in PROPERTY_NAMES)
            index = new_objects.setdefault(key, n_catalog + len(new_objects))
            object_id, surprise = f"bag_object_{index - n_catalog}", False
            k = int(round(props["shape"]))
            shape = SHAPES[k] if 0 <= k < len(SHAPES) else ""
        trials.append({"bag": str(b), "object_id": object_id, "obj_index": index, "props": props,
                       "surprise": bool(surprise), "shape": shape, "config_id": -1, "repetition": -1, "seed": -1,
                       "width_joint": None if width_joint is None else
                       [list(width_joint.joints), width_joint.scale, width_joint.offset_m]})
    if unlabelled:
        raise DatasetError(f"{len(unlabelled)} of {len(bags)} bags have no complete "
                           f"/ground_truth/object_properties (a training episode needs all six properties of its "
                           f"object): " + "; ".join(unlabelled))
    if unusable:
        print(f"build_dataset: skipping {len(unusable)} of {len(bags)} bags:\n"
              + "\n".join(f"  - {u}" for u in unusable), file=sys.stderr)
    if not trials:
        raise NoUsableBagError(f"--bags: none of the {len(bags)} bags is a usable episode")
    return trials


def bag_trial(job: tuple[int, dict[str, Any], float]) -> tuple[int, dict[str, Any]]:
    i, t, _ = job
    import torch  # noqa: F401  (keep worker threads low)
    torch.set_num_threads(1)
    from ..bagio.episode_reader import read_episode
    from ..core.episode_features import episode_features
    from ..core.width_joint import WidthJoint
    from ..tools.bag_cli import BAG_PROBLEMS
    t_start = time.time()
    wj = t.get("width_joint")
    try:
        ep, _ = read_episode(t["bag"], width_joint=None if wj is None else WidthJoint(tuple(wj[0]), wj[1], wj[2]))
    except BAG_PROBLEMS as e:   # passed the check, then failed to decode: stop with one line
        raise DatasetError(f"cannot decode a bag that passed the episode check: {e}") from None
    t_read = time.time() - t_start
    return i, episode_record(episode_features(ep), t["props"], t["obj_index"], t, t_start, t_read)


def build(args) -> dict[str, Any]:
    from tqdm import tqdm
    from ..core.catalog import PROPERTY_NAMES, PROPERTY_RANGES, PROPERTY_UNITS
    if args.bags:
        width_joint = width_joint_of_args(args)   # a usage error before the bags are searched
        trials, worker = bag_trials(find_bags(args.bags), width_joint), bag_trial
        if not trials:
            raise DatasetError("--bags: no bags found")
    else:
        trials, worker = trial_list(args), simulate_trial
    aligned = [i for i, t in enumerate(trials) if not t["surprise"]]
    split = np.full(len(trials), SPLIT_SURPRISE, np.uint8)
    split[aligned] = assign_splits(len(aligned), args.seed)
    writer = DatasetWriter(args.out, len(trials))
    jobs = [(i, t, args.duration_scale) for i, t in enumerate(trials)]
    t0 = time.time()
    sims, totals, ok_v, ok_t = [], [], [], []
    shape_hits = []
    outside: list[int] = []     # episodes with a property outside the catalog range

    def consume(i, rec):
        rec = dict(rec)
        rec["vision"] = rec.pop("vision_u8").astype(np.float32) / 255.0
        rec["split"] = split[i]
        writer.put(i, rec)
        sims.append(rec["sim_s"])
        totals.append(rec["total_s"])
        ok_v.append(float(np.mean(rec["mask_v"])))
        ok_t.append(float(np.mean(rec["mask_t"])))
        if trials[i]["shape"]:
            shape_hits.append(rec["shape_class"] == trials[i]["shape"])
        if np.any((rec["props_norm"] < -1e-9) | (rec["props_norm"] > 1 + 1e-9)):
            outside.append(i)

    bar = tqdm(total=len(jobs), desc="episodes", file=sys.stderr, disable=args.no_progress)
    if args.workers > 1:
        ctx = mp.get_context("spawn")
        with ctx.Pool(args.workers) as pool:
            for i, rec in pool.imap_unordered(worker, jobs):
                consume(i, rec)
                bar.update(1)
    else:
        for job in jobs:
            consume(*worker(job))
            bar.update(1)
    bar.close()
    seconds = time.time() - t0
    meta = writer.finish({
        "properties": {"names": list(PROPERTY_NAMES), "units": list(PROPERTY_UNITS),
                       "ranges": [list(PROPERTY_RANGES[n]) for n in PROPERTY_NAMES]},
        "trials": trials,
        "build": {"args": vars(args), "seconds": round(seconds, 1), "sim_sha1": _sim_hash(), "mean_episode_s": float(np.mean(totals)),
                  "mean_sim_s": float(np.mean(sims)), "visual_valid_frac": float(np.mean(ok_v)),
                  "tactile_valid_frac": float(np.mean(ok_t)),
                  "shape_class_accuracy": float(np.mean(shape_hits)) if shape_hits else None,
                  "outside_catalog_ranges": sorted(outside)},
    })
    size = sum(f.stat().st_size for f in Path(args.out).glob("*.npy"))
    print(f"built {len(trials)} episodes in {seconds:.0f} s ({np.mean(totals):.1f} s/episode/worker, "
          f"{'bag decode' if args.bags else 'sim'} {np.mean(sims):.1f} s); splits {meta['split_counts']}; visual valid {np.mean(ok_v):.3f}, tactile valid "
          f"{np.mean(ok_t):.3f}, superquadric class acc "
          f"{f'{np.mean(shape_hits):.2f}' if shape_hits else 'n/a'}; {size / 1e9:.2f} GB in {args.out}",
          file=sys.stderr)
    if outside:
        print(f"{len(outside)} episodes have properties outside the catalog ranges (normalised targets outside "
              f"[0, 1]): {', '.join(str(trials[i].get('bag', trials[i]['object_id'])) for i in sorted(outside)[:10])}"
              f"{' ...' if len(outside) > 10 else ''}", file=sys.stderr)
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
    p = argparse.ArgumentParser(description="Build a CMLF training dataset from simulated episodes or recorded bags.")
    p.add_argument("--out", required=True)
    p.add_argument("--bags", nargs="+", default=None, metavar="PATH",
                   help="build from recorded episode bags (each PATH a bag or a directory of bags; labels from "
                        "/ground_truth/object_properties) instead of simulating; the simulator options are unused")
    add_width_joint_args(p)
    p.add_argument("--configs-per-object", type=int, default=4)
    p.add_argument("--reps", type=int, default=1)
    p.add_argument("--surprise-configs", type=int, default=4)
    p.add_argument("--max-objects", type=int, default=0, help="use only the first N aligned objects (0 = all 75)")
    p.add_argument("--max-surprise", type=int, default=-1, help="use only the first N surprise objects (-1 = all)")
    p.add_argument("--random-objects", type=int, default=0, metavar="N",
                   help="add N decorrelated objects (catalogue look, independent stiffness / mass / friction) "
                        "of --random-seed, split 80/10/10 with the aligned trials")
    p.add_argument("--random-seed", type=int, default=1, help="seed of the decorrelated objects (default 1)")
    p.add_argument("--rig", default="nominal", metavar="SPEC",
                   help="the rig of the simulated trials: nominal (default), random, random:KIND[,KIND] or a rig "
                        "YAML (docs/rigs.md)")
    p.add_argument("--rig-seed", type=int, default=None,
                   help="first rig seed of a random rig; trial i uses rig seed S + i // --episodes-per-rig")
    p.add_argument("--episodes-per-rig", type=int, default=1,
                   help="trials per random rig (default 1: every trial on its own rig, domain randomisation)")
    p.add_argument("--duration-scale", type=float, default=1.0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-progress", action="store_true")
    return p.parse_args(argv)


def width_joint_of_args(args):
    """The --bags' ``core.width_joint.WidthJoint``; DatasetError naming the options when they do not make one."""
    try:
        return width_joint_from(args)
    except ValueError as e:
        raise DatasetError(str(e)) from None


def main(argv=None) -> int:
    try:
        args = parse_args(argv)
        if not args.bags:
            from ..sim.rig import rig_named
            try:
                rig_named(args.rig, args.rig_seed)
            except ValueError as e:
                raise DatasetError(f"--rig: {e}") from None
        build(args)
    except DatasetError as e:
        print(f"build_dataset: error: {e}", file=sys.stderr)
        return getattr(e, "exit_code", 2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
