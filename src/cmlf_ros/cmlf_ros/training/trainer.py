"""CMLF trainer: ELBO (seed eq. 4) with KL annealing, hierarchical prior p(y | a, L),
cross-modal switch-on after a fraction of training, checkpoints / resume, seeds, and
torch DistributedDataParallel when launched by torchrun (gloo on CPU).

    python -m cmlf_ros.training.trainer --data data/ds --variant w-cm --out runs/w-cm --export models/cmlf_w-cm

Loss per step (averaged over batch and time):
    recon_v + recon_t + beta * (kl_z + kl_y),   beta = min(1, beta0 + (1 - beta0) * progress / anneal_frac)
where recon is the Gaussian negative log-likelihood (fixed sigma) of the pooled, normalised
inputs, kl_z = sum_m KL[q_filt(z^m_t) || p(z^m_t | z_{t-1}, y_t, a_t)] and
kl_y = sum_m KL[q_filt(y^m_t) || p(y^m_t | a_t, L)] (L = learnable object-index embedding).
For w-cm the cross-modal gate is 0 until progress >= cm_switch_frac (default 0.25).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import random
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader
from torch.utils.data.distributed import DistributedSampler

from ..core.model import CMLF, preset, save_model
from .alignment_fit import fit_alignment
from .dataset import EpisodeStore, PreparedEpisodes, collate

TERMS = ("recon_v", "recon_t", "kl_z", "kl_y")


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def ddp_info() -> tuple[int, int]:
    return int(os.environ.get("RANK", "0")), int(os.environ.get("WORLD_SIZE", "1"))


def build_model(args, store: EpisodeStore) -> CMLF:
    overrides: dict[str, Any] = {}
    if args.n_z:
        overrides["n_z"] = args.n_z
    if args.n_y:
        overrides["n_y"] = args.n_y
    cfg = preset(args.preset, args.variant, **overrides)
    # objects of recorded bags that are not in the catalog have indices past it (build_dataset
    # --bags): the prior's embedding p(y | L) gets a row for each
    n_obj = int(np.max(store.arr["obj_index"])) + 1 if len(store.arr["obj_index"]) else 0
    if n_obj > cfg.num_objects:
        cfg = preset(args.preset, args.variant, **overrides, num_objects=n_obj)
    model = CMLF(cfg)
    n = store.normalisation
    model.set_normalisation(n["visual_min"], n["visual_max"], n["tactile_min"], n["tactile_max"])
    return model


def schedule(progress: float, args) -> tuple[float, float]:
    beta = min(1.0, args.beta0 + (1.0 - args.beta0) * progress / max(args.anneal_frac, 1e-9))
    gate = 1.0 if progress >= args.cm_switch_frac else 0.0
    return beta, gate


@torch.no_grad()
def episode_features(model: CMLF, data: PreparedEpisodes, batch: int = 16, cm_gate=None) -> np.ndarray:
    """(N, T, D) alignment feature means of a prepared set (eval mode, no sampling)."""
    model.eval()
    out = []
    for s in range(0, len(data), batch):
        sl = slice(s, s + batch)
        res = model.forward_sequence(data.vis[sl].float(), data.tac[sl].float(), data.action[sl],
                                     data.mask_v[sl], data.mask_t[sl], cm_gate=cm_gate)
        out.append(res["feat_mu"].numpy())
    return np.concatenate(out)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description="Train a CMLF model (ELBO, KL annealing, cross-modal switch-on).")
    p.add_argument("--data", required=True, help="dataset directory (build_dataset output)")
    p.add_argument("--out", required=True, help="run directory (checkpoint.pt, metrics.jsonl)")
    p.add_argument("--variant", default="w-cm", choices=["w-cm", "wo-cm", "joint", "baseline"])
    p.add_argument("--preset", default="small", choices=["paper", "small", "tiny"])
    p.add_argument("--n-z", type=int, default=0)
    p.add_argument("--n-y", type=int, default=0)
    p.add_argument("--epochs", type=int, default=20)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads per process")
    p.add_argument("--beta0", type=float, default=0.01, help="initial KL weight")
    p.add_argument("--anneal-frac", type=float, default=0.3, help="fraction of training to anneal beta to 1")
    p.add_argument("--cm-switch-frac", type=float, default=0.25,
                   help="fraction of training after which the cross-modal connections switch on")
    p.add_argument("--recon-sigma", type=float, default=0.1)
    p.add_argument("--recon-frac", type=float, default=1.0,
                   help="decode a random fraction of the steps per batch (unbiased recon estimate; < 1 is faster)")
    p.add_argument("--max-train", type=int, default=0, help="use at most this many training episodes (0 = all)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument("--export", default="", help="model directory to write (weights, config, alignment)")
    p.add_argument("--model-id", default="")
    p.add_argument("--align-on", default="auto", choices=["auto", "y", "zy"],
                   help="latent the exported alignment reads (auto: chosen on the validation split)")
    p.add_argument("--align-grouping", default="auto", choices=["auto", "modality", "all"],
                   help="modality: visual half -> extrinsic, tactile half -> intrinsic (the paper); all: whole "
                        "latent -> all six; auto: chosen on the validation split")
    p.add_argument("--align-last-steps", type=int, default=0,
                   help="fit the alignment on the final N steps of each episode (0 = every step)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--schedule-minutes", type=float, default=0.0,
                   help="if > 0, training progress (for KL annealing and cross-modal switch-on) is "
                        "max(step / total steps, wall minutes / this), so both happen in time on a busy machine")
    p.add_argument("--max-minutes", type=float, default=0.0,
                   help="stop after the epoch that exceeds this wall time (0 = no limit)")
    return p.parse_args(argv)


def train(args: argparse.Namespace) -> dict[str, Any]:
    from tqdm import tqdm
    torch.set_num_threads(max(1, args.threads))
    rank, world = ddp_info()
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("gloo")
    seed_everything(args.seed + rank)
    out = Path(args.out)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    store = EpisodeStore.open(args.data)
    torch.manual_seed(args.seed)  # identical initial weights on every rank
    model = build_model(args, store)
    seed_everything(args.seed + rank)
    tr_idx = store.indices("train")
    if args.max_train:
        tr_idx = tr_idx[: args.max_train]
    va_idx = store.indices("val")
    t_prep = time.time()
    train_set = PreparedEpisodes(model, store, tr_idx)
    val_set = PreparedEpisodes(model, store, va_idx) if len(va_idx) else None
    t_prep = time.time() - t_prep
    sampler = DistributedSampler(train_set, num_replicas=world, rank=rank, shuffle=True, seed=args.seed) \
        if world > 1 else None
    g = torch.Generator().manual_seed(args.seed)
    loader = DataLoader(train_set, batch_size=args.batch_size, shuffle=sampler is None, sampler=sampler,
                        collate_fn=collate, generator=g, drop_last=False)
    net = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model
    opt = torch.optim.Adam(model.parameters(), lr=args.lr)
    start_epoch, global_step, elapsed_prev = 0, 0, 0.0
    ckpt_path = out / "checkpoint.pt"
    if args.resume and ckpt_path.is_file():
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=True)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optim"])
        start_epoch, global_step = int(ck["epoch"]), int(ck["global_step"])
        elapsed_prev = float(ck.get("elapsed_s", 0.0))
        if rank == 0:
            print(f"resumed from {ckpt_path} at epoch {start_epoch}", file=sys.stderr)
    elif rank == 0 and (out / "metrics.jsonl").exists():
        # a fresh run into an old run directory: its epoch log starts over (the model card reads it)
        (out / "metrics.jsonl").unlink()
    steps_per_epoch = len(loader)
    total = max(1, args.epochs * steps_per_epoch)
    history: list[dict[str, Any]] = []
    t_start = time.time()
    for epoch in range(start_epoch, args.epochs):
        if sampler is not None:
            sampler.set_epoch(epoch)
        model.train()
        sums = {k: 0.0 for k in TERMS + ("loss",)}
        t_ep = time.time()
        bar = tqdm(loader, desc=f"{args.variant} ep {epoch + 1}/{args.epochs}", leave=False,
                   disable=args.no_progress or rank != 0, file=sys.stderr)
        for vis, tac, act, mv, mt, obj in bar:
            progress = global_step / total
            if args.schedule_minutes > 0:
                progress = max(progress, (elapsed_prev + time.time() - t_start) / 60.0 / args.schedule_minutes)
            beta, gate = schedule(min(progress, 1.0), args)
            model.cm_gate.fill_(gate if model.cfg.cross_modal else 0.0)
            terms = net(vis, tac, act, mv, mt, obj, args.recon_sigma, args.recon_frac)
            loss = terms["recon_v"] + terms["recon_t"] + beta * (terms["kl_z"] + terms["kl_y"])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 100.0)
            opt.step()
            global_step += 1
            for k in TERMS:
                sums[k] += float(terms[k].detach())
            sums["loss"] += float(loss.detach())
            bar.set_postfix({k: f"{float(terms[k].detach()):.1f}" for k in TERMS} | {"beta": f"{beta:.2f}",
                                                                                    "cm": int(gate)})
        n = max(1, steps_per_epoch)
        rec = {"epoch": epoch + 1, "global_step": global_step, "seconds": time.time() - t_ep, "progress": progress,
               "beta": beta, "cm_gate": float(model.cm_gate), **{k: v / n for k, v in sums.items()}}
        if world > 1:
            tl = torch.tensor([rec["loss"]])
            dist.all_reduce(tl)
            rec["loss_mean_ranks"] = float(tl) / world
        if val_set is not None and rank == 0:
            rec["val"] = evaluate_elbo(model, val_set, args.recon_sigma, args.seed)
        history.append(rec)
        if rank == 0:
            elapsed = elapsed_prev + time.time() - t_start
            torch.save({"model": model.state_dict(), "optim": opt.state_dict(), "epoch": epoch + 1,
                        "global_step": global_step, "elapsed_s": elapsed, "config": model.cfg.to_dict(),
                        "args": {k: v for k, v in vars(args).items() if isinstance(v, (int, float, str, bool))}},
                       out / "checkpoint.pt.tmp")
            os.replace(out / "checkpoint.pt.tmp", ckpt_path)
            with open(out / "metrics.jsonl", "a") as f:
                f.write(json.dumps(rec) + "\n")
            msg = " ".join(f"{k}={rec[k]:.2f}" for k in TERMS + ("loss",))
            print(f"[{args.variant}] epoch {epoch + 1}/{args.epochs} {rec['seconds']:.1f}s {msg} "
                  f"beta={beta:.2f} cm={int(model.cm_gate)}" + (f" val={rec['val']['loss']:.2f}" if "val" in rec
                                                                  else ""), file=sys.stderr, flush=True)
        if args.max_minutes and (time.time() - t_start) / 60 > args.max_minutes:
            if rank == 0:
                print(f"stopping: wall time limit {args.max_minutes} min", file=sys.stderr)
            break
    result = {"history": history, "prep_seconds": t_prep, "train_seconds": elapsed_prev + time.time() - t_start,
              "epochs_done": (history[-1]["epoch"] if history else start_epoch)}
    if rank == 0 and args.export:
        model.cm_gate.fill_(1.0 if model.cfg.cross_modal else 0.0)
        meta = store.meta
        props = meta["properties"]
        t_al = time.time()
        fit = fit_alignment(model, store, tr_idx, va_idx, args.align_on, args.align_grouping, args.align_last_steps)
        result["alignment_seconds"] = time.time() - t_al
        save_model(args.export, model.eval(), fit.alignment, model_id=args.model_id or Path(args.export).name, meta={
            "dataset": str(args.data), "dataset_build": meta.get("build", {}),
            "train_episodes": int(len(tr_idx)), "epochs": result["epochs_done"],
            "train_seconds": round(result["train_seconds"], 1), "threads": args.threads, "world_size": world,
            "args": {k: v for k, v in vars(args).items() if isinstance(v, (int, float, str, bool))},
            **fit.meta(args.align_last_steps)})
        print(f"exported {args.export}", file=sys.stderr)
    if world > 1:
        dist.barrier()
    return result


@torch.no_grad()
def evaluate_elbo(model: CMLF, data: PreparedEpisodes, recon_sigma: float, seed: int, batch: int = 16):
    state = torch.random.get_rng_state()
    torch.manual_seed(seed + 12345)
    model.eval()
    sums = {k: 0.0 for k in TERMS}
    n = 0
    for s in range(0, len(data), batch):
        sl = slice(s, s + batch)
        terms = model.elbo_terms(data.vis[sl].float(), data.tac[sl].float(), data.action[sl], data.mask_v[sl],
                                 data.mask_t[sl], data.obj[sl], recon_sigma)
        w = len(data.idx[sl])
        for k in TERMS:
            sums[k] += float(terms[k]) * w
        n += w
    torch.random.set_rng_state(state)
    model.train()
    r = {k: v / max(1, n) for k, v in sums.items()}
    r["loss"] = sum(r.values())
    return r


def main(argv=None) -> int:
    args = parse_args(argv)
    res = train(args)
    rank, _ = ddp_info()
    if rank == 0:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        (Path(args.out) / "result.json").write_text(json.dumps(res, indent=2))
        h = res["history"]
        if h:
            print(f"done: {res['epochs_done']} epochs, {res['train_seconds']:.0f} s training, "
                  f"{np.mean([r['seconds'] for r in h]):.1f} s/epoch, final loss {h[-1]['loss']:.2f}", file=sys.stderr)
    if dist.is_initialized():
        dist.destroy_process_group()
    return 0


if __name__ == "__main__":
    sys.exit(main())
