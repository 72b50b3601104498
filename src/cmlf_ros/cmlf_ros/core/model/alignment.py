"""Property alignment: RBF kernel ridge regression latent -> six properties, and the
unscented transform of a latent Gaussian through it (paper Methods, "Classification,
regression techniques"; DESIGN.md section 7).

Targets are the properties normalised to [0, 1] with the catalog ranges; outputs are
converted back to SI units with the same ranges. Two groupings of the regressors:

* ``"modality"`` (the paper): for the separate-latent variants the visual half of the
  feature vector predicts the extrinsic properties (shape, size, visual texture) and the
  tactile half the intrinsic ones (stiffness, mass, friction);
* ``"all"``: the whole feature vector predicts all six (always the case for the
  shared-latent variants).

Training pairs are the latent of every step of a training episode with that episode's
properties (:func:`step_training_set`), not only the final step: the belief is read at
every step, and a regressor fit on final-step latents only is queried outside its
support at all earlier steps, where an RBF regressor returns its training mean with zero
spread.

Two ways to turn a latent Gaussian into a property mean and std (``uncertainty``):

* ``"ut"`` (the paper): the unscented transform of the latent Gaussian through the regressor;
* ``"calibrated"``: mean = the regressor at the latent mean, std = the regressor's RMS error at
  that step index on held-out episodes (``residual_std``, (T, 6), normalised units). Chosen when
  the latent variances are far wider than the spread of latent means the regressor was fit on:
  then every sigma point lies outside the regressor's support, the UT returns the training mean
  with ~0 std, and the belief is confidently wrong. The calibrated std shrinks with the step
  index exactly as much as the held-out error does.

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


def step_training_set(feats: np.ndarray, props_norm: np.ndarray, last_steps: int = 0
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Per-step regression pairs: feats (N, T, D) latent means, props_norm (N, 6) ->
    X (N*T', D), Y (N*T', 6), with T' = T (last_steps = 0) or the final `last_steps` steps."""
    feats = np.asarray(feats)
    if feats.ndim != 3 or len(props_norm) != len(feats):
        raise AlignmentError(f"alignment training set: features {feats.shape} / properties "
                             f"{np.shape(props_norm)}: expected (N, T, D) / (N, 6)")
    f = feats[:, -last_steps:] if last_steps > 0 else feats
    return f.reshape(-1, f.shape[-1]), np.repeat(np.asarray(props_norm), f.shape[1], axis=0)


GROUPINGS = ("modality", "all")


