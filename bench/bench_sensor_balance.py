"""Does a gain difference between the two tactile sensors show while the object is held? A
measurement, nothing changes.

The pads press a held object with equal and opposite normal forces, so on an exact rig the two
sensors' summed normal forces agree, and a sensor whose gain is off would show as an imbalance
``(left - right) / (left + right)``. That would be a trace of a gain error in the loaded signals,
which the rig check could read. For each simulated episode (3 Hz frames, full protocol), on the
nominal rig and on gain-only rigs (``random:gain``), this takes the median imbalance over the
held windows (LIFT and ROTATE, tared by the episode's first window, whose fingers are open)
and, for the gain rigs, the rig's true relative gain difference of the sensors' normal axes
(``rig.gain``, read for the analysis only).

    python bench/bench_sensor_balance.py [--objects cylinder_h120_t0 ...] [--configs 3 12]
                                         [--rig-seeds 21 22 23 24] [--out bench/results/sensor_balance.json]

Prints a table and writes JSON with the machine description.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src" / "cmlf_ros"))
import machine_info  # noqa: E402  (bench/ is on sys.path when a bench script runs)

from cmlf_ros.core.catalog import get_object  # noqa: E402
from cmlf_ros.core.episode_features import episode_features  # noqa: E402
from cmlf_ros.core.phases import LIFT, ROTATE  # noqa: E402
from cmlf_ros.core.tactile_channels import CHANNEL_NAMES  # noqa: E402
from cmlf_ros.sim.episode import simulate_episode  # noqa: E402
from cmlf_ros.sim.protocol import get_config  # noqa: E402
from cmlf_ros.sim.rig import draw_rig, nominal_rig  # noqa: E402
from cmlf_ros.sim.rig_apply import apply_rig  # noqa: E402

LEFT, RIGHT = CHANNEL_NAMES.index("z/global_force/s0"), CHANNEL_NAMES.index("z/global_force/s1")
MIN_HELD_N = 0.5        # summed normal force (N, both pads) of a window that counts as held


def held_imbalance(tactile: np.ndarray, phase: np.ndarray) -> float:
    """Median over the held windows of (left - right) / (left + right) of the window-mean normal
    force, tared by the first window (unloaded by the protocol: the fingers are open); `tactile`
    (T, 80, 80) SI, `phase` (T,). NaN when none held."""
    tare = tactile[0].mean(axis=0)
    held = tactile[(phase == LIFT) | (phase == ROTATE)].mean(axis=1) - tare        # (n, 80)
    left, right = held[:, LEFT], held[:, RIGHT]
    ok = left + right > MIN_HELD_N
    return float(np.median((left[ok] - right[ok]) / (left[ok] + right[ok]))) if ok.any() else float("nan")


def gain_difference(rig) -> float:
    """The rig's relative difference of the sensors' mean normal-axis pillar gains (0: nominal)."""
    g = np.asarray(rig.array("gain"))[:, :, 2].mean(axis=1)
    return float((g[0] - g[1]) / (g[0] + g[1]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", nargs="+", default=["cylinder_h120_t0", "ellipsoid_h150_t2", "cube_h120_t3",
                                                      "hexagonal_prism_h175_t4", "surprise_1", "surprise_2",
                                                      "random7_0", "random7_1"])
    ap.add_argument("--configs", type=int, nargs="+", default=[3, 12])
    ap.add_argument("--rig-seeds", type=int, nargs="+", default=[21, 22, 23, 24])
    ap.add_argument("--out", default=str(REPO / "bench/results/sensor_balance.json"))
    args = ap.parse_args(argv)
    try:
        objects = [get_object(o) for o in args.objects]
        configs = [get_config(c) for c in args.configs]
    except (KeyError, ValueError) as e:
        print(f"bench_sensor_balance: {e}", file=sys.stderr)
        return 2
    rigs = [("nominal", None, nominal_rig())] + [("gain", s, draw_rig(s, ("gain",))) for s in args.rig_seeds]
    rows = []
    t = time.perf_counter()
    for kind, seed, rig in rigs:
        for obj in objects:
            for cfg in configs:
                ep = apply_rig(simulate_episode(obj, cfg, seed=11, frame_rate_hz=3.0), rig, seed or 0)
                f = episode_features(ep)
                rows.append({"rig": kind, "rig_seed": seed, "object": obj.object_id, "config": cfg.config_id,
                             "imbalance": held_imbalance(np.asarray(f["tactile"], np.float64), np.asarray(f["phase"])),
                             "gain_difference": gain_difference(rig)})
                print(f"{kind:8s} {str(seed):>5s} {obj.object_id:26s} c{cfg.config_id:<3d} imbalance "
                      f"{rows[-1]['imbalance']:+.4f}  sensor gain difference {rows[-1]['gain_difference']:+.4f}",
                      flush=True)
    summary = {}
    for kind in ("nominal", "gain"):
        imb = np.array([r["imbalance"] for r in rows if r["rig"] == kind])
        summary[kind] = {"episodes": int(imb.size), "min": float(np.nanmin(imb)), "max": float(np.nanmax(imb)),
                         "median_abs": float(np.nanmedian(np.abs(imb)))}
    gain = [r for r in rows if r["rig"] == "gain"]
    corr = float(np.corrcoef([r["imbalance"] for r in gain], [r["gain_difference"] for r in gain])[0, 1])
    # how often a gain rig's imbalance lies beyond every nominal episode's: the share a check on
    # it could name without a false alarm on these nominal episodes
    beyond = float(np.mean([abs(r["imbalance"]) > max(abs(summary["nominal"]["min"]), abs(summary["nominal"]["max"]))
                            for r in gain]))
    print(f"\n{'rig':<10} {'episodes':>8} {'imbalance min':>14} {'max':>8} {'median |.|':>11}")
    for kind, s in summary.items():
        print(f"{kind:<10} {s['episodes']:8d} {s['min']:+14.4f} {s['max']:+8.4f} {s['median_abs']:11.4f}")
    print(f"gain rigs: correlation of the imbalance with the sensors' true gain difference {corr:+.2f}; "
          f"beyond every nominal episode's |imbalance|: {beyond:.0%}; {time.perf_counter() - t:.0f} s")
    out = {"benchmark": "sensor_balance", "machine": machine_info.machine(), "rows": rows, "summary": summary,
           "gain_rigs_correlation": corr, "gain_rigs_beyond_nominal": beyond}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
