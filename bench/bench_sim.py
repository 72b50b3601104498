"""Benchmark of the simulator: seconds per episode in memory (3 Hz frames, the dataset
builder's mode) and in bag mode (30 Hz frames + rosbag2/MCAP writing), bag size per episode.

    python bench/bench_sim.py [--episodes 3] [--bag-episodes 1] [--out bench/results/sim.json]

Wall and CPU (process) seconds are both reported: on a shared machine the CPU time is
the per-core cost. The load average at the start is recorded with the machine.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src" / "cmlf_ros"))

from cmlf_ros.sim.bag_writer import bag_size_bytes, write_episode_bag  # noqa: E402
from cmlf_ros.core.catalog import get_object  # noqa: E402
from cmlf_ros.sim.episode import simulate_episode  # noqa: E402
from cmlf_ros.sim.protocol import get_config  # noqa: E402

OBJECTS = ["cylinder_h120_t0", "hexagonal_prism_h175_t4", "cube_h150_t2", "surprise_2"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--bag-episodes", type=int, default=1)
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "sim.json")
    a = ap.parse_args(argv)
    simulate_episode(get_object("cube_h120_t0"), get_config(0), 99, frame_rate_hz=3.0, duration_scale=0.05)  # warm-up
    mem, mem_cpu = [], []
    for i in range(a.episodes):
        o = get_object(OBJECTS[i % len(OBJECTS)])
        t, c = time.perf_counter(), time.process_time()
        simulate_episode(o, get_config(i % 16), i, frame_rate_hz=3.0)
        mem.append(time.perf_counter() - t)
        mem_cpu.append(time.process_time() - c)
    bag_t, bag_sz = [], []
    with tempfile.TemporaryDirectory() as d:
        for i in range(a.bag_episodes):
            o = get_object(OBJECTS[i % len(OBJECTS)])
            t, c = time.perf_counter(), time.process_time()
            ep = simulate_episode(o, get_config(5), i)
            t1 = time.perf_counter()
            p = write_episode_bag(ep, Path(d) / f"ep{i}")
            bag_t.append((time.perf_counter() - t, t1 - t, time.process_time() - c))
            bag_sz.append(bag_size_bytes(p))
            del ep
    res = {
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "cpu_count": os.cpu_count(), "processor": platform.processor()},
        "load_average_at_start": os.getloadavg(),
        "in_memory_3hz_s_per_episode": {"wall_mean": sum(mem) / len(mem), "wall_min": min(mem), "wall_all": mem,
                                        "cpu_mean": sum(mem_cpu) / len(mem_cpu), "cpu_all": mem_cpu},
        "bag_mode_s_per_episode": {"wall_mean": sum(t for t, _, _ in bag_t) / len(bag_t),
                                   "cpu_mean": sum(c for _, _, c in bag_t) / len(bag_t),
                                   "simulate_30hz_wall_s": [s for _, s, _ in bag_t],
                                   "wall_all": [t for t, _, _ in bag_t]},
        "bag_size_mb_per_episode": [s / 1e6 for s in bag_sz],
        "target_in_memory_s": 2.0,
    }
    m, b = res["in_memory_3hz_s_per_episode"], res["bag_mode_s_per_episode"]
    print(f"{'mode':<28}{'wall s/ep':>12}{'CPU s/ep':>12}")
    print(f"{'in-memory (3 Hz frames)':<28}{m['wall_mean']:>12.2f}{m['cpu_mean']:>12.2f}   target <= 2 s per core")
    print(f"{'bag (30 Hz + MCAP write)':<28}{b['wall_mean']:>12.2f}{b['cpu_mean']:>12.2f}")
    print(f"load average at start: {res['load_average_at_start'][0]:.1f} (machine shared)")
    print(f"bag size per episode: {', '.join(f'{s:.1f}' for s in res['bag_size_mb_per_episode'])} MB")
    print(f"machine: {res['machine']['platform']}, {res['machine']['cpu_count']} CPUs")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