def residual_std_per_step(pred_norm: np.ndarray, truth_norm: np.ndarray, smooth: int = 5,
                          floor: float = 1e-3) -> np.ndarray:
    """Held-out RMS error per step: pred (N, T, 6), truth (N, 6) -> (T, 6), normalised units,
    smoothed over `smooth` steps (centred moving average) and floored at `floor`."""
    e2 = ((np.asarray(pred_norm) - np.asarray(truth_norm)[:, None, :]) ** 2).mean(0)   # (T, 6)
    if smooth > 1 and e2.shape[0] >= smooth:
        k = np.ones(smooth) / smooth
        pad = np.pad(e2, ((smooth // 2, smooth - 1 - smooth // 2), (0, 0)), mode="edge")
        e2 = np.stack([np.convolve(pad[:, j], k, mode="valid") for j in range(e2.shape[1])], 1)
    return np.maximum(np.sqrt(e2), floor)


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
        """(n, d) latent means -> (n, k) predictions. The support set, its squared norms and the
        weights are kept as tensors after the first call (the filter calls this every step).

        The kernel is evaluated in float32 and the weighted sum accumulated in float64. The dual
        weights are large and of both signs (small ridge): a float32 *sum* loses up to 4e-3 of the
        property range, a float32 *kernel* at most 6e-5 for the shipped models (200 support points
        per model perturbed by N(0, 0.3^2) in standardised units, against float64: w-cm 9e-6,
        wo-cm 6e-5, joint 1.4e-5). The float32 support set (3000 x 64) is 0.77 MB
        instead of 1.5 MB, and float32 exp() is cheaper; inside the filter loop this alone took
        the read-out from 0.26 to 0.24 ms per step (the rest of the saving is call overhead).
        Node and offline inference share this path, so they agree."""
        import torch
        if getattr(self, "_cache", None) is None:
            xt = torch.from_numpy(np.ascontiguousarray(self.x_train, np.float64))
            # -gamma |x - x_i|^2 = 2 gamma (x.x_i - |x|^2 / 2) - gamma |x_i|^2: one addmm per call, with
            # a row of ones under the support set that carries the query's own -|x|^2 / 2
            self._cache = (torch.cat([xt.T, torch.ones(1, len(xt), dtype=xt.dtype)]).contiguous().float(),
                           (-self.gamma * (xt * xt).sum(1)).float(),
                           torch.from_numpy(np.ascontiguousarray(self.alpha, np.float64)),
                           np.asarray(self.x_mean, np.float64), 1.0 / np.asarray(self.x_std, np.float64))
        xtT, bias, alpha, x_mean, inv_std = self._cache
        xs = (np.asarray(x, np.float64) - x_mean) * inv_std                     # (n, d) standardised
        xa = np.empty((xs.shape[0], xs.shape[1] + 1), np.float32)
        xa[:, :-1] = xs
        xa[:, -1] = -0.5 * (xs * xs).sum(1)
        arg = torch.addmm(bias, torch.from_numpy(xa), xtT, alpha=2.0 * self.gamma)
        # clamp: rounding can make a squared distance negative; -80 keeps exp() out of float32's
        # subnormal range (slow on x86), which far-off latents would otherwise hit (weight < 2e-35)
        K = arg.clamp_(-80.0, 0.0).exp_()
        return (K.double() @ alpha).numpy() + self.y_mean


class PropertyAlignment:
    def __init__(self, groups: list[tuple[np.ndarray, np.ndarray]], models: list[_KRR],
                 ranges: np.ndarray, names=PROPERTY_NAMES_DEFAULT, units=("",) * 6,
                 residual_std: np.ndarray | None = None):
        self.groups = [(np.asarray(f, np.int64), np.asarray(p, np.int64)) for f, p in groups]
        self.models = models
        self.ranges = np.asarray(ranges, np.float64)        # (6, 2) lo, hi in SI
        self.names, self.units = tuple(names), tuple(units)
        self.feature_dim = int(max(int(f.max()) for f, _ in self.groups) + 1)
        # contiguous feature groups (all shipped groupings) index with a slice: a view, no copy
        self._feature_index = [slice(int(f[0]), int(f[-1]) + 1) if np.array_equal(f, np.arange(f[0], f[-1] + 1))
                               else f for f, _ in self.groups]
        self._span = self.ranges[:, 1] - self.ranges[:, 0]
        self.residual_std: np.ndarray | None = None
        if residual_std is not None:
            self.set_calibration(residual_std)

    @property
    def uncertainty(self) -> str:
        return "ut" if self.residual_std is None else "calibrated"

    def set_calibration(self, residual_std: np.ndarray | None) -> None:
        """Switch to calibrated uncertainty with a (T, 6) held-out RMS error per step (normalised
        units; see :func:`residual_std_per_step`), or back to the UT with None."""
        if residual_std is None:
            self.residual_std = None
            return
        r = np.asarray(residual_std, np.float64)
        if r.ndim != 2 or r.shape[1] != 6 or len(r) == 0 or not np.isfinite(r).all() or (r <= 0).any():
            raise AlignmentError(f"alignment residual_std must be a finite positive (T, 6) array, got shape {r.shape}")
        self.residual_std = r

    def calibrated_std(self, steps) -> np.ndarray:
        """Held-out RMS error (normalised units) at step index `steps` (an int -> (6,), or an
        array of ints -> (..., 6)); steps past the calibrated horizon use its last row, None
        uses step 0 (the widest). Only for ``calibrated`` alignments."""
        if self.residual_std is None:
            raise AlignmentError("calibrated_std: this alignment has no calibration (uncertainty 'ut')")
        last = len(self.residual_std) - 1
        if steps is None or isinstance(steps, (int, np.integer)):   # the per-step call: no array ops
            return self.residual_std[min(max(int(steps or 0), 0), last)].copy()
        return self.residual_std[np.clip(np.asarray(steps, np.int64), 0, last)].copy()

    @property
    def grouping(self) -> str:
        return "all" if len(self.groups) == 1 else "modality"

    # ------------------------------------------------------------- fit / predict
    @staticmethod
    def default_groups(feature_dim: int, separate: bool, grouping: str = "modality"
                       ) -> list[tuple[np.ndarray, np.ndarray]]:
        if grouping not in GROUPINGS:
            raise AlignmentError(f"alignment grouping {grouping!r} is not one of {GROUPINGS}")
        if separate and grouping == "modality":
            h = feature_dim // 2
            return [(np.arange(h), np.array([0, 1, 2])), (np.arange(h, feature_dim), np.array([3, 4, 5]))]
        return [(np.arange(feature_dim), np.arange(6))]

    @classmethod
    def fit(cls, features: np.ndarray, props_norm: np.ndarray, ranges, separate: bool,
            names=PROPERTY_NAMES_DEFAULT, units=("",) * 6, reg: float | None = None,
            max_points: int = 3000, seed: int = 0, grouping: str = "modality") -> "PropertyAlignment":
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
        groups = cls.default_groups(features.shape[1], separate, grouping)
        models = [_KRR.fit(features[:, f], props_norm[:, p], reg) for f, p in groups]
        return cls(groups, models, ranges, names, units)

    def predict_norm(self, features: np.ndarray, validate: bool = True) -> np.ndarray:
        """(n, D) latent means -> (n, 6) normalised property predictions (``validate=False``: `features`
        is already a float64 (n, D) array, as in :meth:`predict_properties_norm`)."""
        if validate:
            x = np.atleast_2d(np.asarray(features, np.float64))
            if x.shape[1] != self.feature_dim:
                raise AlignmentError(f"alignment expects latent dim {self.feature_dim}, got {x.shape[1]}")
        else:
            x = features
        out = np.zeros((x.shape[0], 6))
        for f, (_, p), m in zip(self._feature_index, self.groups, self.models):
            out[:, p] = m.predict(x[:, f])
        return out

    def to_si(self, norm: np.ndarray) -> np.ndarray:
        return self.ranges[:, 0] + np.asarray(norm) * self._span

    def predict_properties_norm(self, latent_mean, latent_var, step: int | None = None, validate: bool = True
                                ) -> tuple[np.ndarray, np.ndarray]:
        """Latent Gaussian (D,), (D,) at step index `step` (0-based) -> normalised mean, std (6,).

        ``ut``: unscented transform (filterpy Merwe sigma points, alpha=1, beta=0, kappa=0: 2n
        points at mean +- sqrt(n var), equal positive weights); `step` is unused.
        ``calibrated``: the regressor at the mean, and the held-out RMS error of `step` (steps past
        the calibrated horizon use its last row; None uses step 0, the widest).
        ``validate=False`` skips the shape and finiteness checks: for callers whose latents are
        the float64 (D,) arrays of a network pass they made (CMLFFilter, every step)."""
        if not validate and self.residual_std is not None:        # the filter's per-step call
            return self.predict_norm(latent_mean[None], validate=False)[0], self.calibrated_std(step)
        mu = np.asarray(latent_mean, np.float64).reshape(-1)
        var = np.asarray(latent_var, np.float64).reshape(-1)
        if mu.shape != (self.feature_dim,) or var.shape != (self.feature_dim,):
            raise AlignmentError(f"predict_properties: expected latent mean/var of shape ({self.feature_dim},), "
                                 f"got {mu.shape} / {var.shape}")
        if not (np.isfinite(mu).all() and np.isfinite(var).all()) or (var < 0).any():
            raise AlignmentError("predict_properties: latent mean/var must be finite and var >= 0")
        if self.residual_std is not None:
            return self.predict_norm(mu[None])[0], self.calibrated_std(step)
        mean = np.zeros(6)
        std = np.zeros(6)
        from filterpy.kalman import MerweScaledSigmaPoints  # UT only: a 2 s import chain (scipy.stats)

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

    def predict_properties(self, latent_mean, latent_var, step: int | None = None, validate: bool = True
                           ) -> tuple[np.ndarray, np.ndarray]:
        """Latent Gaussian (D,), (D,) at step index `step` -> property mean (6,), std (6,) in SI units
        (`validate`: see :meth:`predict_properties_norm`)."""
        mean_n, std_n = self.predict_properties_norm(latent_mean, latent_var, step, validate)
        return self.to_si(mean_n), std_n * self._span

    # ------------------------------------------------------------- I/O
    def save(self, path: str | Path) -> None:
        arrs: dict[str, np.ndarray] = {
            "ranges": self.ranges, "names": np.array(self.names), "units": np.array(self.units),
            "num_groups": np.array(len(self.groups)),
        }
        if self.residual_std is not None:
            arrs["residual_std"] = self.residual_std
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
            al = cls(groups, models, d["ranges"], [str(s) for s in d["names"]], [str(s) for s in d["units"]],
                     d.get("residual_std"))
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
