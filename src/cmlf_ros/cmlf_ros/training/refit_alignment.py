"""Refit a trained model's property alignment (no retraining) with the settings chosen on the
validation split (see :mod:`.alignment_fit`). Writes config.json + alignment.npz of the model in place.

    python -m cmlf_ros.training.refit_alignment --data data/cmlf_ds --model models/cmlf_w-cm \
        [--align-on auto|y|zy] [--grouping auto|modality|all] [--last-steps 0]
"""
from __future__ import annotations

import argparse
import sys

import torch

from ..core.model import load_model, save_model
from .alignment_fit import fit_alignment
from .dataset import EpisodeStore


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--model", required=True)
    p.add_argument("--align-on", default="auto", choices=["auto", "y", "zy"])
    p.add_argument("--grouping", default="auto", choices=["auto", "modality", "all"])
    p.add_argument("--last-steps", type=int, default=0, help="fit on the final N steps of each episode (0 = all)")
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    st = EpisodeStore.open(a.data)
    lm = load_model(a.model, with_alignment=False)
    fit = fit_alignment(lm.model, st, st.indices("train"), st.indices("val"), a.align_on, a.grouping, a.last_steps)
    meta = dict(lm.meta)
    meta.update(fit.meta(a.last_steps))
    meta["alignment_refit"] = "python -m cmlf_ros.training.refit_alignment " + " ".join(argv if argv is not None
                                                                                         else sys.argv[1:])
    save_model(a.model, lm.model, fit.alignment, model_id=lm.model_id, meta=meta)
    print(f"[refit] {lm.model_id}: {fit.describe(a.last_steps)}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
