"""Superquadric fit benchmark (docs/design.md §9).

5 primitives × 3 heights, 3 partial views (bottom unseen), 1 mm noise, with 0 % and 10 %
uniform outliers, 3 k points per cloud:
  * "analytic": exact primitives of the catalog's dimensions, 3 views around the front
    half (az -40/0/+40 deg, like the simulator), 1 mm Gaussian noise, outliers uniform in
    a box around the object;
  * "simulator": the simulator's own exploration clouds (3 ray-cast views, its own noise and
    3 % outliers), subsampled to 3 k points, + 10 % extra uniform outliers for the 10 % case.
Per cloud: fit time (ms), height / translation / dimension errors, symmetric Chamfer
distance between the fitted superquadric surface and the true surface, nearest-primitive
class. Reference measured in the same run on the same clouds: a classic unconstrained
superquadric fit (11 parameters: a1..a3, eps1, eps2, position, Euler angles; scipy
least_squares trf + soft-L1 on the radial distance, PCA start, no support plane).

    python bench/bench_superquadric.py [--seeds N] [--no-reference]
    python bench/bench_superquadric.py --mask-iou   # mask projector IoU per phase (full episodes)

--mask-iou: the mask the mask projector publishes (its core, core.visual_observer, fed from
arrays as test_frontend_mask.episode_masks does: slip correction and finger removal included) against the
simulator's true visible-object mask, per phase, on full-length 3 Hz episodes (5 primitives
× 2 height/texture/configuration combinations), and before grasp on the same episodes through
the cameras of three unseen random rigs: the published mask (principal point registered to the
depth image, core/mask_registration.py) against the camera_info's own K (the reference, same
run); writes bench/results/mask_iou.json.

Prints tables and writes bench/results/superquadric.json (with the machine description).
"""
from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one fit = one thread (as in the node)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src" / "cmlf_ros"))
sys.path.insert(0, str(REPO / "test"))

from scipy.optimize import least_squares  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from cmlf_ros.core.geometry import pose_to_matrix, transform_points  # noqa: E402
from cmlf_ros.core.superquadric import SHAPE_CLASSES, SuperquadricFit, fit_superquadric  # noqa: E402
from cmlf_ros.core.superquadric_geometry import sq_radial_residual, superquadric_surface_points  # noqa: E402
import machine_info  # noqa: E402  (bench/ is on sys.path when a bench script runs)

HEIGHTS = (0.12, 0.15, 0.175)


def machine() -> dict:
    return machine_info.machine(numpy=np.__version__)


