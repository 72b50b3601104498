#!/usr/bin/env python3
"""The published belief on rigs it was not fitted to (docs/rigs.md): final-step NMSE and
coverage on the nominal rig (the reference, same run), on unseen random rigs uncalibrated, and
calibrated with N = 1, 3, 5, 10, 20 labelled episodes of each rig, plus one row per kind of shift.

    python bench/bench_rig_shift.py [--model models/cmlf_w-cm] [--rigs data/rig_eval]
        [--nominal data/belief_eval] [--kinds data/rig_kind_*]

Needs the datasets of ``models/train_all.sh`` (``data/rig_eval``: 6 unseen rigs x 30 unseen
episodes; ``data/rig_kind_*``: one kind of shift each). Prints the table, writes
``bench/results/rig_shift.json`` (with the machine) and ``bench/results/rig_shift.png`` (the
learning curve over N). This is the evaluation of ``python -m cmlf_ros.training.evaluate_rigs``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src" / "cmlf_ros"))
sys.path.insert(0, str(REPO / "bench"))

import machine_info  # noqa: E402
import torch  # noqa: E402

from cmlf_ros.core.model import load_model  # noqa: E402
from cmlf_ros.training.evaluate_rigs import evaluate, plot, table  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default=str(REPO / "models" / "cmlf_w-cm"))
    p.add_argument("--rigs", default=str(REPO / "data" / "rig_eval"))
    p.add_argument("--nominal", default=str(REPO / "data" / "belief_eval"))
    p.add_argument("--kinds", nargs="*", default=sorted(str(d) for d in (REPO / "data").glob("rig_kind_*")))
    p.add_argument("--pool", type=int, default=20)
    p.add_argument("--json", default=str(REPO / "bench" / "results" / "rig_shift.json"))
    a = p.parse_args()
    for d in [a.rigs, a.nominal]:
        if not (Path(d) / "meta.json").is_file():
            # make bench runs every bench: say why this one measured nothing, without failing the others
            print(f"bench_rig_shift: skipped: dataset {d} not found; build it with the lines in models/train_all.sh")
            return 0
    torch.set_num_threads(1)
    t0 = time.time()
    out = evaluate(load_model(a.model), a.rigs, a.pool, a.nominal, a.kinds)
    out["seconds"] = round(time.time() - t0, 1)
    out["machine"] = machine_info.machine()
    out["command"] = "python bench/bench_rig_shift.py " + " ".join(sys.argv[1:])
    Path(a.json).write_text(json.dumps(out, indent=2) + "\n")
    plot(out, Path(a.json).with_suffix(".png"))
    print(table(out))
    print(f"bench_rig_shift: {out['episodes']} rig episodes in {out['seconds']} s -> {a.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
