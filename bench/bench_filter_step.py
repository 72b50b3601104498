#!/usr/bin/env python3
"""Filter step latency: p50 / p99 ms per CMLFFilter.step on one CPU thread, against the bare
network forward of the same step (prepare + encode + recurrent step, no checks, no alignment)
measured in the same run (docs/design.md section 9).

    python bench/bench_filter_step.py [--model models/cmlf_w-cm] [--episodes 30] [--bag BAG]
                                      [--random-inputs] [--json bench/results/filter_step.json]

Inputs are a recorded episode: the bundled cylinder bag's observations as the front end makes
them (``core.episode_features``, the dataset builder's path; ~3 s to decode), replayed
`--episodes` times with a reset in between (30: 2970 steps, so that the p99 is not a handful of
steps; over 990 the ratio of two p99s moved between 1.12x and 1.68x from run to run).
``--random-inputs`` feeds uniform noise images and Gaussian tactile windows instead, as this
bench did before: their latents lie far from every support point of the read-out, which is
not what a filter sees.

Rows: the bare forward (the reference), CMLFFilter.step without properties, with the
model's own property read-out (its alignment's ``uncertainty`` mode), the published belief
(that step plus ``core.belief.BeliefTracker.step``: evidence accumulation, its read-out, the
gated fusion and the rig checks, what filter_node runs by default) and the same without the
rig checks are measured *interleaved* - at every step each of the five runs once, in rotating
order - so that a slow spell of this shared machine hits all alike instead of whichever row
ran then. The p50 difference of the last two rows is what the rig checks cost. A
separate pass with the unscented transform forced follows, for comparison. Last, the
published row's tracker part is timed alone over the same steps, and one small numpy call
back to back and 2 ms apart (``belief_tracker_p50_ms``, ``numpy_sum_us``): what this
machine's caches cost the belief's Python between network forwards.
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

from cmlf_ros.core.belief import BeliefTracker, prior_std_floor  # noqa: E402
from cmlf_ros.core.model import CMLFFilter, load_model  # noqa: E402

sys.path.insert(0, str(REPO / "bench"))
import machine_info  # noqa: E402


def pct(x, q):
    return float(np.percentile(np.asarray(x) * 1e3, q))


def tracker_alone(run, vis, tac, act, ep_len: int) -> float:
    """p50 ms of the published runner's tracker step (`run`, a fresh ``Published``) over the same
    steps with nothing run in between: the filter's outputs are made in a first pass, untimed. Against the
    interleaved p50 it shows what this machine's caches cost the Python of the belief."""
    outs = []                              # what the filter gives the tracker, as in the loop
    for k in range(len(vis)):
        if k % ep_len == 0:
            run.reset()
        run.f.compute_properties = run.b.needs_prior
        outs.append(run.f.step(vis[k], tac[k], act[k]))
        run.track(outs[-1], vis[k], tac[k], act[k])
    times = []
    for k in range(len(vis)):
        if k % ep_len == 0:
            run.b.reset()
            run.k = 0
        t = time.perf_counter()
        run.track(outs[k], vis[k], tac[k], act[k])
        times.append(time.perf_counter() - t)
    return pct(times, 50)


