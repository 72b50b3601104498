"""Fitting the evidence read-out (:class:`.readout.EvidenceReadout`) to training episodes.

Per property a ridge regression per group on its basis (:mod:`.readout`), fitted on all
episodes or, for a property of ``mean_rows``, on those rows only. Its std tables come from the
cross-validated residuals (folds never split an episode), by :func:`calibrated_scale` per
evidence count, made non-increasing in the count (:func:`_envelope`):
the residuals of the ``std_rows`` (the randomised rigs), so that the std covers any rig of
the documented range. Folds never split an object (``fold_groups``): the std is that of an
object the read-out never saw.

No std table is kept for rigs that look as quiet as the reference: a per-pillar gain error
leaves no trace in the unloaded signals, so a rig that looks quiet may still read the mass 10 %
off, and only a calibration on that rig may narrow the std (``.rig_calibration``).
"""
from __future__ import annotations

import numpy as np

from .friction_bound import fit_friction_bound
from .readout import (_ALL, BASES, NUM_GROUPS, NUM_LEVELS, PROPERTY_NAMES, RIDGE, VALUE_BINS, _col, _groups, basis,
                      evidence_count, group_index, num_groups, num_sigma_rows, sigma_row)

MIN_EPISODES = 20       # episodes at one evidence count for a std at that count (its 92nd percentile)
EDGE_CANDIDATES = 41    # positions tried per value-bin edge
EDGE_HALF_WIDTH = 0.02  # of the predictions' 1-99 % range: the window whose count an edge minimises
VALLEY_RATIO = 0.25     # an edge moves only to a window this much emptier than the one at its quantile


def fit_readout(cls, E: np.ndarray, Y: np.ndarray, episode: np.ndarray, folds: int = 5, seed: int = 0,
                std_rows: np.ndarray | None = None, mean_rows: dict[str, np.ndarray] | None = None,
                fold_groups: np.ndarray | None = None):
    """E (N, NUM_EVIDENCE) evidence rows (every step of every episode), Y (N, 6) SI truth,
    episode (N,) episode id per row; `fold_groups` (N,) what a fold never splits (default the
    episode; the object, so that the std is that of an object the read-out never saw). `std_rows` (N,) bool
    picks the rows whose cross-validated errors calibrate the std (default: all): the
    episodes of randomised rigs, so that the std covers any rig of the documented range.
    `mean_rows` maps a property name to the (N,) bool rows its regression is fitted on
    (default: all); the other rows' errors are those of that regression."""
    E, Y, episode = np.asarray(E, np.float64), np.asarray(Y, np.float64), np.asarray(episode)
    cols = E[:, _ALL]
    with np.errstate(all="ignore"):
        f_lo, f_hi = np.nanmin(np.where(np.isfinite(cols), cols, np.nan), axis=0), \
            np.nanmax(np.where(np.isfinite(cols), cols, np.nan), axis=0)
    f_lo, f_hi = np.nan_to_num(f_lo, nan=-np.inf), np.nan_to_num(f_hi, nan=np.inf)
    ids = np.unique(episode)
    groups = episode if fold_groups is None else np.asarray(fold_groups)
    gids, ginv = np.unique(groups, return_inverse=True)
    fold = (np.random.default_rng(seed).permutation(len(gids)) % folds)[ginv]
    std_rows = np.ones(len(E), bool) if std_rows is None else np.asarray(std_rows, bool)
    weights, sigma, edges, cv_rms, measured = {}, {}, {}, {}, {}
    for name in PROPERTY_NAMES[1:]:
        j = PROPERTY_NAMES.index(name)
        log = BASES[name][2]
        cnt = evidence_count(E, name)
        ok = cnt > 0
        X = np.nan_to_num(basis(E, name))
        t = np.log(Y[:, j]) if log else Y[:, j]
        g, ng = group_index(E, name), num_groups(name)
        resid = np.full(len(E), np.nan)
        pred = np.full(len(E), np.nan)
        fit_rows = ok if mean_rows is None or name not in mean_rows else ok & np.asarray(mean_rows[name], bool)
        for f in range(folds):
            tr, te = fit_rows & (fold != f), ok & (fold == f)
            W = _ridge_groups(X[tr], t[tr], g[tr], ng)
            pred[te] = (X[te] * W[g[te]]).sum(axis=1)
        resid[ok] = t[ok] - pred[ok]
        weights[name] = _ridge_groups(X[fit_rows], t[fit_rows], g[fit_rows], ng)
        n_max = int(cnt.max()) if ok.any() else 0
        edges[name] = value_edges(pred[ok]) if ok.any() else np.zeros(VALUE_BINS - 1)
        row = sigma_row(E, name, np.searchsorted(edges[name], np.nan_to_num(pred)))
        pooled = _envelope(np.abs(resid), cnt, ok & std_rows, n_max, episode)
        tables = [_envelope(np.abs(resid), cnt, (row == b) & ok & std_rows, n_max, episode)
                  for b in range(num_sigma_rows(name))]
        tables = [t if np.isfinite(t[0][1:]).any() else pooled for t in tables]
        sigma[name] = np.stack([t[0] for t in tables])
        measured[name] = np.array([t[1] for t in tables], np.int64)
        cv_rms[name] = float(np.sqrt(np.nanmean(resid[ok] ** 2))) if ok.any() else float("nan")
    # shape: one verdict per episode (the fit happens once)
    first = np.unique(episode, return_index=True)[1]
    cls_ = _col(E[first], "sq_shape_class")
    truth = Y[first, 0]
    valid = np.isfinite(cls_)
    wrong = int((cls_[valid] != np.rint(truth[valid])).sum())
    rate = (wrong + 1.0) / (valid.sum() + 2.0)
    spans = np.maximum(Y.max(axis=0) - Y.min(axis=0), 1e-9)
    bound = fit_friction_bound(E, Y[:, PROPERTY_NAMES.index("friction")], _groups(E, "slip") == 1,
                               evidence_count(E, "friction") > 0)
    meta = {"cv_rms_target_space": cv_rms, "episodes": int(len(ids)), "shape_errors": wrong,
            "shape_episodes": int(valid.sum()), "friction_bound": bound.tolist()}
    ranges = np.stack([Y.min(axis=0), Y.max(axis=0)], axis=1)
    return cls(weights, sigma, edges, float(rate), spans, meta, bound, ranges, f_lo, f_hi, measured=measured)


