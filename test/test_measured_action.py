"""core.measured_action: a stale (event-driven) action takes the measured width and the tool's
motion at t_k; a fresh one is kept; where no measured stream covers t_k the action's values
are kept and the step counted. The filter node's buffers and the offline arrays agree."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cmlf_ros.core.measured_action import (ArrayLookup, MeasuredActionConfig, MeasuredActionCounts,
                                           measured_action, tool_motion)
from cmlf_ros.core.stamped_buffer import StampedBuffer

NS = 1_000_000_000
T0 = 1_760_000_000 * NS
HZ = 100


def streams(seconds: float = 6.0):
    """100 Hz streams: fingers closing at 5 mm/s from 80 mm; the tool rising at 0.02 m/s and
    turning at 0.3 rad/s about its y axis (z down: tool0 pointing at the table)."""
    t = np.arange(int(seconds * HZ)) / HZ
    stamps = T0 + np.round(t * NS).astype(np.int64)
    width = 0.080 - 0.005 * t
    R0 = Rotation.from_matrix(np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]]))
    rot = R0 * Rotation.from_rotvec(0.3 * t[:, None] * np.array([[0.0, 1.0, 0.0]]))
    pose = np.concatenate([np.stack([0.4 + 0 * t, 0.1 + 0 * t, 0.2 + 0.02 * t], 1), rot.as_quat()], 1)
    return stamps, width, pose


def test_a_stale_action_takes_the_measured_width_and_motion_at_t_k():
    stamps, width, pose = streams()
    widths, poses = ArrayLookup(stamps, width), ArrayLookup(stamps, pose)
    # a controller that sent its GRASP action at T0 with the width of that instant
    action = np.array([0.080, 0.0, 0.0], np.float32)
    t_k = T0 + 4 * NS
    got = measured_action(t_k, action, T0, widths, poses)
    assert got.stale and got.width_measured and got.motion_measured and not got.unmeasured
    # the mean of the last 0.2 s lags the closing by 0.1 s minus half a sample: 5 mm/s * 0.095 s
    assert got.action[0] == pytest.approx(0.080 - 0.005 * 4.0 + 0.005 * 0.095, abs=1e-6)
    assert got.action[1] == pytest.approx(0.02, abs=1e-6)
    assert got.action[2] == pytest.approx(0.3, abs=1e-4)
    # a window of 0: the latest sample itself
    latest = measured_action(t_k, action, T0, widths, poses, MeasuredActionConfig(width_window_s=0.0))
    assert latest.action[0] == pytest.approx(0.060, abs=1e-6)


def test_a_fresh_action_is_kept():
    stamps, width, pose = streams()
    action = np.array([0.07, 0.01, 0.2], np.float32)
    t_k = T0 + 2 * NS
    got = measured_action(t_k, action, t_k - NS // 30, ArrayLookup(stamps, width), ArrayLookup(stamps, pose))
    assert not got.stale and not got.width_measured and np.array_equal(got.action, action)
    forced = measured_action(t_k, action, t_k - NS // 30, ArrayLookup(stamps, width), ArrayLookup(stamps, pose),
                             MeasuredActionConfig(always=True))
    assert forced.width_measured and forced.action[0] != action[0]


def test_no_covering_stream_keeps_the_actions_values_and_is_counted():
    stamps, width, pose = streams(2.0)
    action = np.array([0.080, 0.0, 0.0], np.float32)
    counts = MeasuredActionCounts()
    # no joint states at all (a rig or bag without them), poses present
    a = measured_action(T0 + NS, action, T0, None, ArrayLookup(stamps, pose))
    # both streams ended 3 s before t_k (older than max_age_s)
    b = measured_action(T0 + 5 * NS, action, T0, ArrayLookup(stamps, width), ArrayLookup(stamps, pose))
    # t_k before the first sample
    c = measured_action(T0 - NS, action, T0 - 2 * NS, ArrayLookup(stamps, width), ArrayLookup(stamps, pose))
    for got in (a, b, c):
        counts.add(got)
    assert a.unmeasured and not a.width_measured and a.action[0] == action[0] and a.motion_measured
    assert b.unmeasured and np.array_equal(b.action, action)
    assert c.unmeasured and np.array_equal(c.action, action)
    assert counts.as_dict() == {"stale": 3, "measured": 1, "unmeasured": 3}
    # no action yet: zeros, measured where the streams cover t_k
    d = measured_action(T0 + NS, None, None, ArrayLookup(stamps, width), ArrayLookup(stamps, pose))
    assert d.stale and d.action[0] == pytest.approx(0.075 + 0.005 * 0.095, abs=1e-6)


def test_the_nodes_buffers_give_the_offline_arrays_values():
    stamps, width, pose = streams()
    wb, pb = StampedBuffer(6000), StampedBuffer(6000)
    for i in np.random.default_rng(0).permutation(len(stamps)):   # arrival order is not stamp order
        wb.add(int(stamps[i]), float(width[i]))
        pb.add(int(stamps[i]), pose[i])
    action = np.array([0.080, 0.0, 0.0], np.float32)
    for t_k in (T0 + NS // 3, T0 + 3 * NS + 5_000_000, T0 + 5 * NS):
        off = measured_action(t_k, action, T0, ArrayLookup(stamps, width), ArrayLookup(stamps, pose))
        live = measured_action(t_k, action, T0, wb, pb)
        assert np.array_equal(off.action, live.action)


def test_a_standing_tool_reads_no_lift_and_a_gap_no_velocity():
    stamps, _, pose = streams()
    still = pose.copy()
    still[:, 2] = 0.2 + np.random.default_rng(1).normal(0.0, 5e-6, len(still))   # 5 um pose noise
    v_z, _ = tool_motion(ArrayLookup(stamps, still), T0 + 2 * NS)
    assert v_z == 0.0
    gap = np.flatnonzero((stamps < T0 + 2 * NS - 200_000_000) | (stamps >= T0 + 2 * NS))
    assert tool_motion(ArrayLookup(stamps[gap], pose[gap]), T0 + 2 * NS) is None
