"""Does the rig match what the read-out was calibrated for? (``rig_consistency``, ROS-free.)

The read-out is trained across the documented range of rigs (``docs/rigs.md``), or calibrated on
one rig (``rig_calibration.json``). Each episode's own evidence shows where its rig lies:

* **out of range**: a basis column of a property's read-out outside its training range (the
  read-out clamps it, so the number it gives is an extrapolation): that property;
* **tactile noise**: the unloaded noise of the summed normal force above what the calibration
  saw: stiffness (the contact threshold rises with it) and friction;
* **drift**: the unloaded reading after the release differs from the tare before the grasp by
  more than the calibration saw: the held load, so mass and friction, carried that offset;
* **tare offset**: the sensors read far from zero before the episode's tare (an informative
  warning: the suite re-tares, but a rig that leaves such offsets usually drifts).

Where a check fails, the property's std widens by the error the check implies (the drift's
share of the load, or a fixed factor) and the cause is named. The limits of a model trained
across rigs are the documented range's; a calibration stores its own rig's values.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .evidence import index

G = 9.81
PROPERTY_NAMES: tuple[str, ...] = ("shape", "size", "visual_texture", "stiffness", "mass", "friction")
# the documented range's worst case (docs/rigs.md): smoothed summed-normal noise, RMS drift per
# pillar-axis over a 35 s episode, the raw offset before the tare
LIMITS = {"noise_n": 0.25, "drift_n": 0.025 * math.sqrt(35.0), "offset_n": 0.15, "out_of_range": 0.10}
NOISE_INFLATION = 1.5
OUT_OF_RANGE_INFLATION = 2.0
PILLAR_AXES = 2 * 9       # per axis, both sensors: the summed load adds 18 independent drifts
_I_NOISE, _I_DRIFT, _I_OFFSET = index("tare_noise_n"), index("drift_n"), index("tare_offset_n")


@dataclass
class RigCheck:
    """One step's verdict: `causes` maps a property name to why its rig looks uncalibrated;
    `inflation` (6,) the factor its std is widened by (1 = consistent) and `extra` (6,) SI an
    error it adds in quadrature."""

    causes: dict[str, list[str]] = field(default_factory=dict)
    inflation: np.ndarray = field(default_factory=lambda: np.ones(6))
    extra: np.ndarray = field(default_factory=lambda: np.zeros(6))
    values: dict[str, float] = field(default_factory=dict)

    @property
    def consistent(self) -> bool:
        return not self.causes

    def summary(self) -> str:
        """One line naming each property and cause, e.g. ``mass: drift 0.21 N (limit 0.15 N)``."""
        return "; ".join(f"{p}: {', '.join(c)}" for p, c in self.causes.items()) or "rig consistent"


def check_rig(evidence: np.ndarray, outside: dict[str, float], mass: float,
              limits: dict[str, float] | None = None) -> RigCheck:
    """`evidence` (NUM_EVIDENCE,), `outside` the read-out's :meth:`.readout.EvidenceReadout.outside_training`
    of it, `mass` the current mass estimate (kg, for the drift's share of the load), `limits`
    (default :data:`LIMITS`) what the calibration saw."""
    lim = dict(LIMITS, **(limits or {}))
    out = RigCheck()
    noise, drift, offset = (float(evidence[i]) for i in (_I_NOISE, _I_DRIFT, _I_OFFSET))
    out.values = {"noise_n": noise, "drift_n": drift, "offset_n": offset}

    def flag(prop: str, cause: str, factor: float = 1.0, extra: float = 0.0) -> None:
        out.causes.setdefault(prop, []).append(cause)
        j = PROPERTY_NAMES.index(prop)
        out.inflation[j] = max(out.inflation[j], factor)
        out.extra[j] = max(out.extra[j], extra)

    for prop, excess in outside.items():
        if excess > lim["out_of_range"]:
            flag(prop, f"evidence {excess:.0%} of its training span outside the training range (extrapolated)",
                 OUT_OF_RANGE_INFLATION)
    if noise > lim["noise_n"]:
        for prop in ("stiffness", "friction"):
            flag(prop, f"tactile noise {noise:.3g} N (calibrated for <= {lim['noise_n']:.3g} N)", NOISE_INFLATION)
    if math.isfinite(drift) and drift > lim["drift_n"]:
        load_error_kg = drift * math.sqrt(PILLAR_AXES) / G
        flag("mass", f"baseline drift {drift:.3g} N per pillar-axis over the grasp "
                     f"(calibrated for <= {lim['drift_n']:.3g} N)", extra=load_error_kg)
        flag("friction", f"baseline drift {drift:.3g} N per pillar-axis", 1.0 + load_error_kg / max(abs(mass), 0.05))
    if offset > lim["offset_n"]:
        out.causes.setdefault("touch", []).append(
            f"sensors read {offset:.3g} N RMS unloaded before the tare (re-tared; expect drift)")
    return out


def apply_check(std: np.ndarray, check: RigCheck) -> np.ndarray:
    """(6,) the std widened by the check's inflation and extra error."""
    return np.hypot(np.asarray(std, np.float64) * check.inflation, check.extra)