def value_edges(pred: np.ndarray, bins: int = VALUE_BINS) -> np.ndarray:
    """(bins - 1,) edges between the value bins of a std table: edge k near the k / bins quantile
    of the predictions `pred` (N,), moved within the half-bins on either side to the middle of the
    emptiest stretch (the fewest predictions within :data:`EDGE_HALF_WIDTH` of the range), where
    that stretch holds under :data:`VALLEY_RATIO` of the predictions at the quantile. Predictions
    cluster (a catalogue's texture levels), and an edge through a cluster splits one population
    of errors over two tables: a 0.39 texture read 0.33 took the std of black objects, 0.020
    against its own 0.03-0.04. Without clusters the edges stay near the quantiles."""
    q = np.quantile(pred, np.arange(1, 2 * bins) / (2 * bins))
    lo, hi = np.quantile(pred, (0.01, 0.99))
    w = EDGE_HALF_WIDTH * max(float(hi - lo), 1e-12)
    s = np.sort(pred)
    edges = []
    for k in range(1, bins):
        cand = np.linspace(q[2 * k - 2], q[2 * k], EDGE_CANDIDATES)
        count = np.searchsorted(s, cand + w) - np.searchsorted(s, cand - w)
        at_quantile = np.searchsorted(s, q[2 * k - 1] + w) - np.searchsorted(s, q[2 * k - 1] - w)
        if count.min() > VALLEY_RATIO * at_quantile:     # no valley: a smooth density keeps its quantile
            edges.append(float(q[2 * k - 1]))
            continue
        low = np.flatnonzero(count == count.min())
        runs = np.split(low, np.flatnonzero(np.diff(low) > 1) + 1)   # consecutive candidates
        mids = np.array([0.5 * (cand[r[0]] + cand[r[-1]]) for r in runs])
        edges.append(float(mids[np.argmin(np.abs(mids - q[2 * k - 1]))]))
    return np.array(edges)


