"""Property alignment: RBF kernel ridge regression latent -> six properties, and the
unscented transform of a latent Gaussian through it (paper Methods, "Classification,
regression techniques"; DESIGN.md section 7).

Targets are the properties normalised to [0, 1] with the catalog ranges; outputs are
converted back to SI units with the same ranges. Like the paper, the regressors are
grouped: for the separate-latent variants the visual y^V (first half of the feature
vector) predicts the extrinsic properties (shape, size, visual texture) and the tactile
y^T (second half) the intrinsic ones (stiffness, mass, friction); the shared-latent
variants use the whole vector for all six.

Arrays are stored in a plain .npz (no pickles).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

PROPERTY_NAMES_DEFAULT = ("shape", "size", "visual_texture", "stiffness", "mass", "friction")


class AlignmentError(ValueError):
    pass


def rbf_kernel(a: np.ndarray, b: np.ndarray, gamma: float) -> np.ndarray:
    """exp(-gamma |a_i - b_j|^2), float64. Computed with torch, which honours torch.set_num_threads
    (numpy's OpenBLAS spins up all cores for this small product: 16 ms instead of 0.7 ms on a busy machine)."""
    import torch
    ta = torch.from_numpy(np.ascontiguousarray(a, np.float64))
    tb = torch.from_numpy(np.ascontiguousarray(b, np.float64))
    d2 = (ta * ta).sum(1)[:, None] + (tb * tb).sum(1)[None, :] - 2.0 * ta @ tb.T
    return torch.exp((-gamma * torch.clamp(d2, min=0.0)).float()).double().numpy()  # float32 exp: 2-3x faster


def diagonal_sigma_points(sp, mean: np.ndarray, var: np.ndarray) -> np.ndarray:
    """filterpy ``sp.sigma_points(mean, diag(var))`` without the Cholesky / Python loop: for a
    diagonal covariance the scaled square root is diag(sqrt((n + lambda) var)), so the points are
    [mean, mean + U_k, mean - U_k] in filterpy's order (equality is tested)."""
    n = mean.shape[0]
    U = np.diag(np.sqrt(sp.alpha ** 2 * (n + sp.kappa) * np.maximum(var, 0.0)))   # n + lambda = alpha^2 (n + kappa)
    return np.vstack([mean[None], mean[None] + U, mean[None] - U])


class _KRR:
    """Kernel ridge on standardised inputs; gamma = 1 / median squared distance."""

    def __init__(self, x_train, alpha, gamma, x_mean, x_std, y_mean):
        self.x_train, self.alpha, self.gamma = x_train, alpha, float(gamma)
        self.x_mean, self.x_std, self.y_mean = x_mean, x_std, y_mean

    @classmethod
    def fit(cls, x: np.ndarray, y: np.ndarray, reg: float | None = None, rng=None) -> "_KRR":
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        x_mean, x_std = x.mean(0), x.std(0) + 1e-6
        xs = (x - x_mean) / x_std
        sub = xs if len(xs) <= 500 else xs[np.random.default_rng(0).choice(len(xs), 500, replace=False)]
        d2 = ((sub[:, None, :] - sub[None, :, :]) ** 2).sum(-1)
        med = float(np.median(d2[d2 > 0])) if np.any(d2 > 0) else 1.0
        gamma = 1.0 / med
        y_mean = y.mean(0)
        K = rbf_kernel(xs, xs, gamma)
        regs = [reg] if reg is not None else [1e-3, 1e-2, 1e-1, 1.0]
        if len(regs) > 1 and len(xs) >= 20:
            # hold-out choice of the ridge strength (every 5th sample)
            val = np.arange(len(xs)) % 5 == 0
            tr = ~val
            best, best_err = regs[0], np.inf
            for r in regs:
                a = np.linalg.solve(K[np.ix_(tr, tr)] + r * np.eye(tr.sum()), y[tr] - y_mean)
                err = float(((K[np.ix_(val, tr)] @ a + y_mean - y[val]) ** 2).mean())
                if err < best_err:
                    best, best_err = r, err
            regs = [best]
        alpha = np.linalg.solve(K + regs[0] * np.eye(len(xs)), y - y_mean)
        return cls(xs, alpha, gamma, x_mean, x_std, y_mean)

    def predict(self, x: np.ndarray) -> np.ndarray:
        import torch
        xs = (np.asarray(x, np.float64) - self.x_mean) / self.x_std
        K = torch.from_numpy(rbf_kernel(xs, self.x_train, self.gamma))
        return (K @ torch.from_numpy(np.ascontiguousarray(self.alpha, np.float64))).numpy() + self.y_mean


class PropertyAlignment:
    def __init__(self, groups: list[tuple[np.ndarray, np.ndarray]], models: list[_KRR],
                 ranges: np.ndarray, names=PROPERTY_NAMES_DEFAULT, units=("",) * 6):
        self.groups = [(np.asarray(f, np.int64), np.asarray(p, np.int64)) for f, p in groups]
        self.models = models
        self.ranges = np.asarray(ranges, np.float64)        # (6, 2) lo, hi in SI
        self.names, self.units = tuple(names), tuple(units)
        self.feature_dim = int(max(int(f.max()) for f, _ in self.groups) + 1)

    # ------------------------------------------------------------- fit / predict
    @staticmethod
    def default_groups(feature_dim: int, separate: bool) -> list[tuple[np.ndarray, np.ndarray]]:
        if separate:
            h = feature_dim // 2
            return [(np.arange(h), np.array([0, 1, 2])), (np.arange(h, feature_dim), np.array([3, 4, 5]))]
        return [(np.arange(feature_dim), np.arange(6))]

    @classmethod
    def fit(cls, features: np.ndarray, props_norm: np.ndarray, ranges, separate: bool,
            names=PROPERTY_NAMES_DEFAULT, units=("",) * 6, reg: float | None = None,
            max_points: int = 1200, seed: int = 0) -> "PropertyAlignment":
        """features (n, D) latent means; props_norm (n, 6) in [0, 1]. At most `max_points`
        (random, seeded) support points are kept, which bounds the per-step UT cost."""
        features = np.asarray(features, np.float64)
        props_norm = np.asarray(props_norm, np.float64)
        if len(features) > max_points and len(props_norm) == len(features):
            sel = np.sort(np.random.default_rng(seed).choice(len(features), max_points, replace=False))
            features, props_norm = features[sel], props_norm[sel]
        if features.ndim != 2 or props_norm.shape != (features.shape[0], 6):
            raise AlignmentError(f"alignment fit: features {features.shape} / properties {props_norm.shape} mismatch")
        if not (np.isfinite(features).all() and np.isfinite(props_norm).all()):
            raise AlignmentError("alignment fit: non-finite features or properties")
        groups = cls.default_groups(features.shape[1], separate)
        models = [_KRR.fit(features[:, f], props_norm[:, p], reg) for f, p in groups]
        return cls(groups, models, ranges, names, units)

    def predict_norm(self, features: np.ndarray) -> np.ndarray:
        """(n, D) latent means -> (n, 6) normalised property predictions."""
        x = np.atleast_2d(np.asarray(features, np.float64))
        if x.shape[1] != self.feature_dim:
            raise AlignmentError(f"alignment expects latent dim {self.feature_dim}, got {x.shape[1]}")
        out = np.zeros((x.shape[0], 6))
        for (f, p), m in zip(self.groups, self.models):
            out[:, p] = m.predict(x[:, f])
        return out

    def to_si(self, norm: np.ndarray) -> np.ndarray:
        lo, hi = self.ranges[:, 0], self.ranges[:, 1]
        return lo + np.asarray(norm) * (hi - lo)

    def predict_properties_norm(self, latent_mean, latent_var) -> tuple[np.ndarray, np.ndarray]:
        """Unscented transform (filterpy Merwe sigma points, alpha=1, beta=0, kappa=0: 2n
        points at mean +- sqrt(n var), equal positive weights) -> normalised mean, std (6,)."""
        from filterpy.kalman import MerweScaledSigmaPoints
        mu = np.asarray(latent_mean, np.float64).reshape(-1)
        var = np.asarray(latent_var, np.float64).reshape(-1)
        if mu.shape != (self.feature_dim,) or var.shape != (self.feature_dim,):
            raise AlignmentError(f"predict_properties: expected latent mean/var of shape ({self.feature_dim},), "
                                 f"got {mu.shape} / {var.shape}")
        if not (np.isfinite(mu).all() and np.isfinite(var).all()) or (var < 0).any():
            raise AlignmentError("predict_properties: latent mean/var must be finite and var >= 0")
        mean = np.zeros(6)
        std = np.zeros(6)
        if not hasattr(self, "_sp"):
            self._sp = {}
        for (f, p), m in zip(self.groups, self.models):
            n = len(f)
            if n not in self._sp:
                self._sp[n] = MerweScaledSigmaPoints(n, alpha=1.0, beta=0.0, kappa=0.0)
            sp = self._sp[n]
            pts = diagonal_sigma_points(sp, mu[f], var[f])
            ys = m.predict(pts)                                   # (2n+1, k)
            ym = sp.Wm @ ys
            d = ys - ym
            yv = np.maximum((sp.Wc[:, None] * d * d).sum(0), 0.0)
            mean[p], std[p] = ym, np.sqrt(yv)
        return mean, std

    def predict_properties(self, latent_mean, latent_var) -> tuple[np.ndarray, np.ndarray]:
        """Latent Gaussian (D,), (D,) -> property mean (6,), std (6,) in SI units."""
        mean_n, std_n = self.predict_properties_norm(latent_mean, latent_var)
        span = self.ranges[:, 1] - self.ranges[:, 0]
        return self.to_si(mean_n), std_n * span

    # ------------------------------------------------------------- I/O
    def save(self, path: str | Path) -> None:
        arrs: dict[str, np.ndarray] = {
            "ranges": self.ranges, "names": np.array(self.names), "units": np.array(self.units),
            "num_groups": np.array(len(self.groups)),
        }
        for i, ((f, p), m) in enumerate(zip(self.groups, self.models)):
            arrs.update({f"g{i}_features": f, f"g{i}_props": p, f"g{i}_x_train": m.x_train,
                         f"g{i}_alpha": m.alpha, f"g{i}_gamma": np.array(m.gamma), f"g{i}_x_mean": m.x_mean,
                         f"g{i}_x_std": m.x_std, f"g{i}_y_mean": m.y_mean})
        np.savez(path, **arrs)

    @classmethod
    def load(cls, path: str | Path) -> "PropertyAlignment":
        path = Path(path)
        if not path.is_file():
            raise AlignmentError(f"alignment file not found: {path}")
        try:
            with np.load(path, allow_pickle=False) as z:
                d = {k: z[k] for k in z.files}
            groups, models = [], []
            for i in range(int(d["num_groups"])):
                groups.append((d[f"g{i}_features"], d[f"g{i}_props"]))
                models.append(_KRR(d[f"g{i}_x_train"], d[f"g{i}_alpha"], float(d[f"g{i}_gamma"]),
                                   d[f"g{i}_x_mean"], d[f"g{i}_x_std"], d[f"g{i}_y_mean"]))
            al = cls(groups, models, d["ranges"], [str(s) for s in d["names"]], [str(s) for s in d["units"]])
        except AlignmentError:
            raise
        except Exception as e:  # zip/npz/key errors: corrupt or incomplete file
            raise AlignmentError(f"alignment file {path} is corrupt or incomplete: {type(e).__name__}: {e}") from None
        if al.ranges.shape != (6, 2):
            raise AlignmentError(f"alignment file {path}: field 'ranges' must be (6, 2), got {al.ranges.shape}")
        for (f, p), m in zip(al.groups, al.models):
            if m.x_train.shape[1] != len(f) or m.alpha.shape != (m.x_train.shape[0], len(p)):
                raise AlignmentError(f"alignment file {path}: inconsistent array shapes")
        return al
