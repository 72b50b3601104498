"""What event-driven gripper actions cost the object mask after the release, and what the
measured width (core.release_detector) gives back.

Each episode is simulated with frames at the step rate and /gripper/joint_states with 0.5 mm
encoder noise (``sim.rig_profile.with_width_noise``), its actions either at 30 Hz (the command)
or only on phase change with the measured width (``sim.rig_profile.event_driven_actions``, as
``simulate --profile papillarray-realsense`` records them). The mask projector's core
(``core.visual_observer``) makes the mask of every frame with two release rules:

  action    the finger opening of the actions alone (the rule before the measured widths)
  measured  the measured opening where the action is stale (the default)

and it is compared with the simulator's true visible-object mask.

    python bench/bench_event_release.py [--objects ...] [--config 5] [--seed 3]
        [--duration-scale 1.0] [--out bench/results/event_release.json]

Prints per episode, actions and rule: the release against the true opening (the first
noise-free measured width 3 mm over its minimum since grasp onset, in PLACE; "none": never
released) and the mask IoU over the frames after that opening (median, min); writes JSON with
the machine description.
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
from cmlf_ros.core.geometry import pose_to_matrix  # noqa: E402
from cmlf_ros.core.mask_projection import mask_iou  # noqa: E402
from cmlf_ros.core.measured_action import episode_streams  # noqa: E402
from cmlf_ros.core.phases import GRASP, PLACE  # noqa: E402
from cmlf_ros.core.visual_observer import EpisodeVisualObserver, fit_exploration_clouds  # noqa: E402
from cmlf_ros.sim.episode import simulate_episode  # noqa: E402
from cmlf_ros.sim.protocol import get_config  # noqa: E402
from cmlf_ros.sim.rig_profile import event_driven_actions, with_width_noise  # noqa: E402

OBJECTS = ("cylinder_h120_t0", "cuboid_h150_t2", "surprise_0", "hexagonal_prism_h120_t1", "cube_h175_t0")
WIDTH_NOISE_M = 0.0005
OPEN_MARGIN_M = 0.003


def true_open_ns(ep) -> int:
    """The first noise-free measured width in PLACE 3 mm over its minimum since grasp onset (ns)."""
    ws, w = np.asarray(ep.width_stamps_ns), np.asarray(ep.measured_width)
    t_grasp = int(ep.action_stamps_ns[np.flatnonzero(ep.phase >= GRASP)[0]])
    t_place = int(ep.action_stamps_ns[np.flatnonzero(ep.phase == PLACE)[0]])
    low = np.minimum.accumulate(np.where(ws >= t_grasp, w, np.inf))
    return int(ws[np.flatnonzero((ws >= t_place) & (w > low + OPEN_MARGIN_M))[0]])


def masks_after_open(ep, t_open: int, measured: bool) -> dict:
    """Release (s after the true opening, None if never) and IoU of the frames after t_open."""
    fit = fit_exploration_clouds([np.asarray(p).reshape(-1, 3) for _, p in ep.clouds])
    ob = EpisodeVisualObserver(fit, ep.camera.K, ep.camera.T_world_cam, ep.camera.width, ep.camera.height,
                               widths=episode_streams(ep)[0] if measured else None)
    for st, a, ph in zip(ep.action_stamps_ns, ep.action, ep.phase):
        ob.on_action(int(st), int(ph), float(a[0]))
    g = np.asarray(ep.gripper_stamps_ns)

    def tool(t: int):
        i = int(np.searchsorted(g, t, side="right")) - 1
        return None if i < 0 else (int(g[i]), pose_to_matrix(ep.gripper_pose[i]))

    iou = []
    for fi, st in enumerate(np.asarray(ep.frame_stamps_ns, np.int64)):
        _, m, _ = ob.observe(int(st), (int(st), ep.color[fi]), (int(st), ep.depth[fi]), tool)
        if st >= t_open:
            iou.append(mask_iou(m, ep.true_mask[fi]))
    rel = ob.pose_track.release_ns
    return {"release_s": None if rel is None else round((rel - t_open) / 1e9, 3),
            "iou_median": round(float(np.median(iou)), 3), "iou_min": round(float(np.min(iou)), 3),
            "frames": len(iou)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", nargs="+", default=list(OBJECTS))
    ap.add_argument("--config", type=int, default=5)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--duration-scale", type=float, default=1.0)
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "event_release.json")
    args = ap.parse_args()
    rows = []
    for name in args.objects:
        t = time.time()
        ep = simulate_episode(get_object(name), get_config(args.config), seed=args.seed, frame_rate_hz=3.0,
                              duration_scale=args.duration_scale)
        t_open = true_open_ns(ep)
        variants = {"30hz": with_width_noise(ep, WIDTH_NOISE_M, np.random.default_rng(args.seed)),
                    "on-change": event_driven_actions(ep, width_noise_m=WIDTH_NOISE_M, seed=args.seed)}
        for actions, e in variants.items():
            for rule in ("action", "measured"):
                row = {"object": name, "actions": actions, "rule": rule,
                       **masks_after_open(e, t_open, rule == "measured")}
                rows.append(row)
                rel = "none" if row["release_s"] is None else f"{row['release_s']:+.3f} s"
                print(f"{name:24s} {actions:9s} {rule:8s} release {rel:9s} IoU after the opening "
                      f"median {row['iou_median']:.3f} min {row['iou_min']:.3f} ({row['frames']} frames)",
                      flush=True)
        print(f"  [{time.time() - t:.1f} s]", flush=True)
    args.out.write_text(json.dumps({"machine": machine_info.machine(), "config": args.config, "seed": args.seed,
                                    "duration_scale": args.duration_scale, "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
