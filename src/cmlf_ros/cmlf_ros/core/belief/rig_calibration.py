"""A rig's correction of the evidence read-out, fitted from a few labelled episodes of that rig.

What depends on the rig (the sensors' gains and offsets, the camera's response, the depth
scale) shows up in the read-out as a per-property error that repeats from episode to episode.
A calibration learns it from the final-step measurement ``z`` of N labelled episodes (in each
property's target space: log Pa for stiffness, SI otherwise) against the user's labels ``t``:

* N < ``AFFINE_MIN`` labelled episodes: an offset, ``t = z + a``, shrunk towards 0 by ``k``
  pseudo-episodes (``a = sum(t - z) / (N + k)``), and the std becomes that offset's predictive
  std. The trained std covers the rig's error (variance ``v / k``) and the episode's (``v``);
  the corrected reading keeps the episode's and what N episodes leave of the rig's
  (``v / (N + k)``), so the std is scaled by ``sqrt(k (N + k + 1) / ((N + k) (k + 1)))`` and
  the size floor's fraction with it (a property whose error is mostly the episode's keeps its
  std);
* N >= ``AFFINE_MIN``: an affine map ``t = a + b z`` with a ridge pull of ``b`` towards 1, shrunk
  towards the identity by ``N / (N + k)``, and the std rescaled towards the scale that covers
  the leave-one-out errors of the calibration episodes (68 % within 1 std, >= 92 % within
  2 std): its square is shrunk towards 1 by the same ``k`` pseudo-episodes (a few episodes
  whose errors are mostly their own say little about the next episode's), never below
  ``MIN_STD_SCALE``. For the size the floor of its std (a fraction of the size)
  becomes the leave-one-out fraction.

``k`` per property is the ratio of the read-out's error variance within one rig to its variance
between rigs (``EvidenceReadout.rig_shrinkage``, measured by ``fit_belief --rig-groups`` on
training rigs of several episodes each): a property whose error is mostly the rig's (texture
under another camera) is corrected from one episode, one whose error is mostly the episode's
(friction of a grasp that held) barely moves until many episodes agree.

Stored as ``rig_calibration.json`` in a model directory (format ``cmlf-rig-calibration/1``).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

FORMAT = "cmlf-rig-calibration/1"
PROPERTY_NAMES: tuple[str, ...] = ("shape", "size", "visual_texture", "stiffness", "mass", "friction")
AFFINE_MIN = 5           # labelled episodes before the slope is fitted and the std rescaled
SLOPE_PULL = 0.5         # ridge weight per episode of (b - 1)^2, in units of the target's variance
MIN_STD_SCALE = 0.25     # a calibration never claims more than 4x the trained precision
MIN_SIZE_FRACTION = 0.002


@dataclass
class RigCalibration:
    """Per property (PROPERTY_NAMES order) `offset`, `slope`, `std_scale` and labelled `episodes`."""

    offset: np.ndarray = field(default_factory=lambda: np.zeros(6))
    slope: np.ndarray = field(default_factory=lambda: np.ones(6))
    std_scale: np.ndarray = field(default_factory=lambda: np.ones(6))
    episodes: np.ndarray = field(default_factory=lambda: np.zeros(6, np.int64))
    size_std_fraction: float | None = None      # replaces the read-out's floor when set
    meta: dict = field(default_factory=dict)

    def correct(self, j: int, z: float, sig: float) -> tuple[float, float]:
        """Property `j`'s measurement (target space) on this rig."""
        return float(self.offset[j] + self.slope[j] * z), float(sig * self.std_scale[j])

    def correct_rows(self, j: int, z: np.ndarray, sig: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.offset[j] + self.slope[j] * z, sig * self.std_scale[j]

    # ---------------------------------------------------------------- fitting
    @classmethod
    def fit(cls, z: np.ndarray, sig: np.ndarray, truth: np.ndarray, size: np.ndarray | None = None,
            shrinkage: np.ndarray | None = None, size_std_fraction: float | None = None,
            **meta) -> "RigCalibration":
        """`z`, `sig` (N, 6) the uncalibrated final-step measurement and its std in target space,
        `truth` (N, 6) the labels in target space (NaN = not labelled), `size` (N,) the
        measured size (m) for the size floor, `shrinkage` (6,) the pseudo-episodes ``k`` (default
        1), `size_std_fraction` the read-out's size floor (scaled with N < ``AFFINE_MIN``).
        Properties without labels stay uncorrected."""
        cal = cls(meta=dict(meta))
        k_all = np.ones(6) if shrinkage is None else np.asarray(shrinkage, float)
        for j in range(1, 6):
            ok = np.isfinite(truth[:, j]) & np.isfinite(z[:, j]) & np.isfinite(sig[:, j])
            n = int(ok.sum())
            cal.episodes[j] = n
            if n == 0:
                continue
            zj, tj, sj, k = z[ok, j], truth[ok, j], sig[ok, j], float(k_all[j])
            if n < AFFINE_MIN:
                cal.offset[j] = float((tj - zj).sum() / (n + k))
                scale = offset_std_scale(n, k)
                cal.std_scale[j] = scale
                if j == 1 and size_std_fraction is not None:
                    cal.size_std_fraction = float(max(size_std_fraction * scale, MIN_SIZE_FRACTION))
                continue
            a, b = _affine(zj, tj, k)
            loo = np.array([tj[i] - _predict(_affine(np.delete(zj, i), np.delete(tj, i), k), zj[i])
                            for i in range(n)])
            cal.offset[j], cal.slope[j] = a, b
            q68, q92 = np.quantile(np.abs(loo) / np.maximum(sj, 1e-12), (0.6827, 0.92))
            loo_scale = max(q68, q92 / 2.0)
            shrunk = math.sqrt((n * loo_scale ** 2 + k) / (n + k))
            cal.std_scale[j] = float(np.clip(shrunk, MIN_STD_SCALE, 4.0))
            if j == 1 and size is not None:
                frac = np.abs(loo) / np.maximum(np.asarray(size, float)[ok], 1e-6)
                q68, q92 = np.quantile(frac, (0.6827, 0.92))
                cal.size_std_fraction = float(max(q68, q92 / 2.0, MIN_SIZE_FRACTION))
        return cal

    # ---------------------------------------------------------------- files
    def to_json(self) -> dict:
        props = {name: {"offset": float(self.offset[j]), "slope": float(self.slope[j]),
                        "std_scale": float(self.std_scale[j]), "episodes": int(self.episodes[j])}
                 for j, name in enumerate(PROPERTY_NAMES) if j > 0}
        return {"format": FORMAT, "properties": props, "size_std_fraction": self.size_std_fraction, **self.meta}

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> "RigCalibration":
        """ValueError naming the file and the field when it is not a rig calibration."""
        try:
            d = json.loads(Path(path).read_text())
        except (OSError, ValueError) as e:
            raise ValueError(f"rig calibration {path}: not readable JSON ({e})") from None
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            found = d.get("format") if isinstance(d, dict) else None
            raise ValueError(f"rig calibration {path}: field 'format' is {found!r}, expected {FORMAT!r}")
        cal = cls(meta={k: v for k, v in d.items() if k not in ("format", "properties", "size_std_fraction")})
        props = d.get("properties", {})
        for j, name in enumerate(PROPERTY_NAMES):
            if j == 0 or name not in props:
                continue
            p = props[name]
            try:
                vals = [float(p[k]) for k in ("offset", "slope", "std_scale")]
            except (KeyError, TypeError, ValueError):
                raise ValueError(f"rig calibration {path}: properties.{name} needs numeric offset, slope and "
                                 f"std_scale") from None
            if not all(math.isfinite(v) for v in vals) or vals[2] <= 0:
                raise ValueError(f"rig calibration {path}: properties.{name} must be finite with std_scale > 0")
            cal.offset[j], cal.slope[j], cal.std_scale[j] = vals
            cal.episodes[j] = int(p.get("episodes", 0))
        f = d.get("size_std_fraction")
        cal.size_std_fraction = None if f is None else float(f)
        return cal


def offset_std_scale(n: int, k: float) -> float:
    """The std's scale after an offset learnt from `n` episodes with `k` pseudo-episodes: the
    predictive std of rig error + episode error over the trained (rig + episode) std."""
    k = max(float(k), 1e-9)
    return float(max(math.sqrt(k * (n + k + 1.0) / ((n + k) * (k + 1.0))), MIN_STD_SCALE))


def _affine(z: np.ndarray, t: np.ndarray, k: float) -> tuple[float, float]:
    """Least squares ``t = a + b z`` with ``SLOPE_PULL * n * var(z) * (b - 1)^2`` added, then the
    correction shrunk towards the identity by ``n / (n + k)``."""
    n = z.size
    zm, tm = z.mean(), t.mean()
    dz, dt = z - zm, t - tm
    lam = SLOPE_PULL * n * max(float(np.var(z)), 1e-12)
    b = float((dz @ dt + lam) / (dz @ dz + lam))
    a = float(tm - b * zm)
    w = n / (n + k)                  # w * (a + b z) + (1 - w) * z
    return w * a, 1.0 + w * (b - 1.0)


def _predict(ab: tuple[float, float], z: float) -> float:
    return ab[0] + ab[1] * z
