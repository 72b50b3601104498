"""Tactile channel layout and restructuring (core, ROS-free)."""
from __future__ import annotations

import numpy as np
import pytest

from cmlf_ros.core import tactile_channels as tc
from cmlf_ros.core.step_grid import step_time_ns
from cmlf_ros.core.tactile_restructure import (
    LOOKAHEAD_NS, TactileRestructurer, frequency_response, restructure_window)

P = 1e9 / 600


def test_channel_layout():
    assert tc.NUM_CHANNELS == 80 and len(tc.CHANNEL_NAMES) == 80 and tc.SENSOR_SAMPLE_SIZE == 33
    assert tc.CHANNEL_NAMES[:2] == ("x/global_force/s0", "x/global_force/s1")
    assert tc.CHANNEL_NAMES[2] == "x/pillar0_force/s0" and tc.CHANNEL_NAMES[11] == "x/pillar0_force/s1"
    assert tc.CHANNEL_NAMES[20:22] == ("x/global_torque/s0", "x/global_torque/s1")
    assert tc.CHANNEL_NAMES[22] == "y/global_force/s0" and tc.CHANNEL_NAMES[65] == "z/global_torque/s1"
    assert all(n.startswith("reserved/") for n in tc.CHANNEL_NAMES[66:])
    rng = np.random.default_rng(0)
    pf, gf, gt = rng.random((4, 9, 3)), rng.random((4, 3)), rng.random((4, 3))
    s = tc.pack_sensor_sample(pf, gf, gt)
    assert s.shape == (4, 33) and s.dtype == np.float32
    assert np.allclose(s[:, 0], gf[:, 0]) and np.allclose(s[:, 1:10], pf[:, :, 0]) and np.allclose(s[:, 10], gt[:, 0])
    assert np.allclose(s[:, 22 + 1 + 4], pf[:, 4, 2])
    back = tc.unpack_sensor_sample(s)
    assert np.allclose(back[0], pf) and np.allclose(back[1], gf) and np.allclose(back[2], gt)
    s1 = tc.pack_sensor_sample(pf + 10, gf + 10, gt + 10)
    c = tc.combine_sensors(s, s1)
    names = tc.CHANNEL_NAMES
    assert np.allclose(c[:, names.index("z/pillar4_force/s1")], pf[:, 4, 2] + 10)
    assert np.allclose(c[:, names.index("y/global_torque/s0")], gt[:, 1])
    assert np.all(c[:, 66:] == 0)


def _stream(t_start_ns, n, f_hz=10.0, phase_ns=0, amp=1.0, jitter_ns=0, seed=0):
    rng = np.random.default_rng(seed)
    st = (t_start_ns + phase_ns + np.round(np.arange(n) * P)).astype(np.int64)
    if jitter_ns:
        st = st + rng.integers(-jitter_ns, jitter_ns + 1, n)
    t = st / 1e9
    x = np.zeros((n, 33), dtype=np.float32)
    x[:] = (amp * np.sin(2 * np.pi * f_hz * t))[:, None].astype(np.float32)
    x += np.arange(33, dtype=np.float32) * 0.01  # per-entry offsets to check the layout
    return st, x


T0 = 1_700_000_000_000_000_000


def test_sine_survives_and_tone_attenuated():
    t_k = step_time_ns(T0, 5)
    for phase in (0, 300_000, 900_000):
        sl, xl = _stream(T0 - 10**9, 1800, 10.0, phase_ns=phase, jitter_ns=50_000)
        sr, xr = _stream(T0 - 10**9, 1800, 200.0, phase_ns=phase + 400_000, amp=1.0)
        w = restructure_window(sl, xl, sr, xr, t_k)
        assert w.data.shape == (80, 80) and w.data.dtype == np.float32 and w.missing_samples == 0
        rows_t = (t_k - (79 - np.arange(80)) * (1e9 / 240)) / 1e9
        ideal = np.sin(2 * np.pi * 10 * rows_t)
        c0 = tc.CHANNEL_NAMES.index("x/global_force/s0")
        assert np.max(np.abs(w.data[:, c0] - ideal)) < 0.01
        # layout offset for pillar entry k of sensor 0: sample index 1 + i
        ci = tc.CHANNEL_NAMES.index("y/pillar3_force/s0")
        assert np.max(np.abs(w.data[:, ci] - (ideal + 0.01 * (11 + 1 + 3)))) < 0.01
        c1 = tc.CHANNEL_NAMES.index("x/global_force/s1")
        assert np.max(np.abs(w.data[:, c1])) < 0.01  # 200 Hz tone (amplitude 1) removed
    assert frequency_response(10) == pytest.approx(1.0, abs=0.005)
    assert frequency_response(200) < 0.003
    assert frequency_response(150) < 0.01


