"""Synthetic evidence rows for the belief's read-out tests: the mass feature is the truth plus
noise that shrinks with the number of held windows, as a real held load does."""
from __future__ import annotations

import numpy as np

from cmlf_ros.core.belief import EVIDENCE_NAMES
from cmlf_ros.core.belief.evidence import index


def mass_rows(rng: np.random.Generator, n_ep: int = 60, T: int = 30) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(E (n_ep*T, NUM_EVIDENCE), Y (n_ep*T, 6) SI truth, episode id per row): held windows
    start at step 11; mass uniform in 0.3-0.7 kg, 0.03 kg noise with one held window."""
    E = np.zeros((n_ep * T, len(EVIDENCE_NAMES)))
    Y = np.zeros((n_ep * T, 6))
    for e in range(n_ep):
        m = rng.uniform(0.3, 0.7)
        for t in range(T):
            r = e * T + t
            n_held = max(0, t - 10)
            E[r, index("n_held")] = n_held
            E[r, index("held_load_kg")] = m + rng.normal(0, 0.03 / np.sqrt(max(n_held, 1)))
            E[r, index("sq_a3")], E[r, index("sq_shape_class")] = 0.075, 2
            Y[r] = [2, 0.15, 0.5, 1e4, m, 0.3]
    return E, Y, np.repeat(np.arange(n_ep), T)
