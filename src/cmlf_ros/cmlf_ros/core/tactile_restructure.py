"""Tactile restructuring: 2 × 600 Hz sensor streams -> 80×80 windows at 240 Hz (docs/design.md §6).

Method (identical for the batch function and the streaming class, by construction):

1. Per sensor, the samples with stamps in the *context range*
   ``[t_k - 1/3 s - M, t_k + M]`` (M = filter half-length + 2 input periods) are taken;
   a sample with any non-finite value (NaN / inf) is invalid.
2. A uniform 600 Hz grid anchored at t_k (``g_j = t_k + j / 600 s``) spanning the window
   plus the filter half-length on both sides is reconstructed from the valid samples by
   linear interpolation in time (stamp alignment; this also bridges dropped and invalid
   samples = gap filling; beyond the first/last valid sample the edge value is held).
3. Anti-aliased 600 -> 240 Hz resampling with a fixed linear-phase FIR: a Kaiser-windowed
   sinc (cutoff 100 Hz, beta 5, half-length 20 ms = 12 input samples) evaluated at the
   exact (grid -> output) time offsets, normalised to unit DC gain. Output rows are at
   ``t_k - (79 - m) / 240 s``, m = 0..79, so the last row is at t_k. It is the polyphase
   filter of an up-2/down-5 resampler written as one constant (80 × J) matrix.
   Measured response: 10 Hz passes (gain ≈ 1.000), 200 Hz is attenuated by > 50 dB.
4. ``missing_samples`` counts, over both sensors, the expected samples inside the window
   (t_k - 1/3 s, t_k] that were absent or non-finite: gaps between consecutive valid stamps
   (``round(dt / period) - 1`` missing samples placed at the nominal period), plus
   leading/trailing gaps when the stream starts/ends inside the window. The period is the
   stream's own (:func:`nominal_period_ns`: 100-1000 Hz); the count is expressed in 600 Hz
   samples (``n * period / (1/600 s)``, rounded), at most 200 per sensor, 400 in all, so a
   window whose sensors are both silent has 400 at any input rate.

The window needs input up to ``t_k + lookahead_ns`` (M); the streaming class reports ready
once both sensors have a stamp at or beyond that, or when forced (episode end, timeout).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .step_grid import NS_PER_S, window_start_ns
from .tactile_channels import NUM_CHANNELS, SENSOR0_CHANNELS, SENSOR1_CHANNELS, SENSOR_SAMPLE_SIZE

INPUT_RATE_HZ: int = 600
KNOWN_INPUT_RATES_HZ: tuple[int, ...] = (100, 250, 500, 600, 1000)  # the PapillArray driver's, and the simulator's 600
OUTPUT_RATE_HZ: int = 240
WINDOW_ROWS: int = 80
INPUT_PERIOD_NS: float = NS_PER_S / INPUT_RATE_HZ
WINDOW_NS: int = NS_PER_S // 3
WINDOW_INPUT_SAMPLES: int = 200  # expected 600 Hz samples per sensor in (t_k - 1/3 s, t_k]

FILTER_CUTOFF_HZ: float = 100.0
FILTER_HALF_TAPS: int = 12  # input samples each side (20 ms)
FILTER_BETA: float = 5.0
FILTER_HALF_S: float = FILTER_HALF_TAPS / INPUT_RATE_HZ
LOOKAHEAD_NS: int = int(round((FILTER_HALF_TAPS + 2) * INPUT_PERIOD_NS))  # context margin M


@dataclass
class TactileWindow:
    data: np.ndarray          # (80, 80) float32, rows = 240 Hz samples, cols = CHANNEL_NAMES
    missing_samples: int      # gap-filled input samples inside the window (both sensors)
    window_start_ns: int      # t_k - 1/3 s (exclusive)
    t_k_ns: int = 0
    missing_left: int = 0
    missing_right: int = 0


def _build_filter() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grid offsets (J,) in input periods relative to t_k and the (80, J) resampling matrix."""
    # output times in input periods relative to t_k: -(79 - m) * 600/240 = -(79 - m) * 2.5
    out_t = -(WINDOW_ROWS - 1 - np.arange(WINDOW_ROWS)) * (INPUT_RATE_HZ / OUTPUT_RATE_HZ)
    j_lo = int(np.floor(out_t[0])) - FILTER_HALF_TAPS
    j_hi = FILTER_HALF_TAPS
    grid = np.arange(j_lo, j_hi + 1, dtype=np.float64)
    d = out_t[:, None] - grid[None, :]  # (80, J) offsets in input periods
    fc = FILTER_CUTOFF_HZ / INPUT_RATE_HZ  # cycles per input period
    h = 2 * fc * np.sinc(2 * fc * d)
    inside = np.abs(d) <= FILTER_HALF_TAPS
    w = np.zeros_like(d)
    w[inside] = np.i0(FILTER_BETA * np.sqrt(1.0 - (d[inside] / FILTER_HALF_TAPS) ** 2)) / np.i0(FILTER_BETA)
    W = h * w
    W /= W.sum(axis=1, keepdims=True)
    return grid, W, out_t


