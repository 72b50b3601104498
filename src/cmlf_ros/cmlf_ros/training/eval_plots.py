"""Figures of the model evaluation (``evaluate``): the Table 1 heatmap and the temporal NMSE curves."""
from __future__ import annotations

import numpy as np


def heatmap(per_ep, rows, variants, conditions, path) -> None:
    """Table 1 replica as a heatmap: NMSE x 100 per property row / variant (rows) and condition."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    labels = [f"{r} / {v}" for r in rows for v in variants]
    M = np.array([[per_ep[(c, v)][:, j].mean() for c, _, _ in conditions] for j in range(len(rows))
                  for v in variants])
    fig, ax = plt.subplots(figsize=(8, 0.32 * len(labels) + 1.5))
    im = ax.imshow(M, aspect="auto", cmap="OrRd")
    ax.set_xticks(range(len(conditions)), [c for c, _, _ in conditions], rotation=20)
    ax.set_yticks(range(len(labels)), labels, fontsize=7)
    for i in range(M.shape[0]):
        for k in range(M.shape[1]):
            ax.text(k, i, f"{M[i, k]:.1f}", ha="center", va="center", fontsize=6)
    fig.colorbar(im, ax=ax, label="NMSE x 100")
    ax.set_title("Table 1 replica: NMSE x 100 (test split)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def temporal_plot(temporal, names, path) -> None:
    """Per property (2 x 3 panels) the nominal NMSE x 100 over time since palpation onset, per variant."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(2, 3, figsize=(12, 6), sharex=True)
    for j, ax in enumerate(axes.flat):
        for v, curve in temporal.items():
            ax.plot(np.arange(curve.shape[0]) / 3.0, curve[:, j], label=v)
        ax.set_title(names[j])
        ax.set_xlabel("time since palpation onset (s)")
        ax.set_ylabel("NMSE x 100")
    axes.flat[0].legend(fontsize=8)
    fig.suptitle("Temporal NMSE (test split, nominal)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
