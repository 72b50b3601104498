#!/usr/bin/env python3
"""Training throughput: seconds per epoch (and per training episode) of the trainer for a
variant / preset on a dataset, against a forward-only pass over the same episodes measured
in the same run (docs/design.md section 9).

    python bench/bench_train.py --data data/cmlf_ds [--variant w-cm] [--preset small] [--episodes 32] [--threads 1]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src" / "cmlf_ros"))

import torch  # noqa: E402

from cmlf_ros.core.model import CMLF, preset  # noqa: E402
from cmlf_ros.training.dataset import EpisodeStore, PreparedEpisodes, collate  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--data", required=True)
    p.add_argument("--variant", default="w-cm")
    p.add_argument("--preset", default="small")
    p.add_argument("--episodes", type=int, default=32)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", default=str(REPO / "out" / "bench_train.json"))
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    st = EpisodeStore.open(a.data)
    m = CMLF(preset(a.preset, a.variant))
    n = st.normalisation
    m.set_normalisation(n["visual_min"], n["visual_max"], n["tactile_min"], n["tactile_max"])
    idx = st.indices("train")[: a.episodes]
    t = time.perf_counter()
    ds = PreparedEpisodes(m, st, idx)
    prep = time.perf_counter() - t
    batches = [collate([ds[j] for j in range(s, min(s + a.batch_size, len(ds)))]) for s in range(0, len(ds),
                                                                                            a.batch_size)]
    opt = torch.optim.Adam(m.parameters(), 1e-3)
    t = time.perf_counter()
    with torch.no_grad():
        for b in batches:
            m.forward_sequence(*b[:5])
    fwd = time.perf_counter() - t
    t = time.perf_counter()
    for b in batches:
        terms = m(*b)
        loss = sum(terms.values())
        opt.zero_grad()
        loss.backward()
        opt.step()
    train = time.perf_counter() - t
    n_train = len(st.indices("train"))
    out = {"machine": f"{platform.node()}, {os.cpu_count()} CPUs, torch {torch.__version__}, {a.threads} thread(s)",
           "variant": a.variant, "preset": a.preset, "episodes": len(idx), "batch_size": a.batch_size,
           "prepare_s_per_episode": prep / len(idx), "forward_only_s_per_episode": fwd / len(idx),
           "train_s_per_episode": train / len(idx), "train_to_forward_ratio": train / fwd,
           "projected_epoch_s_full_train_split": train / len(idx) * n_train, "train_split_episodes": n_train}
    for k, v in out.items():
        print(f"{k:<36} {v:.4f}" if isinstance(v, float) else f"{k:<36} {v}")
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
