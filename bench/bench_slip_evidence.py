"""Would the sensor's own slip detection help the friction belief? A measurement, nothing changes.

The PapillArray driver reports a per-pillar ``slip_state`` (3 = slipped) and a sensor-level
``friction_est``. The simulator models ``slip_state`` (its contact model's local and gross
slip) but not ``friction_est`` (always -1 in its bags), so only the first is measured here.
For each simulated episode (3 Hz frames, full protocol), it compares:

* the published belief's final friction (``infer_bag`` on the episode's bag), and
* a slip-state read-out: over the samples where at least 3 in-contact pillars of a sensor
  report SLIPPED, the median of |f_t| / f_z of those pillars is the contact's kinetic friction
  (the simulator's kinetic/static ratio 0.8 and its skin law mu_contact = 0.7 + 1.2 mu are
  inverted to get the catalog mu).

    python bench/bench_slip_evidence.py [--objects N] [--configs 0 15] [--out bench/results/slip_evidence.json]

Prints a table and writes JSON with the machine description.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src" / "cmlf_ros"))
import machine_info  # noqa: E402  (bench/ is on sys.path when a bench script runs)

from cmlf_ros.core.catalog import aligned_objects  # noqa: E402
from cmlf_ros.sim.bag_writer import write_episode_bag  # noqa: E402
from cmlf_ros.sim.contact import MU_KINETIC_RATIO  # noqa: E402
from cmlf_ros.sim.episode import simulate_episode  # noqa: E402
from cmlf_ros.sim.protocol import get_config  # noqa: E402
from cmlf_ros.tools.infer_bag import infer_bag  # noqa: E402

SLIPPED = 3
MIN_PILLARS = 3


def slip_readout(ep) -> tuple[float, int]:
    """(catalog mu from the slipped pillars' force ratio, slipped samples); nan, 0 without slip."""
    ratios = []
    n = 0
    for s in ep.tactile:
        sl = (s.slip_state == SLIPPED) & s.in_contact
        rows = sl.sum(axis=1) >= MIN_PILLARS
        n += int(rows.sum())
        if rows.any():
            f = s.pillar_force[rows]                                 # (n, 9, 3)
            ft, fz = np.linalg.norm(f[:, :, :2], axis=2), f[:, :, 2]
            m = sl[rows] & (fz > 0.05)
            ratios.append(ft[m] / fz[m])
    if not ratios:
        return float("nan"), 0
    mu_contact = float(np.median(np.concatenate(ratios))) / MU_KINETIC_RATIO
    return (mu_contact - 0.7) / 1.2, n


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", type=int, default=8, help="aligned objects, evenly spread over the catalog")
    ap.add_argument("--configs", type=int, nargs="+", default=[0, 15])
    ap.add_argument("--out", default=str(REPO / "bench/results/slip_evidence.json"))
    args = ap.parse_args(argv)
    objs = aligned_objects()
    objs = [objs[i] for i in np.linspace(0, len(objs) - 1, args.objects).round().astype(int)]
    work = Path(tempfile.mkdtemp(prefix="slip_evidence_"))
    rows = []
    t = time.perf_counter()
    for obj in objs:
        for c in args.configs:
            ep = simulate_episode(obj, get_config(c), seed=11, frame_rate_hz=3.0)
            bag = write_episode_bag(ep, work / f"{obj.object_id}_c{c}")
            belief, truth, loaded = infer_bag(bag)
            j = list(loaded.alignment.names).index("friction")
            mu_slip, n_slip = slip_readout(ep)
            rows.append({"object": obj.object_id, "config": c, "truth": truth["friction"],
                         "belief": float(belief.property_mean[-1, j]), "belief_std": float(belief.property_std[-1, j]),
                         "slip_readout": mu_slip, "slipped_samples": n_slip})
    print(f"friction: belief vs slip-state read-out ({len(rows)} episodes, {time.perf_counter() - t:.0f} s)")
    print(f"{'object':24s} {'c':>2s} {'truth':>6s} {'belief':>13s} {'slip':>6s} {'slipped':>8s}")
    for r in rows:
        print(f"{r['object']:24s} {r['config']:2d} {r['truth']:6.3f} {r['belief']:6.3f} ± {r['belief_std']:.3f} "
              f"{r['slip_readout']:6.3f} {r['slipped_samples']:8d}")
    err_b = np.array([abs(r["belief"] - r["truth"]) for r in rows])
    slip = np.array([r["slipped_samples"] > 0 for r in rows])
    err_s = np.array([abs(r["slip_readout"] - r["truth"]) for r in rows if r["slipped_samples"] > 0])
    summary = {"episodes": len(rows), "with_slip": int(slip.sum()),
               "belief_mae": float(err_b.mean()), "belief_mae_where_slip": float(err_b[slip].mean()) if slip.any()
               else float("nan"), "slip_readout_mae": float(err_s.mean()) if err_s.size else float("nan")}
    print(json.dumps(summary))
    Path(args.out).write_text(json.dumps({"machine": machine_info.machine(), "summary": summary, "rows": rows},
                                         indent=1))
    print(f"written {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
