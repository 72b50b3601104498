"""The filter's 3 Hz step grid (DESIGN.md section 2).

Step k of an episode has time t_k = t0 + k / STEP_RATE_HZ, where t0 is the stamp
of the first non-IDLE /gripper/action (palpation onset). The visual observation
for step k is the latest frame at or before t_k; the tactile window is the
interval (t_k - 1/3 s, t_k].
"""
from __future__ import annotations

import numpy as np

STEP_RATE_HZ: float = 3.0
STEP_PERIOD_S: float = 1.0 / STEP_RATE_HZ
NUM_STEPS: int = 99
NS_PER_S: int = 1_000_000_000


def step_time_ns(t0_ns: int, k: int) -> int:
    """t_k in integer nanoseconds (exact, so every node computes the same stamp)."""
    return int(t0_ns) + (int(k) * NS_PER_S) // int(STEP_RATE_HZ)


def step_times_ns(t0_ns: int, num_steps: int = NUM_STEPS) -> np.ndarray:
    """(num_steps,) int64 array of t_k in nanoseconds."""
    return np.array([step_time_ns(t0_ns, k) for k in range(num_steps)], dtype=np.int64)


def step_index(t0_ns: int, t_ns: int) -> int:
    """Index k of the last step with t_k <= t_ns (-1 before t0)."""
    if t_ns < t0_ns:
        return -1
    return int(((int(t_ns) - int(t0_ns)) * int(STEP_RATE_HZ)) // NS_PER_S)


def window_start_ns(t_k_ns: int) -> int:
    """Exclusive start of the tactile window ending at t_k (t_k - 1/3 s)."""
    return int(t_k_ns) - NS_PER_S // int(STEP_RATE_HZ)