def cache_probe(repeats: int = 200) -> dict[str, float]:
    """Median us of one numpy reduction of a (80, 2) slice, back to back and 2 ms after the previous
    one (busy-waiting in between): on a shared machine the caches lose this process's lines
    with time, whatever it runs meanwhile, and small Python-heavy steps pay that on every call."""
    w = np.random.default_rng(0).normal(size=(80, 80))
    out = {}
    for name, gap in (("back_to_back", 0.0), ("after_2ms", 0.002)):
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            while time.perf_counter() - t < gap:
                pass
            t = time.perf_counter()
            w[:, 44:46].sum(axis=1)
            times.append(time.perf_counter() - t)
        out[name] = float(np.median(times) * 1e6)
    return out


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--model", default=str(REPO / "models" / "cmlf_w-cm"))
    p.add_argument("--episodes", type=int, default=30, help="times the episode is replayed")
    p.add_argument("--bag", default=str(REPO / "bags" / "cylinder_h120_t0__c05__r0"))
    p.add_argument("--random-inputs", action="store_true", help="noise inputs (out-of-distribution latents)")
    p.add_argument("--json", default=str(REPO / "bench" / "results" / "filter_step.json"))
    a = p.parse_args()
    torch.set_num_threads(1)
    lm = load_model(a.model)
    m = lm.model
    cfg = m.cfg
    if a.random_inputs:
        rng = np.random.default_rng(0)
        n = 99 * a.episodes
        vis = rng.random((n, *cfg.visual_shape), dtype=np.float32)
        tac = rng.normal(size=(n, *cfg.tactile_shape)).astype(np.float32)
        act = rng.normal(size=(n, 3)).astype(np.float32) * 0.01
        ep_len, source = 99, "random inputs"
        phase, sq = np.zeros(n, np.int64), None
    else:
        from cmlf_ros.bagio.episode_reader import read_episode
        from cmlf_ros.core.episode_features import episode_features
        t = time.perf_counter()
        f = episode_features(read_episode(a.bag)[0])
        print(f"episode features of {Path(a.bag).name}: {time.perf_counter() - t:.1f} s", flush=True)
        ep_len, source = len(f["vision"]), Path(a.bag).name
        vis, tac, act = (np.concatenate([np.asarray(f[k], np.float32)] * a.episodes)
                         for k in ("vision", "tactile", "action"))
        phase, sq = np.concatenate([f["phase"]] * a.episodes), f["info"]["superquadric"]
    steps = len(vis)
    true_ = {"V": torch.tensor([True]), "T": torch.tensor([True])}

    class Bare:
        """prepare + encode + recurrent step: what the network itself costs."""
        def reset(self):
            self.st = m.initial_state(1)

        @torch.no_grad()
        def step(self, v, t, u):
            vp, tp = m.prepare(torch.from_numpy(v)[None], torch.from_numpy(t)[None])
            self.st, _ = m.step(self.st, m.encode(vp, tp), true_, torch.from_numpy(u)[None])

    class Published:
        """CMLFFilter.step with its read-out, then the published belief (filter_node's default).
        `rig_checks` False: ``BeliefTracker.fuse``, the tracker's step without the rig check
        (evidence, read-out and fusion only), so that the checks' own cost is measured in the
        same run."""
        def __init__(self, rig_checks: bool = True):
            self.f = CMLFFilter(lm, compute_properties=True)
            self.b = BeliefTracker(lm.belief, prior_std_floor(lm.alignment))
            self.b.set_superquadric(sq)
            self.k = 0
            self.rig_checks = rig_checks
            self.tracker_s: list[float] = []     # the tracker's share of each step

        def reset(self):
            self.f.reset()
            self.b.reset()
            self.k = 0

        def step(self, v, t, u):
            self.f.compute_properties = self.b.needs_prior     # as filter_node does
            o = self.f.step(v, t, u)
            t0 = time.perf_counter()
            self.track(o, v, t, u)
            self.tracker_s.append(time.perf_counter() - t0)

        def track(self, o, v, t, u):
            ph = int(phase[self.k % len(phase)])
            step = self.b.step if self.rig_checks else self.b.fuse
            step(v, t, u, ph, o.property_mean, o.property_std, True)
            self.k += 1

    runs = {"bare_forward": Bare(), "filter_step": CMLFFilter(lm, compute_properties=False),
            f"filter_step+properties({lm.alignment.uncertainty})": CMLFFilter(lm, compute_properties=True)}
    if lm.belief is not None:
        runs["published_belief(step+belief)"] = Published()
        runs["published_belief_without_rig_checks"] = Published(rig_checks=False)
    order = list(runs)
    times: dict[str, list[float]] = {k: [] for k in order}
    for r in runs.values():                      # warm-up (torch's first calls, lazy caches)
        r.reset()
        r.step(vis[0], tac[0], act[0])
    for k in range(steps):
        if k % ep_len == 0:
            for r in runs.values():
                r.reset()
        for j in range(len(order)):
            name = order[(k + j) % len(order)]
            t = time.perf_counter()
            runs[name].step(vis[k], tac[k], act[k])
            times[name].append(time.perf_counter() - t)

    res = dict(times)
    if lm.alignment.uncertainty != "ut":
        saved = lm.alignment.residual_std
        lm.alignment.set_calibration(None)
        f = CMLFFilter(lm, compute_properties=True)
        ut = []
        for k in range(steps):
            if k % ep_len == 0:
                f.reset()
            t = time.perf_counter()
            f.step(vis[k], tac[k], act[k])
            ut.append(time.perf_counter() - t)
        lm.alignment.set_calibration(saved)
        res["filter_step+properties(ut, forced)"] = ut
    ref = pct(res["bare_forward"], 99)
    tracker = tracker_alone(Published(), vis, tac, act, ep_len) if lm.belief is not None else None
    out = {"benchmark": "filter_step", "machine": machine_info.machine(torch=torch.__version__, threads=1),
           "model": lm.model_id, "uncertainty": lm.alignment.uncertainty, "inputs": source, "steps": steps,
           "reference": "bare_forward p99",
           "measurement": "bare / step / step+properties / published belief with and without the rig checks "
                          "interleaved per step",
           "target": "filter step p99 <= 1.3 x bare forward p99", "results": {}}
    print(f"{'what':<36} {'p50 ms':>8} {'p99 ms':>8} {'p99 / bare p99':>15}")
    for k, v in res.items():
        r = {"p50_ms": pct(v, 50), "p99_ms": pct(v, 99), "p99_ratio_to_bare": pct(v, 99) / ref}
        out["results"][k] = r
        print(f"{k:<36} {r['p50_ms']:8.3f} {r['p99_ms']:8.3f} {r['p99_ratio_to_bare']:15.2f}")
    full, bare_checks = "published_belief(step+belief)", "published_belief_without_rig_checks"
    if full in out["results"]:
        cost = out["results"][full]["p50_ms"] - out["results"][bare_checks]["p50_ms"]
        out["rig_checks_p50_ms"] = cost
        out["rig_checks_share_of_bare_p50"] = cost / out["results"]["bare_forward"]["p50_ms"]
        print(f"the rig checks: {cost:+.3f} ms at p50 ({out['rig_checks_share_of_bare_p50']:+.1%} of the bare forward)")
        in_loop = pct(runs[full].tracker_s, 50)
        out["belief_tracker_p50_ms"] = {"interleaved": in_loop, "alone": tracker}
        out["numpy_sum_us"] = cache_probe()
        print(f"the belief tracker's own part of the published step: p50 {in_loop:.3f} ms interleaved, "
              f"{tracker:.3f} ms alone; one small numpy sum: {out['numpy_sum_us']['back_to_back']:.1f} us "
              f"back to back, {out['numpy_sum_us']['after_2ms']:.1f} us 2 ms after the last")
    print(f"inputs: {source}, {steps} steps")
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