GRID_OFFSETS, RESAMPLE_MATRIX, OUTPUT_OFFSETS = _build_filter()
GRID_OFFSETS_NS = np.round(GRID_OFFSETS * INPUT_PERIOD_NS).astype(np.int64)


def frequency_response(freq_hz: float) -> float:
    """|gain| of the resampler for a sine at freq_hz (for docs/tests): applies the matrix to a
    sampled cosine and sine and returns the mean amplitude ratio."""
    t = GRID_OFFSETS / INPUT_RATE_HZ
    to = OUTPUT_OFFSETS / INPUT_RATE_HZ
    c = RESAMPLE_MATRIX @ np.cos(2 * np.pi * freq_hz * t)
    s = RESAMPLE_MATRIX @ np.sin(2 * np.pi * freq_hz * t)
    # complex response per row, relative to the ideal value at the output time
    z = (c + 1j * s) * np.exp(-2j * np.pi * freq_hz * to)
    return float(np.abs(z).mean())


def nominal_period_ns(stamps_ns: np.ndarray, default_ns: float = INPUT_PERIOD_NS) -> float:
    """A stream's sample period (ns) from the median of its positive stamp steps, snapped to the
    rates tactile drivers run at (100, 250, 500, 600, 1000 Hz) when within 10 %; `default_ns`
    with fewer than 3 stamps. Gaps and repeated stamps do not move the median."""
    d = np.diff(np.asarray(stamps_ns, np.int64))
    d = d[d > 0]
    if d.size < 2:
        return float(default_ns)
    p = float(np.median(d))
    for hz in KNOWN_INPUT_RATES_HZ:
        q = NS_PER_S / hz
        if abs(p - q) <= 0.1 * q:
            return q
    return p