def test_gap_fill_and_nan():
    t_k = step_time_ns(T0, 3)
    sl, xl = _stream(T0 - 10**9, 1800, 5.0, phase_ns=123_456)
    sr, xr = _stream(T0 - 10**9, 1800, 5.0, phase_ns=777_000)
    ref = restructure_window(sl, xl, sr, xr, t_k)
    inwin = np.nonzero((sl > t_k - 10**9 // 3) & (sl <= t_k))[0]
    assert inwin.size == 200
    drop = inwin[[10, 11, 12, 100, 150]]
    keep = np.setdiff1d(np.arange(sl.size), drop)
    xr2 = xr.copy()
    inr = np.nonzero((sr > t_k - 10**9 // 3) & (sr <= t_k))[0]
    xr2[inr[50], 3] = np.nan
    xr2[inr[51], 0] = np.inf
    w = restructure_window(sl[keep], xl[keep], sr, xr2, t_k)
    assert w.missing_left == 5 and w.missing_right == 2 and w.missing_samples == 7
    assert np.all(np.isfinite(w.data))
    assert np.max(np.abs(w.data - ref.data)) < 2e-3  # smooth 5 Hz signal: interpolation bridges gaps
    # drops outside the window are not counted
    out = np.nonzero(sl <= t_k - 10**9 // 3)[0][-3:]
    keep = np.setdiff1d(np.arange(sl.size), out)
    assert restructure_window(sl[keep], xl[keep], sr, xr, t_k).missing_samples == 0
    # a sensor silent for the whole window
    w = restructure_window(sl, xl, sr[:0], xr[:0], t_k)
    assert w.missing_right == 200 and np.all(w.data[:, tc.SENSOR1_CHANNELS] == 0)
    # stream ending inside the window: trailing samples counted
    cut = inwin[-20]
    w = restructure_window(sl[:cut], xl[:cut], sr, xr, t_k)
    assert w.missing_left == 20


def test_streaming_equals_batch():
    rng = np.random.default_rng(3)
    sl, xl = _stream(T0 - 2 * 10**8, 2400, 7.0, phase_ns=1_000_000, jitter_ns=80_000, seed=1)
    sr, xr = _stream(T0 - 2 * 10**8, 2400, 3.0, phase_ns=200_000, jitter_ns=80_000, seed=2)
    xl = xl + rng.normal(0, 0.1, xl.shape).astype(np.float32)
    dropl = rng.random(sl.size) < 0.02
    sl, xl = sl[~dropl], xl[~dropl]
    xr[rng.random(sr.size) < 0.01] = np.nan
    rs = TactileRestructurer(capacity=1200)
    steps = [step_time_ns(T0, k) for k in range(11)]
    got = {}
    il = ir = 0
    # interleave arrival by stamp, ask for windows as soon as ready
    pending = list(steps)
    while il < sl.size or ir < sr.size:
        if ir >= sr.size or (il < sl.size and sl[il] <= sr[ir]):
            rs.push(0, sl[il], xl[il])
            il += 1
        else:
            rs.push(1, sr[ir], xr[ir])
            ir += 1
        while pending and rs.ready(pending[0]):
            t = pending.pop(0)
            got[t] = rs.window(t)
    for t in pending:
        got[t] = rs.window(t, force=True)
    assert len(got) == len(steps)
    for t in steps:
        b = restructure_window(sl, xl, sr, xr, t)
        assert np.array_equal(got[t].data, b.data), t
        assert got[t].missing_samples == b.missing_samples
    assert rs.window(steps[-1] + 10**9) is None
    assert sum(g.missing_samples for g in got.values()) > 0
    assert LOOKAHEAD_NS < 30_000_000


def test_ring_range_lookup_same_in_and_out_of_stamp_order():
    """in_range (binary search while stamps ascend, a scan once one arrived out of order)
    selects exactly what a scan of the whole ring selects, across the ring's wrap."""
    from cmlf_ros.core.tactile_restructure import _SensorBuffer

    rng = np.random.default_rng(0)
    for out_of_order in (False, True):
        buf = _SensorBuffer(300)
        st = np.cumsum(rng.integers(1, 5, size=1000))
        if out_of_order:
            st[500] = st[10]
        x = rng.normal(size=(1000, 33)).astype(np.float32)
        for i in range(1000):
            buf.push(int(st[i]), x[i])
            if i % 37 == 0 or i in (299, 300, 301, 599, 600):
                lo, hi = int(st[max(0, i - 100)]), int(st[i]) + 2
                got_st, got_x = buf.in_range(lo, hi)
                all_st, all_x = buf.arrays()
                keep = (all_st >= lo) & (all_st <= hi)
                np.testing.assert_array_equal(got_st, all_st[keep])
                np.testing.assert_array_equal(got_x, all_x[keep])
        assert buf.in_order is (not out_of_order)
