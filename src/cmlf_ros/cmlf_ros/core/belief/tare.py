"""The unloaded baseline of both tactile sensors: tare, noise level and drift (ROS-free).

A real PapillArray unit reads non-zero when nothing touches it (a residual after its own tare,
drifting with temperature) and its unloaded noise is not white. Before the episode's first
contact, every unloaded window re-tares each pillar-axis, as the vendor's bias request does:
the tare is the mean of the most recent ``TARE_WINDOWS`` unloaded windows (the freshest
estimate when the reading drifts). Those windows also give the noise level of the summed
normal force, which sets the contact threshold, so a noisy rig does not read its noise as
touch. After the release (PLACE, fingers open) the unloaded readings show how far the
baseline drifted while the object was held.

Windows are the (80, 80) tactile windows of ``core.tactile_channels`` in SI units.
"""
from __future__ import annotations

import math

import numpy as np

CONTACT_N = 0.08          # summed normal force (N, both pads) that counts as contact on a quiet rig
CONTACT_SIGMAS = 8.0      # on a noisy rig: this many noise stds of the smoothed summed normal force
BAND_SIGMAS = 2.0         # the noise band the force leaves at the contact onset
BAND_MIN_N = 0.02
TARE_WINDOWS = 6          # unloaded windows averaged for the tare
SMOOTH_SAMPLES = 8        # moving average (33 ms at 240 Hz) of the summed normal force before thresholds
_NORMAL = slice(44, 46)   # global normal force channels (s0, s1)
_PILLAR_CHANNELS = np.r_[2:20, 24:42, 46:64]   # every pillar-axis channel of both sensors


def smooth(x: np.ndarray, n: int = SMOOTH_SAMPLES) -> np.ndarray:
    """(N,) causal moving average of `x` over `n` samples (the first samples average what exists)."""
    c = np.cumsum(np.concatenate(([0.0], x)))
    k = np.arange(1, x.size + 1)
    lo = np.maximum(k - n, 0)
    return (c[k] - c[lo]) / (k - lo)


class BaselineTare:
    """Rolling tare and noise estimate of both sensors; see module doc."""

    def __init__(self) -> None:
        self.version = 0                       # counts the changes (never reset): callers cache what they derive
        self.reset()

    def reset(self) -> None:
        self._windows: list[np.ndarray] = []   # the most recent unloaded window means (80,)
        self._steps: list[int] = []            # their step numbers
        self._after_steps: list[int] = []
        self._noise: list[float] = []          # their smoothed summed-normal stds (N)
        self._first: np.ndarray | None = None  # the first window's mean: the raw offset before any tare
        self._after: list[np.ndarray] = []     # unloaded window means after the release
        self._refresh()

    def _refresh(self) -> None:
        """Recompute what the properties report. They are read several times per held window
        at every filter step, and the windows behind them change only in :meth:`offer`,
        :meth:`offer_after_release` and :meth:`reset`."""
        self.version += 1
        self._mean = np.mean(self._windows, axis=0) if self._windows else np.zeros(80)
        self._noise_n = float(np.median(self._noise)) if self._noise else 0.0
        self._offset_n = 0.0 if self._first is None else float(math.sqrt(np.mean(self._first[_PILLAR_CHANNELS] ** 2)))
        self._drift = None
        if self._after and self._windows:
            d = np.mean(self._after[-TARE_WINDOWS:], axis=0) - self._mean
            self._drift = ((float(np.mean(self._steps)), float(np.mean(self._after_steps[-TARE_WINDOWS:]))), d)
        self._drift_n = 0.0 if self._drift is None else float(math.sqrt(np.mean(self._drift[1][_PILLAR_CHANNELS] ** 2)))
        for a in (self._mean, None if self._drift is None else self._drift[1]):   # shared with every caller
            if a is not None:
                a.flags.writeable = False

    @property
    def mean(self) -> np.ndarray:
        """(80,) the tare (zeros before the first unloaded window); a read-only array."""
        return self._mean

    @property
    def count(self) -> int:
        return len(self._windows)

    @property
    def noise_n(self) -> float:
        """Std (N) of the smoothed summed normal force on the unloaded sensors (0 before a tare)."""
        return self._noise_n

    @property
    def contact_n(self) -> float:
        """Summed normal force (N, tared, smoothed) above which the pads touch something."""
        return max(CONTACT_N, CONTACT_SIGMAS * self._noise_n)

    @property
    def noise_band_n(self) -> float:
        """Summed normal force (N, tared, smoothed) within which an unloaded reading stays."""
        return max(BAND_MIN_N, BAND_SIGMAS * self._noise_n)

    def offer(self, w: np.ndarray, k: int = 0) -> bool:
        """Offer a pre-contact window (80, 80); True when it was unloaded and re-tared the sensors.
        The first window of an episode is unloaded by the protocol (the fingers are open); `k`
        is the step number."""
        mean = w.mean(axis=0)
        normal = smooth(w[:, _NORMAL].sum(axis=1))
        if self._first is None:
            self._first = mean
        elif np.abs(normal - self._mean[_NORMAL].sum()).max() >= self.contact_n:
            return False
        self._windows = (self._windows + [mean])[-TARE_WINDOWS:]
        self._steps = (self._steps + [k])[-TARE_WINDOWS:]
        self._noise = (self._noise + [float(np.std(normal - normal.mean()))])[-TARE_WINDOWS:]
        self._refresh()
        return True

    def offer_after_release(self, w: np.ndarray, k: int = 0) -> None:
        """A window after the release whose fingers are open wider than where the contact began
        (the caller knows the geometry; a force threshold would reject exactly the drifted
        readings this is for), for :attr:`drift_n`."""
        if self._windows:
            self._after.append(w.mean(axis=0))
            self._after_steps.append(k)
            self._refresh()

    @property
    def offset_n(self) -> float:
        """RMS (N) over pillar-axes of the raw reading before the tare: the residual the rig's own
        tare left (0 on the nominal rig)."""
        return self._offset_n

    def drift_between(self) -> tuple[tuple[float, float], np.ndarray] | None:
        """((step of the tare, step of the post-release reading), drift (80,) between them), or
        None before an unloaded window after the release."""
        return self._drift

    @property
    def drift_n(self) -> float:
        """RMS (N) over pillar-axes of the unloaded reading after the release minus the tare
        (0 until an unloaded window after the release)."""
        return self._drift_n
