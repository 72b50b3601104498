"""Does the rig match what the read-out was calibrated for? (``rig_consistency``, ROS-free.)

The read-out is trained across the documented range of rigs (``docs/rigs.md``), or calibrated on
one rig (``rig_calibration.json``). Each episode's own evidence shows where its rig lies:

* **out of range**: a basis column of a property's read-out outside its training range (the
  read-out clamps it, so the number it gives is an extrapolation): that property;
* **tactile noise**: the unloaded noise of the summed normal force: stiffness (the contact
  threshold rises with it) and friction;
* **drift**: the unloaded reading after the release minus the tare before the grasp: the held
  load, so mass and friction, carried that offset;
* **tare offset**: the sensors read far from zero before the episode's tare: stiffness, mass
  and friction (the suite re-tares, but a rig that leaves such offsets is not the reference);
* **a longer loading curve than calibrated**: the grasp gave more loading windows than any
  episode its stiffness std was measured on (a slower or longer GRASP than the training's,
  e.g. a protocol with longer phases). The read-out keeps the std of the most it measured, but
  in training the few curves that long came from noisy rigs, and several read far off (one 3.4
  times); mass and friction only average more held windows, and are not named. A calibration
  whose stiffness episodes had such curves (five or more) makes them this rig's normal
  (``grasp_windows``);
* **no scene reference**: frames were read for texture but none had both scene references
  usable (``core.scene_reference``: missing, too dark or clipped). With the table reference
  alone the camera's gain is corrected but not its gamma; with neither, texture is read in this
  camera's own gray levels. Texture's std gains the error measured in that case on the
  documented cameras (unless a calibration was fitted on such frames).

Each signal has two limits. Above the **reference** (the rig the model's means were fitted on:
the simulator's nominal rig for the shipped model, the calibration episodes' rig for a
calibrated one) the property and cause are named: the belief is not as good as on that rig.
Above what the std was trained to **cover** (the documented range's worst case; for a
calibrated model its own rig's values) the std also widens, by the error the check implies
(the drift's share of the load) or a fixed factor.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .evidence import index

G = 9.81
PROPERTY_NAMES: tuple[str, ...] = ("shape", "size", "visual_texture", "stiffness", "mass", "friction")
# the simulator's nominal rig, the rig the shipped read-out's means are fitted on: twice the 99th
# percentile of its episodes (smoothed summed-normal noise, tare offset RMS, RMS drift per pillar-axis)
REFERENCE = {"noise_n": 0.006, "drift_n": 0.01, "offset_n": 0.015}
# the documented range's worst case (docs/rigs.md): beyond it the trained std no longer covers the rig
LIMITS = {"noise_n": 0.12, "drift_n": 0.025 * math.sqrt(35.0), "offset_n": 0.10, "out_of_range": 0.10}
NOISE_INFLATION = 1.5
OFFSET_INFLATION = 1.5
OUT_OF_RANGE_INFLATION = 2.0
LONG_EVIDENCE_INFLATION = 2.0
# the properties whose reading changes with how long its evidence lasted, not just its precision
_LENGTH_SENSITIVE = ("stiffness",)
PILLAR_AXES = 2 * 9       # per axis, both sensors: the summed load adds 18 independent drifts
# RMS texture error of the read-out on the documented cameras read with the table reference
# alone (gain corrected, not gamma) and with no reference (docs/rigs.md)
GAIN_ONLY_TEXTURE_STD = 0.08
UNREFERENCED_TEXTURE_STD = 0.20
_I_NOISE, _I_DRIFT, _I_OFFSET = index("tare_noise_n"), index("drift_n"), index("tare_offset_n")
_I_FRAMES, _I_REF_FRAMES, _I_REF_LOW = index("n_frames"), index("ref_frames"), index("ref_low")
_SIGNALS = (("noise_n", _I_NOISE), ("drift_n", _I_DRIFT), ("offset_n", _I_OFFSET))
# which properties each tactile signal touches
_AFFECTS = {"noise_n": ("stiffness", "friction"), "offset_n": ("stiffness", "mass", "friction"),
            "drift_n": ("mass", "friction")}
_WHAT = {"noise_n": "tactile noise {v:.3g} N", "offset_n": "unloaded offset {v:.3g} N RMS before the tare",
         "drift_n": "baseline drift {v:.3g} N per pillar-axis over the grasp"}


@dataclass
class RigCheck:
    """One step's verdict: `causes` maps a property name to why its rig does not look like the one
    the model was calibrated on; `inflation` (6,) the factor its std is widened by (1 where the
    trained std still covers the rig) and `extra` (6,) SI an error it adds in quadrature."""

    causes: dict[str, list[str]] = field(default_factory=dict)
    inflation: np.ndarray = field(default_factory=lambda: np.ones(6))
    extra: np.ndarray = field(default_factory=lambda: np.zeros(6))
    values: dict[str, float] = field(default_factory=dict)

    @property
    def consistent(self) -> bool:
        return not self.causes

    def summary(self) -> str:
        """One line naming each property and cause, e.g. ``mass: baseline drift 0.21 N ...``."""
        return "; ".join(f"{p}: {', '.join(c)}" for p, c in self.causes.items()) or "rig consistent"


def rig_signals(evidence: np.ndarray) -> dict[str, float]:
    """The tactile signals of an evidence vector (NUM_EVIDENCE,) the check compares, N:
    ``noise_n``, ``drift_n``, ``offset_n`` (NaN where the episode did not show them yet)."""
    return {key: float(evidence[i]) for key, i in _SIGNALS}


def texture_unreferenced(evidence: np.ndarray) -> bool:
    """Frames were read for texture, none of them with both scene references usable."""
    return bool(evidence[_I_FRAMES] > 0 and evidence[_I_REF_FRAMES] == 0)


def check_rig(evidence: np.ndarray, outside: dict[str, float], mass: float,
              reference: dict[str, float] | None = None, covered: dict[str, float] | None = None,
              beyond: dict[str, tuple[int, int]] | None = None) -> RigCheck:
    """`evidence` (NUM_EVIDENCE,), `outside` the read-out's :meth:`.readout.EvidenceReadout.outside_training`
    of it, `mass` the current mass estimate (kg, for the drift's share of the load), `beyond` its
    :meth:`.readout.EvidenceReadout.beyond_measured` (None: not checked). A signal above
    `reference` (default :data:`REFERENCE`, the rig the model was calibrated on) is named; above
    `covered` (default :data:`LIMITS`, what its std was trained to cover) it also widens the std."""
    ref = dict(REFERENCE, **(reference or {}))
    cov = dict(LIMITS, **(covered or {}))
    out = RigCheck()
    vals = rig_signals(evidence)
    out.values = dict(vals)

    def flag(prop: str, cause: str, factor: float = 1.0, extra: float = 0.0) -> None:
        out.causes.setdefault(prop, []).append(cause)
        j = PROPERTY_NAMES.index(prop)
        out.inflation[j] = max(out.inflation[j], factor)
        out.extra[j] = max(out.extra[j], extra)

    if texture_unreferenced(evidence) and not ref.get("unreferenced_texture", 0.0):
        if math.isfinite(float(evidence[_I_REF_LOW])):
            flag("visual_texture", "background reference unusable (clipped, dark or off): texture corrected for "
                                   "the camera's gain only, std widened", extra=GAIN_ONLY_TEXTURE_STD)
        else:
            flag("visual_texture", "no usable scene reference in view (missing, too dark or clipped): texture "
                                   "read in this camera's own gray levels, std widened", extra=UNREFERENCED_TEXTURE_STD)
    for prop, excess in outside.items():
        if excess > cov["out_of_range"]:
            flag(prop, f"evidence {excess:.0%} of its training span outside the training range (extrapolated)",
                 OUT_OF_RANGE_INFLATION)
    for prop, (n, most) in (beyond or {}).items():
        if prop in _LENGTH_SENSITIVE and n > ref.get("grasp_windows", 0.0):
            flag(prop, f"loading curve of {n} windows, longer than the {most} its std was measured on: std widened",
                 LONG_EVIDENCE_INFLATION)
    for key, v in vals.items():
        if not (math.isfinite(v) and v > ref[key]):
            continue
        what = _WHAT[key].format(v=v)
        beyond = v > cov[key]
        note = (f"beyond the trained range ({cov[key]:.3g} N): std widened" if beyond else
                f"above the calibration rig's {ref[key]:.3g} N, inside the trained range")
        for prop in _AFFECTS[key]:
            factor, extra = 1.0, 0.0
            if beyond and key == "drift_n" and prop == "mass":
                extra = v * math.sqrt(PILLAR_AXES) / G
            elif beyond:
                factor = OFFSET_INFLATION if key == "offset_n" else NOISE_INFLATION
            flag(prop, f"{what} ({note})", factor, extra)
    return out


def apply_check(std: np.ndarray, check: RigCheck) -> np.ndarray:
    """(6,) the std widened by the check's inflation and extra error."""
    return np.hypot(np.asarray(std, np.float64) * check.inflation, check.extra)
