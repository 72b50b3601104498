"""core.release_detector: grasp onset and release from the actions, with the measured finger
opening where the action is stale (a controller that publishes only on a phase change)."""
from __future__ import annotations

import numpy as np

from cmlf_ros.core.measured_action import ArrayLookup
from cmlf_ros.core.phases import GRASP, IDLE, LIFT, PALPATION, PLACE
from cmlf_ros.core.release_detector import ReleaseDetector
from cmlf_ros.core.stamped_buffer import StampedBuffer

S = 1_000_000_000
MS = 1_000_000


def fingers(t_s: np.ndarray) -> np.ndarray:
    """Finger opening (m) at t_s: 80 mm, closing to 50 mm over 2-3 s, opening from 8 s at 40 mm/s."""
    return np.interp(t_s, [0.0, 2.0, 3.0, 8.0, 9.0], [0.08, 0.08, 0.05, 0.05, 0.09])


def measured(noise_m: float = 0.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """100 Hz joint states from 0 to 10 s: stamps (N,) int64 ns, widths (N,) m."""
    st = np.arange(0, 10 * S + 1, 10 * MS, dtype=np.int64)
    return st, fingers(st / S) + np.random.default_rng(seed).normal(0.0, noise_m, len(st))


# phase changes only: PALPATION 1 s, GRASP 2 s, LIFT 4 s, PLACE 7 s, IDLE 9.5 s (width at the stamp)
ON_CHANGE = [(int(t * S), ph, float(fingers(t))) for t, ph in
             ((1.0, PALPATION), (2.0, GRASP), (4.0, LIFT), (7.0, PLACE), (9.5, IDLE))]


def test_on_change_actions_release_from_the_measured_width():
    st, w = measured(noise_m=0.0005)
    det = ReleaseDetector(0.003, ArrayLookup(st, w))
    for a in ON_CHANGE:
        det.on_action(*a)
    assert det.grasp_ns == 2 * S and det.held(7 * S)
    assert not det.held(int(8.5 * S))
    # the 0.2 s mean of the widths passes 53 mm 0.1 s after the fingers do (8.075 s): to 30 ms
    assert abs(det.release_ns - int(8.175 * S)) <= 30 * MS, det.release_ns / S
    # the actions' widths alone never open in PLACE (one width per phase): held to the end
    alone = ReleaseDetector(0.003)
    for a in ON_CHANGE:
        alone.on_action(*a)
    assert alone.held(int(9.4 * S)) and alone.release_ns is None


def test_fresh_actions_decide_alone():
    """30 Hz actions: the measured widths (here far off) are not looked at, and the release is
    where the actions alone put it."""
    st, w = measured()
    acts = [(int(t), PALPATION if t < 2 * S else GRASP if t < 4 * S else LIFT if t < 7 * S else PLACE,
             float(fingers(t / S))) for t in range(1 * S, int(9.5 * S), 33 * MS)]
    det, alone = ReleaseDetector(0.003, ArrayLookup(st, w + 0.02)), ReleaseDetector(0.003)
    for a in acts:
        det.on_action(*a)
        alone.on_action(*a)
    det.advance(int(9.5 * S))
    assert alone.release_ns is not None and det.release_ns == alone.release_ns
    assert det.width_at(5 * S) == alone.width_at(5 * S) == acts[np.searchsorted([a[0] for a in acts], 5 * S) - 1][2]


def test_the_decision_does_not_depend_on_arrival_order():
    """A node fed the actions seconds ahead of the widths, advancing step by step, finds the
    offline release (every stream whole, decided at once)."""
    st, w = measured(noise_m=0.0005, seed=3)
    offline = ReleaseDetector(0.003, ArrayLookup(st, w))
    for a in ON_CHANGE:
        offline.on_action(*a)
    offline.advance(10 * S)
    buf = StampedBuffer(6000)
    live = ReleaseDetector(0.003, buf)
    for a in ON_CHANGE:                      # every action first
        live.on_action(*a)
    j = 0
    for t_k in range(1 * S, 10 * S, S // 3):
        while j < len(st) and st[j] <= t_k:
            buf.add(int(st[j]), float(w[j]))
            j += 1
        live.held(t_k)
    assert live.release_ns == offline.release_ns is not None


def test_width_at_takes_the_measured_width_once_the_action_is_stale():
    st, w = measured()
    det = ReleaseDetector(0.003, ArrayLookup(st, w))
    for a in ON_CHANGE:
        det.on_action(*a)
    assert det.width_at(int(0.5 * S)) is None                       # before any action
    assert det.width_at(int(2.05 * S)) == ON_CHANGE[1][2]           # fresh: the action's width
    # stale: the mean of the 20 samples of (2.3, 2.5] s, the width of 2.405 s on the ramp
    assert abs(det.width_at(int(2.5 * S)) - float(fingers(2.405))) < 1e-9
    without = ReleaseDetector(0.003)                                 # no joint states: the action's
    for a in ON_CHANGE:
        without.on_action(*a)
    assert without.width_at(int(2.5 * S)) == ON_CHANGE[1][2]
