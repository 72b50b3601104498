#!/usr/bin/env python3
"""Filter step latency: p50 / p99 ms per CMLFFilter.step on one CPU thread, against the bare
network forward of the same step (prepare + encode + recurrent step, no checks, no alignment)
measured in the same run (DESIGN.md section 9).

    python bench/bench_filter_step.py [--model models/cmlf_w-cm] [--steps 300] [--json bench/results/filter_step.json]

Rows: the bare forward (the reference), CMLFFilter.step without properties, with the model's own
property read-out (its alignment's ``uncertainty`` mode) and, for comparison, with the unscented
transform forced.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src" / "cmlf_ros"))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from cmlf_ros.core.model import CMLFFilter, load_model  # noqa: E402

sys.path.insert(0, str(REPO / "bench"))
import machine_info  # noqa: E402


def pct(x, q):
    return float(np.percentile(np.asarray(x) * 1e3, q))


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--model", default=str(REPO / "models" / "cmlf_w-cm"))
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--json", default=str(REPO / "bench" / "results" / "filter_step.json"))
    a = p.parse_args()
    torch.set_num_threads(1)
    lm = load_model(a.model)
    m = lm.model
    cfg = m.cfg
    rng = np.random.default_rng(0)
    vis = rng.random((a.steps, *cfg.visual_shape), dtype=np.float32)
    tac = rng.normal(size=(a.steps, *cfg.tactile_shape)).astype(np.float32)
    act = rng.normal(size=(a.steps, 3)).astype(np.float32) * 0.01

    def bare():
        st = m.initial_state(1)
        ts = []
        with torch.no_grad():
            for k in range(a.steps):
                t = time.perf_counter()
                vp, tp = m.prepare(torch.from_numpy(vis[k])[None], torch.from_numpy(tac[k])[None])
                enc = m.encode(vp, tp)
                st, _ = m.step(st, enc, {"V": torch.tensor([True]), "T": torch.tensor([True])},
                               torch.from_numpy(act[k])[None])
                ts.append(time.perf_counter() - t)
        return ts

    def filt(props: bool, force_ut: bool = False):
        al = lm.alignment
        saved = al.residual_std
        if force_ut:
            al.set_calibration(None)
        f = CMLFFilter(lm, compute_properties=props)
        ts = []
        for k in range(a.steps):
            t = time.perf_counter()
            f.step(vis[k], tac[k], act[k])
            ts.append(time.perf_counter() - t)
        al.set_calibration(saved)
        return ts

    bare()  # warm-up
    mode = lm.alignment.uncertainty
    res = {"bare_forward": bare(), "filter_step": filt(False), f"filter_step+properties({mode})": filt(True)}
    if mode != "ut":
        res["filter_step+properties(ut, forced)"] = filt(True, force_ut=True)
    ref = pct(res["bare_forward"], 99)
    out = {"benchmark": "filter_step", "machine": machine_info.machine(torch=torch.__version__, threads=1),
           "model": lm.model_id, "uncertainty": mode, "steps": a.steps, "reference": "bare_forward p99",
           "target": "filter step p99 <= 1.3 x bare forward p99", "results": {}}
    print(f"{'what':<30} {'p50 ms':>8} {'p99 ms':>8} {'p99 / bare p99':>15}")
    for k, v in res.items():
        r = {"p50_ms": pct(v, 50), "p99_ms": pct(v, 99), "p99_ratio_to_bare": pct(v, 99) / ref}
        out["results"][k] = r
        print(f"{k:<30} {r['p50_ms']:8.3f} {r['p99_ms']:8.3f} {r['p99_ratio_to_bare']:15.2f}")
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
