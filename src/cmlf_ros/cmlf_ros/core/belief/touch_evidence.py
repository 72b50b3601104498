"""Physics statistics of touch, accumulated over one episode's tactile windows (ROS-free).

What the signals carry (DESIGN.md section 5), and what is kept of each window:

* **mass**: while the object is held off the table the pads carry its weight as shear, so the
  summed tangential force of both pads is ``m g``. Its magnitude is used, not its component
  along the sensors' y axis: the in-hand rotation turns the sensors about their normal, and the
  weight with them. Kept: the mean and spread over held windows (LIFT or ROTATE, from the second
  window of the lift on) of each window's median load. Once the released sensors show how far
  their baseline drifted since the tare, each window's load is corrected by the drift
  interpolated linearly to its time (for a random-walk drift the expected drift given both
  ends, the Brownian bridge).
* **stiffness**: during GRASP the fingers close at a steady speed and the normal force
  follows the foam, ``F = E * G_shape(delta)``. Kept: the closing ``delta`` (m, per finger,
  from the contact onset) at which the summed normal force first crosses each of
  ``FORCE_LEVELS_N``; ``log(F / delta)`` at those levels is linear in ``log E`` per shape.
  A grasp that begins still pressed from the palpation (a palpation too short to reopen) shows
  no onset of its own: its closure counts from where the palpation's press first touched.
* **friction**: a pillar slips once its shear exceeds ``mu * F_n``, so the upper envelope of
  the pillars' shear-to-normal ratio during LIFT and ROTATE reads the friction coefficient
  (a lower bound where nothing slipped). Kept: running maxima of per-window ratio quantiles,
  and per pillar its highest window-mean ratio, whose median and upper quartile over the
  pillars that carried load are features too: a pillar's own gain error scales only its
  ratio, so they do not follow the one pillar whose shear gain runs highest, as the maxima do.

The window layout is ``core.tactile_channels`` (80 samples x 80 channels, SI units); sensor
axes: z normal (into the pad), y vertical (up), x horizontal (left: +tool x, right: -tool x).
Sensor biases are removed by the rolling tare of :mod:`.tare`, and the contact threshold
follows the rig's noise; the tare's offset, noise and drift are features too (the rig checks
read them). Everything is O(window) numpy, so the filter
step stays cheap, and the offline path runs this same class step by step.
"""
from __future__ import annotations

import math

import numpy as np

from ..phases import GRASP, IDLE, LIFT, PALPATION, PLACE, ROTATE
from ..tactile_channels import NUM_PILLARS
from .tare import BaselineTare, smooth

G = 9.81                                   # m/s^2
FORCE_LEVELS_N = (0.5, 1.0, 2.0, 3.0, 4.0)  # summed normal force (two pads) of the loading curve
RELEASE_MARGIN_M = 0.002                   # fingers this much wider than at contact onset: released
PILLAR_MIN_N = 0.12                        # pillars carrying less normal force are too noisy for a ratio

# channel offsets of one axis block (22 channels): global s0, s1, pillars s0, pillars s1, torque s0, s1
_X, _Y, _Z = 0, 22, 44
GLOBAL = slice(0, 2)
TORQUE = slice(20, 22)
PILLARS = slice(2, 2 + 2 * NUM_PILLARS)


def _axis(block: int, part: slice) -> slice:
    """Channels `part` of the axis block starting at `block`: a slice, so a window's columns are
    views, not copies (this runs for every held window at every filter step)."""
    return slice(block + part.start, block + part.stop)


_ZG, _XG, _YG = _axis(_Z, GLOBAL), _axis(_X, GLOBAL), _axis(_Y, GLOBAL)
_ZP, _XP, _YP = _axis(_Z, PILLARS), _axis(_X, PILLARS), _axis(_Y, PILLARS)
_ZT = _axis(_Z, TORQUE)

FEATURE_NAMES: tuple[str, ...] = (
    "n_grasp", "n_held", "n_slip",
    *(f"log_k_at_{lv:g}N" for lv in FORCE_LEVELS_N),
    *(f"log_slope_{a:g}_{b:g}N" for a, b in zip(FORCE_LEVELS_N, FORCE_LEVELS_N[1:])),
    "levels_reached", "log_grasp_force",
    "held_load_kg", "held_load_spread_kg",
    "ratio_p90_max", "ratio_p99_max", "ratio_max", "ratio_mean_p90", "global_ratio_max", "demand",
    "index_max", "index_mean_p90", "torque_ratio_max", "normal_growth", "pillar_ratio_p50", "pillar_ratio_p75",
    "tare_offset_n", "tare_noise_n", "drift_n",
)
# torsion enters the grasp's friction limit divided by the pressure distribution's friction
# radius; a typical pad patch radius makes torque and force one slip index (N / N)
FRICTION_RADIUS_M = 0.006