def _count_missing(valid_stamps: np.ndarray, ws: int, t_k: int, range_lo: int, range_hi: int) -> int:
    """Expected samples inside (ws, t_k] not covered by valid stamps, in 600 Hz samples (module doc)."""
    if valid_stamps.size == 0:
        return WINDOW_INPUT_SAMPLES
    P = nominal_period_ns(valid_stamps)
    s = valid_stamps.astype(np.int64)
    missing = 0
    # gaps between consecutive valid samples
    d = np.diff(s)
    n_miss = np.rint(d / P).astype(np.int64) - 1
    for idx in np.nonzero(n_miss > 0)[0]:
        prev = s[idx]
        n = int(n_miss[idx])
        step = d[idx] / (n + 1)
        times = prev + step * np.arange(1, n + 1)
        missing += int(np.count_nonzero((times > ws) & (times <= t_k)))
    # leading gap: stream starts inside the window (nothing valid in the context before it)
    first = int(s[0])
    if first > ws:
        # expected samples in (ws, first): nominal phase from first going backwards
        n = int((first - ws) // P) + 1
        times = first - P * np.arange(1, n + 1)
        missing += int(np.count_nonzero(times > ws))
    last = int(s[-1])
    if last < t_k:
        n = int((t_k - last) // P) + 1
        times = last + P * np.arange(1, n + 1)
        missing += int(np.count_nonzero(times <= t_k))
    if P != INPUT_PERIOD_NS:   # another rate: in 600 Hz samples, like the window's 200 per sensor
        missing = int(round(missing * P / INPUT_PERIOD_NS))
    return min(missing, WINDOW_INPUT_SAMPLES)


def _sensor_grid(stamps: np.ndarray, samples: np.ndarray, t_k: int) -> tuple[np.ndarray, int]:
    """Select the context range, interpolate onto the uniform grid: (J, 33) float64, missing count."""
    ws = window_start_ns(t_k)
    lo, hi = ws - LOOKAHEAD_NS, t_k + LOOKAHEAD_NS
    stamps = np.asarray(stamps, dtype=np.int64)
    samples = np.asarray(samples)
    sel = (stamps >= lo) & (stamps <= hi)
    st = stamps[sel]
    sm = samples[sel].astype(np.float32).astype(np.float64)  # float32 like the messages
    if st.size > 1 and np.any(np.diff(st) <= 0):
        order = np.argsort(st, kind="stable")
        st, sm = st[order], sm[order]
        keep = np.concatenate([[True], np.diff(st) > 0])
        st, sm = st[keep], sm[keep]
    valid = np.isfinite(sm).all(axis=1)
    vs, vx = st[valid], sm[valid]
    missing = _count_missing(vs, ws, t_k, lo, hi)
    J = GRID_OFFSETS.size
    if vs.size == 0:
        return np.zeros((J, SENSOR_SAMPLE_SIZE)), missing
    g = (t_k + GRID_OFFSETS_NS).astype(np.int64)
    if vs.size == 1:
        return np.repeat(vx, J, axis=0), missing
    i1 = np.searchsorted(vs, g, side="right")
    i1 = np.clip(i1, 1, vs.size - 1)
    i0 = i1 - 1
    t0 = vs[i0].astype(np.float64)
    t1 = vs[i1].astype(np.float64)
    w = np.clip((g - t0) / (t1 - t0), 0.0, 1.0)[:, None]
    X = vx[i0] * (1.0 - w) + vx[i1] * w
    return X, missing


def restructure_window(stamps_ns_left, samples_left, stamps_ns_right, samples_right, t_k_ns: int) -> TactileWindow:
    """Batch restructuring of the window (t_k - 1/3 s, t_k] from both sensors' samples.

    stamps (T,) int ns, samples (T, 33) per pack_sensor_sample. Streams may be whole
    episodes; only the context range around the window is used. Returns TactileWindow
    with data (80, 80) float32 (rows at t_k - (79 - m)/240 s, columns CHANNEL_NAMES).
    """
    t_k = int(t_k_ns)
    XL, mL = _sensor_grid(stamps_ns_left, samples_left, t_k)
    XR, mR = _sensor_grid(stamps_ns_right, samples_right, t_k)
    out = np.zeros((WINDOW_ROWS, NUM_CHANNELS), dtype=np.float32)
    out[:, SENSOR0_CHANNELS] = RESAMPLE_MATRIX @ XL
    out[:, SENSOR1_CHANNELS] = RESAMPLE_MATRIX @ XR
    return TactileWindow(data=out, missing_samples=int(mL + mR), window_start_ns=window_start_ns(t_k),
                         t_k_ns=t_k, missing_left=int(mL), missing_right=int(mR))


class _SensorBuffer:
    """Bounded ring of (stamp, sample) in arrival order, kept as preallocated arrays."""

    def __init__(self, capacity: int):
        self.cap = int(capacity)
        self.st = np.zeros(self.cap, dtype=np.int64)
        self.sm = np.zeros((self.cap, SENSOR_SAMPLE_SIZE), dtype=np.float32)
        self.n = 0          # total pushed
        self.latest = None  # max stamp seen
        self.in_order = True  # every push so far was stamped >= the one before (the usual case)

    def push(self, stamp: int, sample) -> None:
        i = self.n % self.cap
        self.st[i] = stamp
        self.sm[i] = sample
        self.n += 1
        if self.latest is None or stamp >= self.latest:
            self.latest = int(stamp)
        else:
            self.in_order = False

    def push_many(self, stamps: np.ndarray, samples: np.ndarray) -> None:
        """push() of each row, in order: stamps (n,) int ns, samples (n, SENSOR_SAMPLE_SIZE)."""
        n = len(stamps)
        if n == 0:
            return
        if n > self.cap:  # only the newest `cap` survive, as with n single pushes
            self.n += n - self.cap
            stamps, samples = stamps[-self.cap:], samples[-self.cap:]
            n = self.cap
        i = self.n % self.cap
        first = min(n, self.cap - i)
        self.st[i:i + first] = stamps[:first]
        self.sm[i:i + first] = samples[:first]
        if first < n:
            self.st[:n - first] = stamps[first:]
            self.sm[:n - first] = samples[first:]
        self.n += n
        if (self.latest is not None and stamps[0] < self.latest) or (n > 1 and (np.diff(stamps) < 0).any()):
            self.in_order = False
        top = int(np.max(stamps))
        if self.latest is None or top > self.latest:
            self.latest = top

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        if self.n <= self.cap:
            return self.st[: self.n], self.sm[: self.n]
        i = self.n % self.cap
        return np.concatenate([self.st[i:], self.st[:i]]), np.concatenate([self.sm[i:], self.sm[:i]])

    def in_range(self, lo: int, hi: int) -> tuple[np.ndarray, np.ndarray]:
        """Samples with lo <= stamp <= hi, in arrival order (what restructure_window would
        select from arrays(), without copying the whole ring)."""
        if self.in_order:
            # stamps ascend through the ring's logical order: two binary searches, not a scan
            parts = [(0, self.n)] if self.n <= self.cap else [(self.n % self.cap, self.cap), (0, self.n % self.cap)]
            st, sm = [], []
            for a, b in parts:
                seg = self.st[a:b]
                i0, i1 = np.searchsorted(seg, lo, "left"), np.searchsorted(seg, hi, "right")
                st.append(seg[i0:i1])
                sm.append(self.sm[a + i0:a + i1])
            return (st[0], sm[0]) if len(st) == 1 else (np.concatenate(st), np.concatenate(sm))
        if self.n <= self.cap:
            st = self.st[: self.n]
            idx = np.flatnonzero((st >= lo) & (st <= hi))
        else:
            i = self.n % self.cap
            m = (self.st >= lo) & (self.st <= hi)
            idx = np.concatenate([np.flatnonzero(m[i:]) + i, np.flatnonzero(m[:i])])
        return self.st[idx], self.sm[idx]

    def clear(self) -> None:
        self.n = 0
        self.latest = None
        self.in_order = True


class TactileRestructurer:
    """Streaming restructurer: push samples as they arrive, ask for windows when ready.

    Memory is bounded (a ring of `capacity` samples per sensor, default 2 s at 600 Hz).
    `window(t_k)` returns exactly what `restructure_window` returns on the same samples,
    provided the samples in the context range are still in the ring (they are if
    windows are requested within ~1.5 s of t_k).
    """

    def __init__(self, capacity: int = 1200):
        self.left = _SensorBuffer(capacity)
        self.right = _SensorBuffer(capacity)

    def push(self, sensor_id: int, stamp_ns: int, sample) -> None:
        (self.left if int(sensor_id) == 0 else self.right).push(int(stamp_ns), sample)

    def push_many(self, sensor_id: int, stamps_ns: np.ndarray, samples: np.ndarray) -> None:
        """push() of a run of one sensor's samples: (n,) int ns, (n, SENSOR_SAMPLE_SIZE)."""
        (self.left if int(sensor_id) == 0 else self.right).push_many(np.asarray(stamps_ns, np.int64), samples)

    def push_left(self, stamp_ns: int, sample) -> None:
        self.left.push(int(stamp_ns), sample)

    def push_right(self, stamp_ns: int, sample) -> None:
        self.right.push(int(stamp_ns), sample)

    @staticmethod
    def required_stamp_ns(t_k_ns: int) -> int:
        """Latest input stamp the window for t_k depends on."""
        return int(t_k_ns) + LOOKAHEAD_NS

    def ready(self, t_k_ns: int) -> bool:
        need = self.required_stamp_ns(t_k_ns)
        return all(b.latest is not None and b.latest >= need for b in (self.left, self.right))

    def latest_stamp_ns(self) -> int | None:
        vals = [b.latest for b in (self.left, self.right) if b.latest is not None]
        return min(vals) if vals else None

    def window(self, t_k_ns: int, force: bool = False) -> TactileWindow | None:
        """The window for t_k, or None if not ready (unless force)."""
        if not force and not self.ready(t_k_ns):
            return None
        lo, hi = window_start_ns(int(t_k_ns)) - LOOKAHEAD_NS, int(t_k_ns) + LOOKAHEAD_NS
        sl, xl = self.left.in_range(lo, hi)
        sr, xr = self.right.in_range(lo, hi)
        return restructure_window(sl, xl, sr, xr, t_k_ns)

    def reset(self) -> None:
        self.left.clear()
        self.right.clear()
