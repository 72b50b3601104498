"""On-disk dataset of pre-processed episodes (memory-mapped .npy) and its torch Dataset.

Directory layout (all arrays have the episode as first axis, T = 99 steps):

    vision.npy    (N, T, 2, 128, 128) uint8    gray*255, depth[m]*255 (depth clipped to [0,1] m)
    tactile.npy   (N, T, 80, 80)      float16  SI units (N, N*m) as the restructurer publishes
    action.npy    (N, T, 3)           float32  a_t = (d, v_z, v_beta), the action at or before t_k
    mask_v.npy    (N, T)              bool     visual observation valid
    mask_t.npy    (N, T)              bool     tactile window present
    phase.npy     (N, T)              uint8    InteractionAction phase at or before t_k
    vis_ref.npy   (N, T, 2)           float32  scene reference grays [table, background] (NaN: none)
    sq.npy        (N, 7)              float64  superquadric [a1, a2, a3, eps1, eps2, rmse, class] (NaN: no fit)
    props.npy     (N, 6)              float64  ground-truth properties, SI
    props_norm.npy(N, 6)              float64  normalised to [0,1] with the catalog ranges
    obj_index.npy (N,)                int64    object index: 0..80 catalogue, 81+ decorrelated / bag objects
    config_id.npy, repetition.npy, seed.npy (N,) int64
    split.npy     (N,)                uint8    0 train, 1 val, 2 test, 3 surprise
    meta.json     property names/units/ranges, normalisation (training split only), build info

Normalisation statistics come from the training split only and are copied into every
model trained on the dataset (the model normalises internally; nodes publish SI).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

SPLITS = ("train", "val", "test", "surprise")
VIS_SCALE = 255.0
T_STEPS = 99


class DatasetError(RuntimeError):
    pass


def vision_to_uint8(vis: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(np.asarray(vis, np.float32) * VIS_SCALE), 0, 255).astype(np.uint8)


def vision_from_uint8(v: np.ndarray) -> np.ndarray:
    return np.asarray(v, np.float32) / VIS_SCALE


def assign_splits(n_trials: int, seed: int = 0, frac=(0.8, 0.1, 0.1)) -> np.ndarray:
    """Random split by trial (episode = object x config x repetition): 0 train, 1 val, 2 test."""
    rng = np.random.default_rng(seed)
    perm = rng.permutation(n_trials)
    n_val = max(1, int(round(frac[1] * n_trials))) if n_trials >= 3 else 0
    n_test = max(1, int(round(frac[2] * n_trials))) if n_trials >= 3 else 0
    split = np.zeros(n_trials, np.uint8)
    split[perm[:n_val]] = 1
    split[perm[n_val:n_val + n_test]] = 2
    return split


def compute_normalisation(vision, tactile, mask_v, mask_t, train_idx) -> dict[str, list[float]]:
    """Per-channel min/max over the observed training frames (vision per image channel,
    touch per column = channel), in SI units."""
    C = vision.shape[2]
    vmin = np.full(C, np.inf)
    vmax = np.full(C, -np.inf)
    tmin = np.full(tactile.shape[-1], np.inf)
    tmax = np.full(tactile.shape[-1], -np.inf)
    for i in train_idx:
        mv, mt = np.asarray(mask_v[i]), np.asarray(mask_t[i])
        if mv.any():
            v = vision_from_uint8(vision[i][mv])                     # (t, C, H, W)
            vmin = np.minimum(vmin, v.min(axis=(0, 2, 3)))
            vmax = np.maximum(vmax, v.max(axis=(0, 2, 3)))
        if mt.any():
            t = np.asarray(tactile[i][mt], np.float32)                # (t, 80, 80)
            tmin = np.minimum(tmin, t.min(axis=(0, 1)))
            tmax = np.maximum(tmax, t.max(axis=(0, 1)))
    for a, fill in ((vmin, 0.0), (vmax, 1.0), (tmin, 0.0), (tmax, 1.0)):
        a[~np.isfinite(a)] = fill
    return {"visual_min": vmin.tolist(), "visual_max": vmax.tolist(),
            "tactile_min": tmin.tolist(), "tactile_max": tmax.tolist()}


class DatasetWriter:
    """Create the memory-mapped arrays for N episodes and fill them one episode at a time."""

    def __init__(self, out: str | Path, n: int, t: int = T_STEPS, vis_shape=(2, 128, 128), tac_shape=(80, 80)):
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        mm = lambda name, shape, dt: np.lib.format.open_memmap(self.out / name, mode="w+", dtype=dt, shape=shape)  # noqa
        self.arr = {
            "vision": mm("vision.npy", (n, t, *vis_shape), np.uint8),
            "tactile": mm("tactile.npy", (n, t, *tac_shape), np.float16),
            "action": mm("action.npy", (n, t, 3), np.float32),
            "mask_v": mm("mask_v.npy", (n, t), np.bool_),
            "mask_t": mm("mask_t.npy", (n, t), np.bool_),
        }
        self.small = {k: np.zeros(s, d) for k, s, d in (
            ("props", (n, 6), np.float64), ("props_norm", (n, 6), np.float64), ("obj_index", (n,), np.int64),
            ("config_id", (n,), np.int64), ("repetition", (n,), np.int64), ("seed", (n,), np.int64),
            ("split", (n,), np.uint8), ("phase", (n, t), np.uint8), ("sq", (n, 7), np.float64),
            ("vis_ref", (n, t, 2), np.float32))}
        self.small["sq"][:] = np.nan
        self.small["vis_ref"][:] = np.nan
        self.n, self.t = n, t

    def put(self, i: int, rec: dict[str, Any]) -> None:
        T = self.t
        vis = np.asarray(rec["vision"], np.float32)
        k = min(T, vis.shape[0])
        self.arr["vision"][i, :k] = vision_to_uint8(vis[:k])
        self.arr["tactile"][i, :k] = np.asarray(rec["tactile"][:k], np.float16)
        self.arr["action"][i, :k] = rec["action"][:k]
        self.arr["mask_v"][i, :k] = rec["mask_v"][:k]
        self.arr["mask_t"][i, :k] = rec["mask_t"][:k]
        if k < T:  # shorter episode: pad with missing steps, last action held
            self.arr["action"][i, k:] = rec["action"][k - 1]
        for key in ("props", "props_norm", "obj_index", "config_id", "repetition", "seed", "split"):
            self.small[key][i] = rec[key]
        # the belief's evidence; records without it (no phase / no superquadric) keep IDLE / NaN
        if "sq" in rec:
            self.small["sq"][i] = rec["sq"]
        if "vis_ref" in rec:
            self.small["vis_ref"][i, :k] = rec["vis_ref"][:k]
        if "phase" in rec:
            self.small["phase"][i, :k] = rec["phase"][:k]
            if k < T:
                self.small["phase"][i, k:] = rec["phase"][k - 1]

    def finish(self, meta: dict[str, Any]) -> dict[str, Any]:
        for a in self.arr.values():
            a.flush()
        for k, v in self.small.items():
            np.save(self.out / f"{k}.npy", v)
        train_idx = np.flatnonzero(self.small["split"] == 0)
        meta = dict(meta)
        meta["normalisation"] = compute_normalisation(self.arr["vision"], self.arr["tactile"], self.arr["mask_v"],
                                                      self.arr["mask_t"], train_idx)
        meta["num_episodes"] = int(self.n)
        meta["steps"] = int(self.t)
        meta["split_counts"] = {s: int((self.small["split"] == j).sum()) for j, s in enumerate(SPLITS)}
        meta["format"] = "cmlf-dataset/1"
        (self.out / "meta.json").write_text(json.dumps(meta, indent=2))
        return meta


@dataclass
class EpisodeStore:
    """Read-only, memory-mapped view of a dataset directory."""
    root: Path
    meta: dict[str, Any]
    arr: dict[str, np.ndarray]

    @classmethod
    def open(cls, root: str | Path) -> "EpisodeStore":
        root = Path(root)
        mf = root / "meta.json"
        if not mf.is_file():
            raise DatasetError(f"dataset meta not found: {mf}")
        try:
            meta = json.loads(mf.read_text())
        except json.JSONDecodeError as e:
            raise DatasetError(f"dataset meta {mf} is not valid JSON: {e}") from None
        arr = {}
        for k in ("vision", "tactile", "action", "mask_v", "mask_t"):
            f = root / f"{k}.npy"
            if not f.is_file():
                raise DatasetError(f"dataset array missing: {f}")
            arr[k] = np.load(f, mmap_mode="r", allow_pickle=False)
        for k in ("props", "props_norm", "obj_index", "config_id", "repetition", "seed", "split"):
            arr[k] = np.load(root / f"{k}.npy", allow_pickle=False)
        for k in ("phase", "sq", "vis_ref"):   # the belief's evidence; datasets built before it lack them
            if (root / f"{k}.npy").is_file():
                arr[k] = np.load(root / f"{k}.npy", allow_pickle=False)
        return cls(root, meta, arr)

    def indices(self, split: str) -> np.ndarray:
        return np.flatnonzero(self.arr["split"] == SPLITS.index(split))

    def episode(self, i: int) -> dict[str, np.ndarray]:
        a = self.arr
        return {"vision": vision_from_uint8(a["vision"][i]), "tactile": np.asarray(a["tactile"][i], np.float32),
                "action": np.asarray(a["action"][i]), "mask_v": np.asarray(a["mask_v"][i]),
                "mask_t": np.asarray(a["mask_t"][i]), "obj_index": int(a["obj_index"][i]),
                "vis_ref": (np.asarray(a["vis_ref"][i]) if "vis_ref" in a
                            else np.full((a["mask_v"].shape[1], 2), np.nan, np.float32)),
                "props_norm": a["props_norm"][i]}

    @property
    def normalisation(self) -> dict[str, list[float]]:
        return self.meta["normalisation"]


@torch.no_grad()
def prepare_episodes(model, store: EpisodeStore, idx, chunk: int = 33, dtype=torch.float16):
    """Pooled, normalised encoder inputs for episodes ``idx`` computed with the model's own
    ``prepare`` (exactly what the online filter does to SI inputs), cached in RAM."""
    vis_l, tac_l = [], []
    for i in idx:
        e = store.episode(int(i))
        v = torch.from_numpy(e["vision"])
        t = torch.from_numpy(e["tactile"])
        vp, tp = [], []
        for s in range(0, v.shape[0], chunk):
            a, b = model.prepare(v[s:s + chunk], t[s:s + chunk])
            vp.append(a)
            tp.append(b)
        vis_l.append(torch.cat(vp).to(dtype))
        tac_l.append(torch.cat(tp).to(dtype))
    return torch.stack(vis_l), torch.stack(tac_l)


class PreparedEpisodes(torch.utils.data.Dataset):
    """In-RAM prepared episodes (see prepare_episodes) for training."""

    def __init__(self, model, store: EpisodeStore, idx):
        self.idx = np.asarray(idx)
        self.vis, self.tac = prepare_episodes(model, store, self.idx)
        a = store.arr
        self.action = torch.from_numpy(np.asarray(a["action"][self.idx], np.float32))
        self.mask_v = torch.from_numpy(np.asarray(a["mask_v"][self.idx]))
        self.mask_t = torch.from_numpy(np.asarray(a["mask_t"][self.idx]))
        self.obj = torch.from_numpy(np.asarray(a["obj_index"][self.idx], np.int64))

    def __len__(self) -> int:
        return len(self.idx)

    def __getitem__(self, j: int):
        return self.vis[j], self.tac[j], self.action[j], self.mask_v[j], self.mask_t[j], self.obj[j]


def collate(batch):
    v, t, a, mv, mt, o = zip(*batch)
    return (torch.stack(v).float(), torch.stack(t).float(), torch.stack(a), torch.stack(mv), torch.stack(mt),
            torch.stack(o))