def _last_per_count(rows: np.ndarray, count: np.ndarray, episode: np.ndarray) -> np.ndarray:
    """Indices of `rows` (N,) bool: per episode and evidence count, the episode's last step at that
    count. Every step is a row, and an episode whose evidence stops growing at n (a grasp that
    ends there) repeats the same reading for the rest of the episode; counted per row, two such
    episodes outweighed fifty others at that n."""
    sel = np.flatnonzero(rows)
    key = np.unique(episode[sel], return_inverse=True)[1].astype(np.int64) * (int(count.max()) + 1) + count[sel]
    return np.sort(sel[len(sel) - 1 - np.unique(key[::-1], return_index=True)[1]])


def _envelope(abs_err: np.ndarray, count: np.ndarray, rows: np.ndarray, n_max: int,
              episode: np.ndarray) -> tuple[np.ndarray, int]:
    """(n_max + 1,) non-increasing calibrated std over the evidence count, and the largest count
    with a std of its own (0: none), from `rows`, one
    reading per episode and count (:func:`_last_per_count`). A count seen in fewer than
    :data:`MIN_EPISODES` episodes gives no std. Beyond the most evidence these rows had (a
    longer grasp than any of them) it stays at that count's std: more evidence is no reason to
    ignore the measurement."""
    scale = np.full(n_max + 1, np.nan)
    last = _last_per_count(rows, count, episode) if rows.any() else np.zeros(0, np.int64)
    for n in range(1, n_max + 1):
        r = abs_err[last[count[last] == n]]
        if r.size >= MIN_EPISODES:
            scale[n] = calibrated_scale(r)
    sig = np.full(n_max + 1, np.inf)
    run = 0.0
    for n in range(n_max, 0, -1):   # upper envelope from the right: non-increasing in n
        if np.isfinite(scale[n]):
            run = max(run, scale[n])
        sig[n] = run if run > 0 else np.inf
    seen = np.flatnonzero(np.isfinite(sig))
    if seen.size:
        sig[seen[-1] + 1:] = sig[seen[-1]]
    own = np.flatnonzero(np.isfinite(scale))
    return sig, int(own[-1]) if own.size else 0


def calibrated_scale(abs_err: np.ndarray) -> float:
    """Std that covers 68 % of `abs_err` within 1 std and >= 92 % within 2 std."""
    q68, q92 = np.quantile(abs_err, (0.6827, 0.92))
    return float(max(q68, q92 / 2.0))


def _ridge_groups(X: np.ndarray, t: np.ndarray, g: np.ndarray, groups: int) -> np.ndarray:
    """(groups, basis) ridge coefficients; a group with too few rows falls back to the rows of
    its shape (groups of NUM_LEVELS consecutive indices), then to all rows."""
    pooled = _ridge(X, t)
    W = np.tile(pooled, (groups, 1))
    enough = 4 * X.shape[1]
    for k in range(groups):
        sel = g == k
        if sel.sum() >= enough:
            W[k] = _ridge(X[sel], t[sel])
        elif groups == NUM_GROUPS:   # shape x levels: fall back to the shape
            same_shape = (g // NUM_LEVELS) == (k // NUM_LEVELS)
            if same_shape.sum() >= enough:
                W[k] = _ridge(X[same_shape], t[same_shape])
    return W


def _ridge(X: np.ndarray, t: np.ndarray) -> np.ndarray:
    if len(X) == 0:
        return np.zeros(X.shape[1])
    mu, sd = X.mean(0), X.std(0)
    sd[sd < 1e-12] = 1.0
    sd[0], mu[0] = 1.0, 0.0                # the constant column stays
    Z = (X - mu) / sd
    A = Z.T @ Z + RIDGE * len(X) * np.diag([0.0] + [1.0] * (X.shape[1] - 1))
    w = np.linalg.solve(A + 1e-12 * np.eye(X.shape[1]), Z.T @ t)
    # back to raw-feature coefficients
    w_raw = w / sd
    w_raw[0] = w[0] - (w[1:] * mu[1:] / sd[1:]).sum()
    return w_raw
