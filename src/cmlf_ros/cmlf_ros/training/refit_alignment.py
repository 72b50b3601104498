"""Refit a trained model's property alignment (no retraining), choosing its input latent on
the validation split: ``y`` (the paper: y^V -> extrinsic, y^T -> intrinsic) or ``zy``
([z^m, y^m] per modality). Writes config.json + alignment.npz of the model in place.

    python -m cmlf_ros.training.refit_alignment --data data/cmlf_ds --model models/cmlf_w-cm [--align-on auto]
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np
import torch

from ..core.model import load_model, save_model
from .dataset import EpisodeStore
from .evaluate import run_episodes, sq_errors
from .trainer import fit_alignment


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--model", required=True)
    p.add_argument("--align-on", default="auto", choices=["auto", "y", "zy"])
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    st = EpisodeStore.open(a.data)
    lm = load_model(a.model, with_alignment=False)
    m = lm.model
    props = st.meta["properties"]
    tr, va = st.indices("train"), st.indices("val")
    choices = ["y", "zy"] if a.align_on == "auto" else [a.align_on]
    if not m.cfg.hierarchical:
        choices = ["y"]
    results = {}
    for c in choices:
        m.cfg.align_on = c
        al = fit_alignment(m, st, tr, st.arr["props_norm"][tr], np.asarray(props["ranges"]), props["names"],
                           props["units"])
        feat = run_episodes(m, st, va)["feat"]
        results[c] = (float(sq_errors(al, feat, st.arr["props_norm"][va]).mean() * 100), al)
        print(f"[refit] {lm.model_id}: align_on={c} validation NMSE x100 = {results[c][0]:.2f}", file=sys.stderr)
    best = min(results, key=lambda c: results[c][0])
    m.cfg.align_on = best
    meta = dict(lm.meta)
    meta["alignment"] = (f"RBF KRR fit on the final 6 steps (2 s) of each training episode; input latent "
                         f"align_on={best} chosen on the validation split "
                         + ", ".join(f"{c}: {v[0]:.2f}" for c, v in results.items()) + " (NMSE x100)")
    save_model(a.model, m, results[best][1], model_id=lm.model_id, meta=meta)
    print(f"[refit] {lm.model_id}: kept align_on={best}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
