"""Statistics of the model evaluation (``evaluate``, ``evaluate_seeds``): paired tests, the
Holm-Bonferroni correction, table cells, the latents' linear separability and convergence."""
from __future__ import annotations

import numpy as np


def paired(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(t, p) of a paired t-test; p = 1 where the difference is constant (no test possible)."""
    from scipy.stats import ttest_rel
    t, p = ttest_rel(a, b)
    return float(t), float(p) if np.isfinite(p) else 1.0


def holm(pvals: list[float]) -> list[float]:
    """Holm-Bonferroni adjusted p-values."""
    m = len(pvals)
    order = np.argsort(pvals)
    adj = np.empty(m)
    run = 0.0
    for r, i in enumerate(order):
        run = max(run, min(1.0, (m - r) * pvals[i]))
        adj[i] = run
    return adj.tolist()


def stars(p: float) -> str:
    return "***" if p < 1e-3 else "**" if p < 1e-2 else "*" if p < 0.05 else "n.s."


def fmt(m: float, s: float) -> str:
    def f(x):
        return f"{x:.2g}" if abs(x) < 10 else f"{x:.0f}" if abs(x) >= 100 else f"{x:.1f}"
    return f"{f(m)}±{f(s)}"


def logreg_accuracy(feats: np.ndarray, labels: np.ndarray, seed: int = 0) -> float | None:
    from sklearn.linear_model import LogisticRegression
    from sklearn.model_selection import StratifiedKFold, cross_val_score
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    _, counts = np.unique(labels, return_counts=True)
    if len(counts) < 2 or counts.min() < 5:
        return None
    clf = make_pipeline(StandardScaler(), LogisticRegression(max_iter=2000))
    cv = StratifiedKFold(5, shuffle=True, random_state=seed)
    return float(cross_val_score(clf, feats, labels, cv=cv).mean())


def convergence(curve: np.ndarray, frac: float = 1.1) -> int:
    """First step after which the curve stays within frac x its final (last 10 steps) level."""
    final = curve[-10:].mean()
    above = np.flatnonzero(curve > frac * final + 1e-9)
    return int(above[-1] + 1) if len(above) else 0
