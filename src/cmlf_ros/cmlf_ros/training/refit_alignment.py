"""Refit a trained model's property alignment (no retraining), choosing its input latent on
the validation split: ``y`` (the paper: y^V -> extrinsic, y^T -> intrinsic) or ``zy``
([z^m, y^m] per modality). Writes config.json + alignment.npz of the model in place.

    python -m cmlf_ros.training.refit_alignment --data data/cmlf_ds --model models/cmlf_w-cm [--align-on auto]

One forward pass (with the ``zy`` features, a superset of ``y``) over train + val serves both choices.
"""
from __future__ import annotations

import argparse
import sys

import numpy as np
import torch

from ..core.model import PropertyAlignment, load_model, save_model
from .dataset import EpisodeStore
from .evaluate import run_episodes


def y_columns(cfg) -> np.ndarray:
    """Columns of the zy feature vector that form the y feature vector."""
    if cfg.separate:
        return np.r_[cfg.n_z:cfg.n_z + cfg.n_y, 2 * cfg.n_z + cfg.n_y:2 * (cfg.n_z + cfg.n_y)]
    return np.arange(2 * cfg.n_z, 2 * (cfg.n_z + cfg.n_y))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--model", required=True)
    p.add_argument("--align-on", default="auto", choices=["auto", "y", "zy"])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--last-steps", type=int, default=6)
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    st = EpisodeStore.open(a.data)
    lm = load_model(a.model, with_alignment=False)
    m = lm.model
    props = st.meta["properties"]
    ranges = np.asarray(props["ranges"])
    tr, va = st.indices("train"), st.indices("val")
    if not m.cfg.hierarchical:
        choices = ["y"]
    else:
        choices = ["y", "zy"] if a.align_on == "auto" else [a.align_on]
        m.cfg.align_on = "zy"
    f_tr = run_episodes(m, st, tr)["feat"]
    f_va = run_episodes(m, st, va)["feat"]
    results = {}
    for c in choices:
        cols = y_columns(m.cfg) if (m.cfg.hierarchical and c == "y") else np.arange(f_tr.shape[-1])
        L = a.last_steps
        X = f_tr[:, -L:][..., cols].reshape(-1, len(cols))
        Y = np.repeat(st.arr["props_norm"][tr], L, axis=0)
        al = PropertyAlignment.fit(X, Y, ranges, separate=m.cfg.separate, names=props["names"], units=props["units"])
        Fv = f_va[..., cols]
        pred = al.predict_norm(Fv.reshape(-1, len(cols))).reshape(len(va), -1, 6)
        nmse = float(((pred - st.arr["props_norm"][va][:, None]) ** 2).mean() * 100)
        results[c] = (nmse, al)
        print(f"[refit] {lm.model_id}: align_on={c} validation NMSE x100 = {nmse:.2f}", file=sys.stderr)
    best = min(results, key=lambda c: results[c][0])
    m.cfg.align_on = best if m.cfg.hierarchical else "y"
    meta = dict(lm.meta)
    meta["alignment"] = (f"RBF KRR fit on the final {a.last_steps} steps ({a.last_steps / 3:.0f} s) of each training "
                         f"episode; input latent align_on={best} chosen on the validation split ("
                         + ", ".join(f"{c}: {v[0]:.2f}" for c, v in results.items()) + " NMSE x100)")
    meta["alignment_validation_nmse"] = {c: v[0] for c, v in results.items()}
    save_model(a.model, m, results[best][1], model_id=lm.model_id, meta=meta)
    print(f"[refit] {lm.model_id}: kept align_on={best}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
