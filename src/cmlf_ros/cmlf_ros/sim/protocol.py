"""Interaction configurations and the protocol timeline (docs/design.md section 5).

16 configurations = 4 grip forces x 4 speed levels; config_id = 4 * force_level + speed_level.

  grip force (mean normal force target per sensor)  2.5, 2.833, 3.167, 3.5 N
  lift velocity v_z                                  0.010, 0.015, 0.020, 0.025 m/s (arm limit 25 mm/s)
  rotation velocity v_beta                           0.10, 0.15, 0.20, 0.25 rad/s

Protocol after palpation onset t0 (seconds, scaled by duration_scale):
  PALPATION 4.0  approach to the grasp pose (2.0), light press to 0.3 N and release (never shortened)
  GRASP     4.0  fingers close at 5 mm/s until the mean normal force reaches the grip force, then hold
  LIFT      6.0  0.5 hold, lift at v_z for 5.0 (0.25 s acceleration ramps), 0.5 hold
  ROTATE    9.0  about the grasp axis: +w 2 s, -w 4 s, +w 2 s (0.15 s ramps), 1.0 settle
  PLACE    10.0  lower back (5.0), settle (1.0), open (1.5), retract (2.5)
then IDLE. 33 s after t0, so the 99 filter steps (t_98 = t0 + 32.67 s) fall inside.
Before t0 there is an IDLE lead-in of 1.5 s with the shape-exploration point clouds.
"""
from __future__ import annotations

from dataclasses import dataclass

from ..core.phases import GRASP, LIFT, PALPATION, PLACE, ROTATE


GRIP_FORCES: tuple[float, ...] = (2.5, 2.5 + 1.0 / 3.0, 2.5 + 2.0 / 3.0, 3.5)
LIFT_VELOCITIES: tuple[float, ...] = (0.010, 0.015, 0.020, 0.025)
ROTATION_VELOCITIES: tuple[float, ...] = (0.10, 0.15, 0.20, 0.25)

LEAD_IN_S = 1.5
LEAD_OUT_S = 0.5
PHASE_DURATIONS_S: tuple[tuple[int, float], ...] = (
    (PALPATION, 4.0), (GRASP, 4.0), (LIFT, 6.0), (ROTATE, 9.0), (PLACE, 10.0))
INTERACTION_S = sum(d for _, d in PHASE_DURATIONS_S)   # 33.0


@dataclass(frozen=True)
class InteractionConfig:
    config_id: int
    grip_force: float
    speed_level: int
    lift_velocity: float
    rotation_velocity: float

    @property
    def force_level(self) -> int:
        return self.config_id // 4


def configurations() -> list[InteractionConfig]:
    return [InteractionConfig(config_id=4 * f + s, grip_force=GRIP_FORCES[f], speed_level=s,
                              lift_velocity=LIFT_VELOCITIES[s], rotation_velocity=ROTATION_VELOCITIES[s])
            for f in range(4) for s in range(4)]


_CONFIGS = tuple(configurations())


def get_config(i: int) -> InteractionConfig:
    try:
        ii = int(i)
        if ii != i or not 0 <= ii < len(_CONFIGS):
            raise ValueError
    except (TypeError, ValueError):
        raise ValueError(f"unknown configuration {i!r}; valid configurations: 0..{len(_CONFIGS) - 1} "
                         f"({', '.join(str(c.config_id) for c in _CONFIGS)})") from None
    return _CONFIGS[ii]


PHASE_SCALE_RANGE: tuple[float, float] = (0.7, 1.5)   # a rig's phases, relative to the nominal ones


def random_phase_scale(rng, lo: float = PHASE_SCALE_RANGE[0], hi: float = PHASE_SCALE_RANGE[1]) -> tuple[float, ...]:
    """Five factors (PALPATION..PLACE), each uniform in [lo, hi]: a protocol of another rig
    (``simulate_episode(..., phase_scale=...)``; GRASP keeps at least 3.5 s, see trajectory)."""
    return tuple(float(x) for x in rng.uniform(lo, hi, 5))
