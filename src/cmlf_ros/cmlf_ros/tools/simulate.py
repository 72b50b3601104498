"""simulate: generate simulated interaction episodes as rosbag2/MCAP bags.

  simulate --objects cube_h150_t2 surprise_0 --configs 0 5 --repetitions 2 --out bags/gen --workers 2
  simulate --random-objects 40 --seed 7 --configs all --out bags/decorrelated
  simulate --objects surprise_2 --rig random --rig-seed 4 --out bags/rig4
  simulate --list-objects

--rig records the episodes through a rig other than the simulator's nominal one (sensor gains,
offsets, drift, noise, rates, camera response, clock offset; docs/rigs.md): 'random' draws one rig
from --rig-seed for all episodes of the run, 'random:gain,camera' varies only those kinds, a path
loads a rig YAML. The rig's parameters are written beside each bag as <bag>/rig.yaml.

One bag directory per (object, configuration, repetition), named
<object_id>__c<config>__r<rep>. Existing outputs are refused unless --overwrite.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
import zlib
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from ..core.catalog import all_objects, aligned_objects, get_object, random_objects, surprise_objects
from ..sim.protocol import configurations, get_config


def episode_name(object_id: str, config_id: int, repetition: int) -> str:
    return f"{object_id}__c{config_id:02d}__r{repetition}"


def _job(args):
    object_id, config_id, repetition, seed, path, overwrite, duration_scale, rig, profile, profile_actions = args
    from ..sim.bag_writer import bag_size_bytes, write_episode_bag
    from ..sim.episode import simulate_episode
    from ..sim.rig import save_rig
    from ..sim.rig_apply import apply_rig
    t = time.perf_counter()
    rig_seed = zlib.crc32(f"{seed}:{object_id}:{config_id}:{repetition}".encode())
    if profile:   # a lab rig's recording (sim.rig_profile), through the rig's sensors
        from ..sim.rig_profile import record_profile_episode

        record_profile_episode(profile, get_object(object_id), get_config(config_id), seed, repetition, path,
                               duration_scale=duration_scale, overwrite=overwrite, rig=rig, rig_seed=rig_seed,
                               actions=profile_actions)
        if not rig.is_nominal:
            save_rig(rig, Path(f"{path}.rig.yaml"))
        return str(path), bag_size_bytes(path), time.perf_counter() - t
    ep = simulate_episode(get_object(object_id), get_config(config_id), seed, repetition, duration_scale=duration_scale)
    ep = apply_rig(ep, rig, rig_seed)
    write_episode_bag(ep, path, overwrite=overwrite)
    if not rig.is_nominal:
        save_rig(rig, Path(path) / "rig.yaml")
    return str(path), bag_size_bytes(path), time.perf_counter() - t


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="simulate", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--objects", nargs="+", default=None,
                   help="object ids, or 'aligned' / 'surprise' / 'all' (default: cube_h150_t2)")
    p.add_argument("--random-objects", type=int, default=0, metavar="N",
                   help="add N decorrelated objects of --seed (catalogue look, stiffness / mass / friction drawn "
                        "independently); with 'all' configs, object i uses configuration i mod 16")
    p.add_argument("--configs", nargs="+", default=["0"], help="configuration ids 0..15 or 'all' (default 0)")
    p.add_argument("--repetitions", type=int, default=1, help="repetitions per object and configuration (default 1)")
    p.add_argument("--seed", type=int, default=0, help="base seed (default 0); episodes differ by object/config/repetition")
    p.add_argument("--out", type=Path, help="output directory (one bag directory per episode)")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes (default 1)")
    p.add_argument("--overwrite", action="store_true", help="replace existing bags")
    p.add_argument("--duration-scale", type=float, default=1.0, help="shorten the protocol (0.05..1, default 1 = full 33 s)")
    p.add_argument("--rig", default="nominal", metavar="SPEC",
                   help="the rig that records the episodes: nominal (default), random, random:KIND[,KIND] "
                        "(gain, offset, camera, rate, clock, gripper) or a rig YAML path")
    p.add_argument("--rig-seed", type=int, default=None, help="seed of a random rig (the same rig for every episode)")
    p.add_argument("--profile", choices=("papillarray-realsense",), default=None,
                   help="record as a lab rig does: the PapillArray driver's SensorState at 500 or 1000 Hz, "
                        "realsense-ros topics with raw colour at 960x540, actions only on phase change with the "
                        "measured width, each phase 0.7-1.5x its nominal length (docs/real-rig.md); combines "
                        "with --rig (the rig's sampling rate is the profile's driver's)")
    p.add_argument("--profile-actions", choices=("on-change", "30hz"), default="on-change",
                   help="with --profile: /gripper/action only on phase change with the measured width (default), "
                        "or at 30 Hz with the command (the reference a 30 Hz controller gives)")
    p.add_argument("--list-objects", action="store_true", help="print the object catalog and exit")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _list_objects() -> None:
    print(f"{'object_id':<26}{'idx':>4} {'shape':<16}{'height':>7}{'tex':>4}{'bright':>7}{'stiff[Pa]':>10}{'mass':>6}{'mu':>6}")
    for o in all_objects():
        print(f"{o.object_id:<26}{o.index:>4} {o.shape:<16}{o.height:>7.3f}{o.texture:>4}{o.brightness:>7.2f}"
              f"{o.stiffness:>10.0f}{o.mass:>6.2f}{o.friction:>6.2f}{'  surprise' if o.surprise else ''}")


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    if args.list_objects:
        _list_objects()
        return 0
    # objects
    ids: list[str] = []
    if args.random_objects < 0:
        print("simulate: error: --random-objects must be >= 0", file=sys.stderr)
        return 2
    if args.random_objects and args.seed < 0:
        print("simulate: error: --random-objects needs --seed >= 0", file=sys.stderr)
        return 2
    random_ids = [o.object_id for o in random_objects(args.random_objects, args.seed)]
    for tok in args.objects or ([] if random_ids else ["cube_h150_t2"]):
        if tok == "aligned":
            ids += [o.object_id for o in aligned_objects()]
        elif tok == "surprise":
            ids += [o.object_id for o in surprise_objects()]
        elif tok == "all":
            ids += [o.object_id for o in all_objects()]
        else:
            try:
                get_object(tok)
            except ValueError as e:
                print(f"simulate: error: {e}", file=sys.stderr)
                return 2
            ids.append(tok)
    cfgs: list[int] = []
    for tok in args.configs:
        if tok == "all":
            cfgs += [c.config_id for c in configurations()]
            continue
        try:
            cfgs.append(get_config(int(tok)).config_id)
        except ValueError:
            try:
                get_config(tok)
            except ValueError as e:
                print(f"simulate: error: {e}", file=sys.stderr)
                return 2
    if args.repetitions < 1:
        print("simulate: error: --repetitions must be >= 1", file=sys.stderr)
        return 2
    if not 0.05 <= args.duration_scale <= 1.0:
        print("simulate: error: --duration-scale must be in [0.05, 1]", file=sys.stderr)
        return 2
    if args.out is None:
        print("simulate: error: --out DIR is required", file=sys.stderr)
        return 2
    from ..sim.rig import rig_named
    try:
        rig = rig_named(args.rig, args.rig_seed)
    except ValueError as e:
        print(f"simulate: error: --rig: {e}", file=sys.stderr)
        return 2
    jobs = []
    all_cfgs = "all" in args.configs
    for oid in ids + random_ids:
        # a decorrelated object meets one configuration each under 'all', so N objects cover them all
        for c in ([int(oid.rsplit("_", 1)[1]) % 16] if all_cfgs and oid in random_ids else cfgs):
            for r in range(args.repetitions):
                path = args.out / episode_name(oid, c, r)
                jobs.append((oid, c, r, args.seed, path, args.overwrite, args.duration_scale, rig, args.profile,
                             args.profile_actions))
    existing = [str(j[4]) for j in jobs if j[4].exists()]
    if existing and not args.overwrite:
        print(f"simulate: error: {len(existing)} output(s) exist (e.g. {existing[0]}); use --overwrite", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    results = []
    try:
        from tqdm import tqdm
        bar = tqdm(total=len(jobs), unit="ep", disable=args.no_progress, file=sys.stderr)
    except ImportError:  # pragma: no cover
        bar = None
    workers = max(1, min(args.workers, len(jobs), os.cpu_count() or 1))
    try:
        if workers == 1:
            for j in jobs:
                results.append(_job(j))
                if bar:
                    bar.update(1)
        else:
            with ProcessPoolExecutor(max_workers=workers) as ex:
                futs = [ex.submit(_job, j) for j in jobs]
                for f in as_completed(futs):
                    results.append(f.result())
                    if bar:
                        bar.update(1)
    except KeyboardInterrupt:
        print("simulate: interrupted; finished bags are complete, partial ones were removed", file=sys.stderr)
        return 130
    finally:
        if bar:
            bar.close()
    dt = time.perf_counter() - t0
    total = sum(r[1] for r in results)
    print(f"simulate: {len(results)} episode(s), {total / 1e6:.1f} MB, {dt:.1f} s "
          f"({dt / max(len(results), 1):.1f} s/episode, {workers} worker(s)) -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