def _widths(d_prev: float, d: float, n: int) -> np.ndarray:
    """(n,) the commanded width (m) at each sample of a window, linear from the previous step's."""
    return d_prev + (d - d_prev) * (np.arange(1, n + 1) / n)


def _linear_quantile(ordered: list[float], q: float) -> float:
    """Quantile `q` of the ascending values `ordered` (non-empty), numpy's default (linear) rule."""
    if len(ordered) == 1:
        return float(ordered[0])
    pos = q * (len(ordered) - 1)
    i = min(int(pos), len(ordered) - 2)
    a, b, t = ordered[i], ordered[i + 1], pos - i
    return float(b - (b - a) * (1.0 - t) if t >= 0.5 else a + (b - a) * t)


class TouchEvidence:
    """Accumulates :data:`FEATURE_NAMES` for one episode; ``add`` once per filter step."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """New episode: nothing is carried over."""
        self.tare = BaselineTare()
        self._contact = False
        # the last unloaded PALPATION or GRASP window: (step, summed normal force, widths)
        self._pre_contact: tuple[int, np.ndarray, np.ndarray] | None = None
        self._lifted = False
        self._d_prev: float | None = None
        self._d_contact: float | None = None
        self._d_touch: float | None = None            # where the palpation's press first touched (m)
        self._delta_at = [math.nan] * len(FORCE_LEVELS_N)
        self._grasp_force = 0.0
        self._n_grasp = 0
        self._n_held = 0
        self._normal_sum = 0.0
        self._k = 0                                   # steps seen (the time axis of the drift correction)
        self._held_k: list[int] = []                  # step of each held window
        self._held_xy: list[tuple[float, float]] = []  # its median tool-x and vertical shear (N)
        self._n_ratio = 0
        self._pillar_peak = np.full(2 * NUM_PILLARS, np.nan)   # per pillar: highest window-mean ratio
        self._pillar_q = (0.0, 0.0)                   # its median and upper quartile (_pillar_quantiles)
        self._load_cache: tuple[tuple[int, int], tuple[float, float]] | None = None
        self._r90_sum = self._r90_max = 0.0
        self._r99 = 0.0
        self._rmax = 0.0
        self._gmax = 0.0
        self._n_slip = 0
        self._imax = self._i90_sum = self._tmax = 0.0
        self._normal_first: float | None = None
        self._normal_max = 0.0

    # ------------------------------------------------------------------ per step
    def add(self, window: np.ndarray | None, action: np.ndarray, phase: int) -> None:
        """One step: `window` (80, 80) SI or None (missing), `action` (3,) [d (m), v_z, v_beta]
        at t_k, `phase` the InteractionAction phase at t_k."""
        self._k += 1
        d = float(action[0])
        d_prev = self._d_prev if self._d_prev is not None else d
        self._d_prev = d
        if phase in (LIFT, ROTATE) and float(action[1]) > 0.0:
            lifted_now = not self._lifted
            self._lifted = True
        else:
            lifted_now = False
        if window is None:
            return
        w = np.asarray(window, np.float64)
        # before the first contact every unloaded window re-tares, the closing fingers' included:
        # the freshest tare leaves the least drift for the contact threshold to mistake for touch
        if not self._contact and phase in (IDLE, PALPATION, GRASP) and self.tare.offer(w, self._k):
            if phase in (PALPATION, GRASP):   # the onset may begin in this window's tail: keep it for the next
                self._pre_contact = (self._k, w[:, _ZG].sum(axis=1), _widths(d_prev, d, w.shape[0]))
            return
        if phase == PALPATION and self._d_touch is None and not self._contact:
            normal = smooth(w[:, _ZG].sum(axis=1) - self.tare.mean[_ZG].sum())
            self._d_touch, _ = self._onset(normal, _widths(d_prev, d, w.shape[0]))
            return
        # released for the whole window: open wider than at contact onset from its first sample on
        released = self._d_contact is not None and min(d_prev, d) > self._d_contact + RELEASE_MARGIN_M
        if phase == PLACE and self._n_held and released:
            self.tare.offer_after_release(w, self._k)
        held = phase in (LIFT, ROTATE) and self._lifted and not lifted_now
        if phase != GRASP and not held:
            return                                                # PLACE and after: nothing to read
        w = w - self.tare.mean
        normal = w[:, _ZG].sum(axis=1)                  # (80,) summed normal force of both pads
        if phase == GRASP:
            self._grasp(smooth(normal), d_prev, d)
        if held and normal.mean() > self.tare.contact_n:
            self._held(w, normal)

    def _grasp(self, normal: np.ndarray, d_prev: float, d: float) -> None:
        self._n_grasp += 1
        widths = _widths(d_prev, d, normal.size)
        self._grasp_force = max(self._grasp_force, float(normal.max()))
        pressed = False
        if self._d_contact is None:
            onset, seen = self._onset(normal, widths)
            if onset is None:
                return
            self._contact = True
            # a grasp that began still pressed into the object (a palpation too short to reopen)
            # shows no onset of its own: the palpation's press touched where the grasp did
            pressed = not seen and self._d_touch is not None
            self._d_contact = max(onset, self._d_touch) if pressed else onset
        delta = np.maximum(0.5 * (self._d_contact - widths), 0.0)    # per finger
        for j, level in enumerate(FORCE_LEVELS_N):
            if math.isnan(self._delta_at[j]):
                hit = np.flatnonzero(normal >= level)
                if hit.size and delta[hit[0]] > 0.0:
                    at = float(delta[hit[0]])
                    if pressed and hit[0] == 0:   # crossed before the grasp: on the secant from the touch
                        at *= level / max(float(normal[0]), level)
                    self._delta_at[j] = at

    def _onset(self, normal: np.ndarray, widths: np.ndarray) -> tuple[float | None, bool]:
        """Where the smoothed summed normal force `normal` (n,) N first crossed the contact
        threshold, as the width (m) at which it left the noise band before (the window kept in
        ``_pre_contact`` included), and whether that departure was seen (False: the force was
        above the band from the first sample on, and the width is that sample's). (None, False)
        while the threshold is not crossed. A noisy rig's higher threshold does not move it."""
        on = np.flatnonzero(normal > self.tare.contact_n)
        if not on.size:
            return None, False
        rise, at = normal[: on[0] + 1], widths[: on[0] + 1]
        if self._pre_contact is not None and self._pre_contact[0] == self._k - 1:   # the window before
            _, raw, w_prev = self._pre_contact                                       # tared as this one
            rise = np.concatenate([smooth(raw - self.tare.mean[_ZG].sum()), rise])
            at = np.concatenate([w_prev, at])
        quiet = np.flatnonzero(rise <= self.tare.noise_band_n)
        return (float(at[quiet[-1]]), True) if quiet.size else (float(widths[on[0]]), False)

    def _held(self, w: np.ndarray, normal: np.ndarray) -> None:
        self._contact = True
        # the weight's magnitude in the pads' plane (tool x is +x on the left pad, -x on the right)
        sx, sy = w[:, _X] - w[:, _X + 1], w[:, _Y] + w[:, _Y + 1]
        self._held_k.append(self._k)
        self._held_xy.append((float(np.partition(sx, 40)[40]), float(np.partition(sy, 40)[40])))
        self._n_held += 1
        self._normal_sum += float(normal.mean())
        # every second sample (120 Hz) is plenty for the ratio quantiles and halves their cost
        pz = w[::2, _ZP]
        shear = np.hypot(w[::2, _XP], w[::2, _YP])
        ok = pz > PILLAR_MIN_N
        if ok.any():
            r = shear[ok] / pz[ok]
            n = r.size
            i90, i99 = int(0.9 * (n - 1)), int(0.99 * (n - 1))
            part = np.partition(r, (i90, i99, n - 1))
            self._n_ratio += 1
            self._r90_sum += float(part[i90])
            self._r90_max = max(self._r90_max, float(part[i90]))
            self._r99 = max(self._r99, float(part[i99]))
            self._rmax = max(self._rmax, float(part[n - 1]))
            # each pillar's own mean ratio over the window: a pillar's gain error scales its ratio
            # alone, so the quantiles across pillars of their peaks do not pick the pillar whose
            # shear gain runs highest, as the maximum over all pillars and samples does
            with np.errstate(invalid="ignore"):
                mean_r = np.where(ok.any(axis=0), (np.where(ok, shear, 0.0).sum(axis=0) /
                                                   np.maximum(np.where(ok, pz, 0.0).sum(axis=0), 1e-9)), np.nan)
            self._pillar_peak = np.fmax(self._pillar_peak, mean_r)
            self._pillar_q = self._pillar_quantiles()
        gz = w[:, _ZG]
        gs = np.hypot(w[:, _XG], w[:, _YG])
        tq = np.abs(w[:, _ZT])
        okg = gz > self.tare.contact_n / 2
        if okg.any():
            g = float((gs[okg] / gz[okg]).max())
            self._gmax = max(self._gmax, g)
            idx = np.hypot(gs[okg], tq[okg] / FRICTION_RADIUS_M) / gz[okg]
            n = idx.size
            i90 = int(0.9 * (n - 1))
            part = np.partition(idx, (i90, n - 1))
            self._imax = max(self._imax, float(part[n - 1]))
            self._i90_sum += float(part[i90])
            self._tmax = max(self._tmax, float((tq[okg] / gz[okg]).max()))
        nm = float(normal.mean())
        if self._normal_first is None:
            self._normal_first = nm
        self._normal_max = max(self._normal_max, nm)
        if np.abs(np.diff(normal)).max() > 0.25:   # a re-grip after slip: the normal force steps up
            self._n_slip += 1

    def _held_load(self) -> tuple[float, float]:
        """(mean, spread) in kg of the held windows' load, drift-corrected once the drift is known.
        Cached until a held window or the tare's drift changes: it is read at every filter step."""
        key = (self._n_held, self.tare.version)
        if self._load_cache is None or self._load_cache[0] != key:
            self._load_cache = (key, self._held_load_now())
        return self._load_cache[1]

    def _held_load_now(self) -> tuple[float, float]:
        if not self._held_xy:
            return 0.0, 0.0
        xy = np.array(self._held_xy)
        drift = self.tare.drift_between()
        if drift is not None:
            (k0, k1), d = drift
            frac = (np.array(self._held_k, float) - k0) / max(k1 - k0, 1.0)
            xy = xy - np.outer(frac, [d[_X] - d[_X + 1], d[_Y] + d[_Y + 1]])
        m = np.hypot(xy[:, 0], xy[:, 1]) / G
        return float(m.mean()), float(m.std())

    def _pillar_quantiles(self) -> tuple[float, float]:
        """Median and upper quartile over the pillars that carried load of their peak ratio (0: none),
        as np.quantile's linear rule on at most 18 values (np.median and np.quantile cost 40 us each,
        per held window)."""
        peak = np.sort(self._pillar_peak[np.isfinite(self._pillar_peak)]).tolist()
        if not peak:
            return 0.0, 0.0
        return _linear_quantile(peak, 0.5), _linear_quantile(peak, 0.75)

    # ------------------------------------------------------------------ read-out
    @property
    def counts(self) -> tuple[int, int]:
        """(windows of the loading curve, held windows): how much evidence each property has."""
        return self._n_grasp if self._d_contact is not None else 0, self._n_held

    def features(self) -> np.ndarray:
        """(len(FEATURE_NAMES),) float64 of the evidence so far; NaN-free (unreached levels hold the last
        reached level's value, 0 when none; ``drift_n`` is 0 until the release)."""
        n_grasp, n_held = self.counts
        logk = []
        last = 0.0
        reached = 0
        for level, delta in zip(FORCE_LEVELS_N, self._delta_at):
            if not math.isnan(delta):
                last = math.log(level / max(delta, 1e-5))
                reached += 1
            logk.append(last)
        # secant stiffness between consecutive levels: free of the contact onset's error and of
        # any constant offset the tare left (a rig's drift or noise moves the onset, not the slope)
        slopes = []
        last = 0.0
        for (la, da), (lb, db) in zip(zip(FORCE_LEVELS_N, self._delta_at), zip(FORCE_LEVELS_N[1:], self._delta_at[1:])):
            if not (math.isnan(da) or math.isnan(db)):
                last = math.log((lb - la) / max(db - da, 1e-5))
            slopes.append(last)
        nh = max(n_held, 1)
        load, spread = self._held_load()
        normal = self._normal_sum / nh
        return np.array([
            n_grasp, n_held, self._n_slip, *logk, *slopes, reached, math.log(max(self._grasp_force, 1e-3)),
            load, spread, self._r90_max, self._r99, self._rmax, self._r90_sum / max(self._n_ratio, 1),
            self._gmax, load * G / max(normal, 1e-3),
            self._imax, self._i90_sum / nh, self._tmax,
            self._normal_max / self._normal_first if self._normal_first else 1.0,
            *self._pillar_q,
            self.tare.offset_n, self.tare.noise_n, self.tare.drift_n,
        ])