def true_surface(shape: str, h: float, n: int = 6000, seed: int = 0) -> np.ndarray:
    """Dense samples of the true outer surface (incl. the bottom) in the object frame."""
    from test_frontend_superquadric import A_ELL, CUBOID, H_CUBE, R_CYL, R_HEX

    rng = np.random.default_rng(seed)
    a3 = h / 2
    if shape == "ellipsoid":
        v = rng.normal(size=(n, 3))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        return v * [A_ELL, A_ELL, a3]
    if shape == "cylinder":
        ang = np.linspace(0, 2 * np.pi, 128, endpoint=False)
        V = np.c_[R_CYL * np.cos(ang), R_CYL * np.sin(ang)]
    elif shape == "hexagonal_prism":
        ang = np.arange(6) * np.pi / 3
        V = np.c_[R_HEX * np.cos(ang), R_HEX * np.sin(ang)]
    else:
        a, b = (H_CUBE, H_CUBE) if shape == "cube" else CUBOID
        V = np.array([[a, -b], [a, b], [-a, b], [-a, -b]])
    from matplotlib.path import Path as MPath

    E = np.roll(V, -1, axis=0) - V
    L = np.linalg.norm(E, axis=1)
    ei = rng.choice(len(V), n, p=L / L.sum())
    side = np.c_[V[ei] + E[ei] * rng.uniform(0, 1, n)[:, None], rng.uniform(-a3, a3, n)]
    c = rng.uniform(V.min(0), V.max(0), (n, 2))
    c = c[MPath(V).contains_points(c)][: n // 3]
    caps = np.r_[np.c_[c, np.full(len(c), a3)], np.c_[c, np.full(len(c), -a3)]]
    return np.r_[side, caps]


def chamfer(a: np.ndarray, b: np.ndarray) -> float:
    da, _ = cKDTree(b).query(a)
    db, _ = cKDTree(a).query(b)
    return float(0.5 * (da.mean() + db.mean()))


def reference_fit(points: np.ndarray) -> SuperquadricFit:
    """Classic unconstrained superquadric fit (no support plane, no outlier rejection
    beyond the robust loss), for comparison."""
    P = np.asarray(points, float)
    c0 = np.median(P, axis=0)
    d = P - c0
    w, V = np.linalg.eigh(d.T @ d / len(d))
    if np.linalg.det(V) < 0:
        V[:, 0] = -V[:, 0]
    ang0 = Rotation.from_matrix(V).as_euler("xyz")
    ext = np.percentile(np.abs(d @ V), 95, axis=0)
    x0 = np.r_[np.maximum(ext, 0.005), 1.0, 1.0, c0, ang0]
    lb = np.r_[[0.003] * 3, 0.1, 0.1, c0 - 0.1, [-np.pi] * 3]
    ub = np.r_[[0.5] * 3, 1.9, 1.9, c0 + 0.1, [np.pi] * 3]

    def res(p):
        R = Rotation.from_euler("xyz", p[8:11]).as_matrix()
        loc = (P - p[5:8]) @ R
        return sq_radial_residual(loc, *p[:5])

    r = least_squares(res, np.clip(x0, lb + 1e-9, ub - 1e-9), bounds=(lb, ub), loss="soft_l1", f_scale=0.002,
                      max_nfev=200)
    p = r.x
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", p[8:11]).as_matrix()
    T[:3, 3] = p[5:8]
    return SuperquadricFit(scale=p[:3], epsilon=p[3:5], T_world_obj=T, rmse=float(np.sqrt(np.mean(r.fun ** 2))),
                           num_points=len(P), shape_class="")


def ref_height(fit: SuperquadricFit) -> tuple[float, np.ndarray]:
    """World height extent and centre of a reference fit (its axes may be in any order)."""
    S = transform_points(fit.T_world_obj, superquadric_surface_points(fit, 3000))
    return float(S[:, 2].max() - max(S[:, 2].min(), 0.0)), fit.T_world_obj[:3, 3]


def clouds(seeds: int):
    from test_frontend_superquadric import analytic_cloud

    out = []
    for shape in SHAPE_CLASSES:
        for h in HEIGHTS:
            for s in range(seeds):
                for frac in (0.0, 0.1):
                    P, t, yaw = analytic_cloud(shape, h, outlier_frac=frac, seed=1000 * s + int(h * 1000) + 7)
                    T = np.eye(4)
                    T[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
                    T[:3, 3] = t
                    out.append(("analytic", shape, h, frac, P, T, s))
    try:
        from cmlf_ros.core.catalog import get_object
        from cmlf_ros.sim.episode import simulate_episode
        from cmlf_ros.sim.protocol import get_config
    except ImportError:
        return out
    for shape in SHAPE_CLASSES:
        for h in HEIGHTS:
            for s in range(seeds):
                obj = get_object(f"{shape}_h{round(h * 1000)}_t{s % 5}")
                ep = simulate_episode(obj, get_config((s * 5 + 3) % 16), seed=100 + s, frame_rate_hz=3.0,
                                      duration_scale=0.05)
                rng = np.random.default_rng(s)
                P = np.concatenate([np.asarray(p).reshape(-1, 3) for _, p in ep.clouds]).astype(np.float64)
                P = P[rng.choice(len(P), min(3000, len(P)), replace=False)]
                T = pose_to_matrix(ep.object_pose[0])
                for frac in (0.0, 0.1):
                    Q = P
                    if frac:
                        k = int(round(frac * len(P) / (1 - frac)))
                        c = T[:3, 3]
                        Q = np.r_[P, rng.uniform(c - [0.1, 0.1, h / 2], c + [0.1, 0.1, h / 2 + 0.05], (k, 3))]
                    out.append(("simulator", shape, h, frac, Q, T, s))
    return out


RIG_SEEDS = (5000, 5004, 5005)      # unseen random rigs of bench_rig_shift, camera shift only


def mask_iou_bench(out: str) -> int:
    from cmlf_ros.core.catalog import get_object
    from cmlf_ros.sim.episode import simulate_episode
    from cmlf_ros.sim.protocol import get_config
    from cmlf_ros.core.phases import PHASE_NAMES
    from test_frontend_mask import episode_masks

    info = machine()
    res, per_ep, eps = {}, [], []
    for shape in SHAPE_CLASSES:
        for h, tex, cfg in ((120, 0, 3), (175, 4, 12)):
            ep = simulate_episode(get_object(f"{shape}_h{h}_t{tex}"), get_config(cfg), seed=7, frame_rate_hz=3.0,
                                  duration_scale=1.0)
            eps.append(ep)
            _, _, rows = episode_masks(ep)
            per_ep.append({"object": ep.obj.object_id, "config": cfg,
                           "median_iou": float(np.median([i for _, i in rows]))})
            for p, i in rows:
                for key in (PHASE_NAMES[p], "ALL", shape, "before_grasp" if p <= 1 else "after_grasp"):
                    res.setdefault(key, []).append(i)
    # the same episodes through the cameras of three unseen random rigs (principal point 2-5 px
    # off): the mask as published (registered to the depth image) against the reference, the
    # camera_info's own K (register_max_shift_px 0), before grasp where texture is read
    from dataclasses import replace

    from cmlf_ros.core.visual_observer import VisualObserverConfig
    from cmlf_ros.sim.rig import draw_rig
    from cmlf_ros.sim.rig_apply import apply_rig
    unregistered = replace(VisualObserverConfig(), register_max_shift_px=0)
    for rig_seed in RIG_SEEDS:
        rig = draw_rig(rig_seed, ("camera",))
        for ep in eps:
            shifted = apply_rig(ep, rig, rig_seed)
            for key, cfg in (("rigs_registered", VisualObserverConfig()), ("rigs_camera_info_K", unregistered)):
                _, _, rows = episode_masks(shifted, cfg)
                res.setdefault(key, []).extend(i for p, i in rows if p <= 1)
    summ = {k: {"n": len(v), "median": float(np.median(v)), "p10": float(np.percentile(v, 10)), "min": float(np.min(v))}
            for k, v in res.items()}
    info["loadavg_end"] = os.getloadavg()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).write_text(json.dumps({"benchmark": "mask_iou", "machine": info, "summary": summ, "episodes": per_ep},
                                    indent=1))
    print(f"{'set':20s} {'n':>5s} {'median':>7s} {'p10':>7s} {'min':>7s}")
    for k, v in summ.items():
        print(f"{k:20s} {v['n']:5d} {v['median']:7.3f} {v['p10']:7.3f} {v['min']:7.3f}")
    print(f"wrote {out}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mask-iou", action="store_true", help="mask projector IoU per phase instead (see the doc)")
    ap.add_argument("--seeds", type=int, default=3, help="clouds per (primitive, height, outlier level, source)")
    ap.add_argument("--no-reference", action="store_true", help="skip the unconstrained reference fit")
    ap.add_argument("--ref-seeds", type=int, default=1, help="run the (slow) reference on the first N seeds only")
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "superquadric.json"))
    a = ap.parse_args(argv)
    if a.mask_iou:
        return mask_iou_bench(str(REPO / "bench" / "results" / "mask_iou.json"))
    info = machine()
    data = clouds(a.seeds)
    fit_superquadric(data[0][4], rng=0)  # warm-up (imports, caches)
    rows = []
    surf_cache = {}
    for src, shape, h, frac, P, T, seed in data:
        t, tc = time.perf_counter(), time.process_time()
        f = fit_superquadric(P, table_z=0.0, rng=0)
        ms, cpu_ms = (time.perf_counter() - t) * 1e3, (time.process_time() - tc) * 1e3
        key = (shape, h)
        if key not in surf_cache:
            surf_cache[key] = true_surface(shape, h)
        truth = transform_points(T, surf_cache[key])
        fitted = transform_points(f.T_world_obj, superquadric_surface_points(f, 4000))
        from cmlf_ros.core.catalog import get_object

        he = np.array(get_object(f"{shape}_h{round(h * 1000)}_t0").half_extents())
        row = {"source": src, "shape": shape, "height": h, "outliers": frac, "n_points": int(len(P)),
               "ms": ms, "cpu_ms": cpu_ms, "height_err_mm": abs(f.height - h) * 1e3,
               "trans_err_mm": float(np.linalg.norm(f.centre - T[:3, 3]) * 1e3),
               "dim_err_mm": float(np.max(np.abs(np.sort(f.primitive["a_xy_primitive"]) - np.sort(he[:2]))) * 1e3),
               "chamfer_mm": chamfer(fitted, truth) * 1e3, "class_ok": f.shape_class == shape,
               "class": f.shape_class}
        if not a.no_reference and seed < a.ref_seeds:
            t, tc = time.perf_counter(), time.process_time()
            rf = reference_fit(P)
            row["ref_ms"], row["ref_cpu_ms"] = (time.perf_counter() - t) * 1e3, (time.process_time() - tc) * 1e3
            rh, rc = ref_height(rf)
            row["ref_height_err_mm"] = abs(rh - h) * 1e3
            row["ref_trans_err_mm"] = float(np.linalg.norm(rc - T[:3, 3]) * 1e3)
            row["ref_chamfer_mm"] = chamfer(transform_points(rf.T_world_obj, superquadric_surface_points(rf, 4000)),
                                            truth) * 1e3
        rows.append(row)

    def summary(sel):
        r = [x for x in rows if sel(x)]
        if not r:
            return None
        g = lambda k: np.array([x[k] for x in r if k in x], float)  # noqa: E731
        s = {"n": len(r), "median_ms": float(np.median(g("ms"))), "p95_ms": float(np.percentile(g("ms"), 95)),
             "median_cpu_ms": float(np.median(g("cpu_ms"))), "p95_cpu_ms": float(np.percentile(g("cpu_ms"), 95)),
             "height_err_mm_max": float(g("height_err_mm").max()),
             "height_err_mm_median": float(np.median(g("height_err_mm"))),
             "trans_err_mm_max": float(g("trans_err_mm").max()),
             "trans_err_mm_median": float(np.median(g("trans_err_mm"))),
             "dim_err_mm_max": float(g("dim_err_mm").max()), "chamfer_mm_median": float(np.median(g("chamfer_mm"))),
             "class_acc": float(np.mean(g("class_ok")))}
        if any("ref_ms" in x for x in r):
            s.update({"ref_median_ms": float(np.median(g("ref_ms"))),
                      "ref_median_cpu_ms": float(np.median(g("ref_cpu_ms"))),
                      "ref_p95_ms": float(np.percentile(g("ref_ms"), 95)),
                      "ref_height_err_mm_median": float(np.median(g("ref_height_err_mm"))),
                      "ref_height_err_mm_max": float(g("ref_height_err_mm").max()),
                      "ref_trans_err_mm_median": float(np.median(g("ref_trans_err_mm"))),
                      "ref_trans_err_mm_max": float(g("ref_trans_err_mm").max()),
                      "ref_chamfer_mm_median": float(np.median(g("ref_chamfer_mm")))})
        return s

    result = {"benchmark": "superquadric", "machine": info, "seeds": a.seeds,
              "overall": summary(lambda x: True), "by_source_outliers": {}, "per_primitive": {}}
    for src in ("analytic", "simulator"):
        for frac in (0.0, 0.1):
            s = summary(lambda x, src=src, frac=frac: x["source"] == src and x["outliers"] == frac)
            if s:
                result["by_source_outliers"][f"{src}/{int(frac * 100)}%"] = s
        for shape in SHAPE_CLASSES:
            s = summary(lambda x, src=src, shape=shape: x["source"] == src and x["shape"] == shape)
            if s:
                result["per_primitive"][f"{src}/{shape}"] = s
    result["machine"]["loadavg_end"] = os.getloadavg()
    result["rows"] = rows

    def line(name, s):
        ref = (f" | ref {s['ref_median_ms']:6.1f} ms"
               f"  h {s['ref_height_err_mm_median']:5.1f}/{s['ref_height_err_mm_max']:5.1f}"
               f"  t {s['ref_trans_err_mm_median']:5.1f}/{s['ref_trans_err_mm_max']:5.1f}"
               f"  ch {s['ref_chamfer_mm_median']:4.1f}"
               if "ref_median_ms" in s else "")
        print(f"{name:28s} {s['n']:4d} {s['median_ms']:6.1f} {s['p95_ms']:6.1f} {s['median_cpu_ms']:6.1f}"
              f"  h {s['height_err_mm_median']:4.2f}/{s['height_err_mm_max']:4.2f}"
              f"  t {s['trans_err_mm_median']:4.2f}/{s['trans_err_mm_max']:4.2f}"
              f"  dim {s['dim_err_mm_max']:4.2f}  ch {s['chamfer_mm_median']:4.2f}"
              f"  cls {100 * s['class_acc']:5.1f}%{ref}")

    print(f"machine: {info['cpu']}, {info['cores']} cores, load {info['loadavg_start']}")
    print(f"{'set':28s} {'n':>4s} {'p50ms':>6s} {'p95ms':>6s} {'cpums':>6s}  errors in mm as median/max "
          f"(h height, t translation, dim half-width, ch Chamfer)")
    line("ALL", result["overall"])
    for k, s in result["by_source_outliers"].items():
        line(k, s)
    for k, s in result["per_primitive"].items():
        line(k, s)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(result, indent=1))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
