"""The time grid of an episode, the prescribed tool motion, and the poses that result from it.

Time: 600 Hz simulation grid stamp_i = t0 + (i * 1e9) // 600 (i < 0 in the lead-in);
every other stream is a subsample of it (camera / action 30 Hz: every 20th, mocap
120 Hz: every 5th, gripper 100 Hz: every 6th), so t0 and every filter step t_k lie
on the camera grid.

The tool motion is prescribed in the P frame: tool0 at the grasp point, z down (the
approach axis), rotation beta about tool y (the grasp axis). The object's motion in that
plane comes from dynamics.py; `episode_poses` turns both into world poses.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..core.phases import GRASP, LIFT, PALPATION, PLACE, ROTATE
from .protocol import InteractionConfig
from .scene import Placement, rot_y

NS = 1_000_000_000
SIM_RATE = 600
CAMERA_RATE = 30
GRIPPER_RATE = 100
MOCAP_RATE = 120
T0_NS = 1_760_000_000 * NS      # palpation onset of every simulated episode (2025-10-09T08:53:20Z)
APPROACH_HEIGHT = 0.07          # m, pre-grasp height of the TCP above the grasp point


def smoothstep(x):
    """3x^2 - 2x^3 of x clipped to [0, 1] (scalar or array)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def trapezoid(t, ta, tb, v, ramp):
    """Velocity profile over times t (s): 0 outside [ta, tb], v in between, linear ramps of `ramp` s."""
    ramp = max(min(ramp, (tb - ta) / 2.0), 1e-6)
    return v * np.clip(np.minimum(t - ta, tb - t) / ramp, 0.0, 1.0) * ((t >= ta) & (t <= tb))


GRASP_MIN_S = 3.5   # the fingers close at 5 mm/s and must reach the grip force


def phase_durations(duration_scale: float, phase_scale: tuple[float, ...] | None = None) -> list[tuple[int, float]]:
    """(phase, seconds) of the protocol, PALPATION to PLACE, for a protocol shortened by duration_scale;
    `phase_scale` (5 factors, PALPATION..PLACE) lengthens or shortens each phase (a rig's own protocol)."""
    s = float(duration_scale)
    f = tuple(phase_scale) if phase_scale is not None else (1.0,) * 5
    if len(f) != 5 or min(f) <= 0:
        raise ValueError(f"phase_scale: 5 positive factors (PALPATION..PLACE) expected, got {phase_scale!r}")
    # palpation and grasp keep (almost) their full length: finger speeds are physical
    return [(PALPATION, 4.0 * f[0]), (GRASP, max(GRASP_MIN_S, 4.0 * s * f[1])), (LIFT, 6.0 * s * f[2]),
            (ROTATE, 9.0 * s * f[3]), (PLACE, 10.0 * s * f[4])]


@dataclass(frozen=True)
class Timeline:
    """The 600 Hz grid of one episode.

    durs: (phase, s) per protocol phase; bounds (6,) phase boundaries in s after t0; lead: the
    lead-in before t0 (s); idx (T,) grid indices (negative in the lead-in), stamps (T,) int64 ns,
    t (T,) s after t0, phase (T,) uint8 phase per sample; dt = 1 / SIM_RATE s.
    """

    durs: list
    bounds: np.ndarray
    lead: float
    i_first: int
    idx: np.ndarray
    stamps: np.ndarray
    t: np.ndarray
    phase: np.ndarray
    dt: float

    @property
    def size(self) -> int:
        return int(self.idx.size)


def make_timeline(duration_scale: float, phase_scale: tuple[float, ...] | None = None) -> Timeline:
    """The grid from 1.5 s before palpation onset (less for short protocols) to 0.5 s after PLACE."""
    durs = phase_durations(duration_scale, phase_scale)
    bounds = np.cumsum([0.0] + [d for _, d in durs])           # b0..b5 (s after t0)
    lead = 1.5 if duration_scale >= 1.0 else max(0.6, 1.5 * duration_scale)
    lead_out = 0.5
    i_first = -int(round(lead * SIM_RATE))
    i_last = int(math.ceil((bounds[-1] + lead_out) * SIM_RATE))
    idx = np.arange(i_first, i_last + 1, dtype=np.int64)
    stamps = T0_NS + (idx * NS) // SIM_RATE
    t = idx / SIM_RATE
    phase = np.zeros(idx.size, dtype=np.uint8)
    for (ph, _), a, b in zip(durs, bounds[:-1], bounds[1:]):
        phase[(t >= a) & (t < b)] = ph
    return Timeline(durs=durs, bounds=bounds, lead=lead, i_first=i_first, idx=idx, stamps=stamps, t=t,
                    phase=phase, dt=1.0 / SIM_RATE)


@dataclass(frozen=True)
class ToolPlan:
    """The prescribed tool motion on the grid (P frame, z down), before contact changes it.

    cgz (T,) m TCP displacement along tool z; retract (T,) m the retreat after PLACE; vb (T,)
    rad/s and beta (T,) rad the rotation about tool y; lift_distance m; t_press / t_open s after
    t0: when the palpation press starts and when the fingers open in PLACE.
    """

    cgz: np.ndarray
    retract: np.ndarray
    vb: np.ndarray
    beta: np.ndarray
    lift_distance: float
    t_press: float
    t_open: float


def plan_tool_motion(tl: Timeline, config: InteractionConfig) -> ToolPlan:
    """Approach, lift at config.lift_velocity, rotate +w / -w / +w, lower and retract."""
    t, dt = tl.t, tl.dt
    b_palp, b_grasp, b_lift, b_rot, b_place = tl.bounds[:5]
    D_palp, D_lift, D_rot, D_place = tl.durs[0][1], tl.durs[2][1], tl.durs[3][1], tl.durs[4][1]
    ramp_l = 0.25
    t_l0, t_l1 = b_lift + D_lift / 12, b_lift + 11 * D_lift / 12
    vz_up = trapezoid(t, t_l0, t_l1, config.lift_velocity, ramp_l)
    lift_dist = config.lift_velocity * (t_l1 - t_l0 - min(ramp_l, (t_l1 - t_l0) / 2))
    T_low = 0.5 * D_place
    ramp_d = min(ramp_l, T_low / 2)
    v_low = lift_dist / (T_low - ramp_d)
    vz_up = vz_up - trapezoid(t, b_place, b_place + T_low, v_low, ramp_d)
    cgz = -np.cumsum(vz_up) * dt                                   # z down
    approach = APPROACH_HEIGHT * (1.0 - smoothstep((t - b_palp) / (0.5 * D_palp)))
    t_retract = b_place + 0.75 * D_place
    retract = APPROACH_HEIGHT * smoothstep((t - t_retract) / (0.25 * D_place))
    cgz = cgz - approach * (t < b_grasp)
    T_r = 8.0 / 9.0 * D_rot
    w = config.rotation_velocity
    r_r = min(0.15, T_r / 16)
    seg = T_r / 4
    w_mid = w * (2 * seg - 2 * r_r) / (2 * seg - r_r)
    vb = (trapezoid(t, b_rot, b_rot + seg, w, r_r) - trapezoid(t, b_rot + seg, b_rot + 3 * seg, w_mid, r_r)
          + trapezoid(t, b_rot + 3 * seg, b_rot + T_r, w, r_r))
    beta = np.cumsum(vb) * dt
    beta[t >= b_place] = 0.0
    return ToolPlan(cgz=cgz, retract=retract, vb=vb, beta=beta, lift_distance=lift_dist,
                    t_press=b_palp + 0.5 * D_palp, t_open=b_place + 0.6 * D_place)


def _canon(q: np.ndarray) -> np.ndarray:
    """Quaternions (N, 4) xyzw with qw >= 0."""
    return np.where(q[:, 3:4] < 0, -q, q)


class EpisodePoses:
    """World poses of the tool and the object on the grid, from the plan and the simulated motion.

    gz (T,) m: the TCP displacement along tool z as simulated (the plan, held where the object
    rests on the table); obj_motion (T, 3): COM x, z (m, P frame) and the object's tilt theta (rad)
    about tool y.
    """

    def __init__(self, tl: Timeline, plan: ToolPlan, place: Placement, gz: np.ndarray, obj_motion: np.ndarray):
        self.tl, self.plan, self.place, self.obj_motion = tl, plan, place, obj_motion
        R_tool0, p_g0, R_obj0 = place.R_tool0, place.p_g0, place.R_obj0
        rcx, rcz = (R_tool0.T @ R_obj0 @ place.r_c_obj)[[0, 2]]          # centre -> COM
        self.gz = gz
        self.tool_pos = p_g0[None, :] + gz[:, None] * R_tool0[:, 2][None, :]
        self.vz_up = np.concatenate([[0.0], -np.diff(gz) * SIM_RATE])
        cth, sth = np.cos(obj_motion[:, 2]), np.sin(obj_motion[:, 2])
        cx = obj_motion[:, 0] - (cth * rcx + sth * rcz)
        cz = obj_motion[:, 1] - (-sth * rcx + cth * rcz)
        self.obj_pos = (p_g0[None, :] + cx[:, None] * R_tool0[:, 0][None, :]
                        + cz[:, None] * R_tool0[:, 2][None, :])
        self._rot_tool0 = Rotation.from_matrix(R_tool0)
        self._rot_obj0 = Rotation.from_matrix(R_obj0)

    def sample(self, rate_hz: int) -> np.ndarray:
        """Grid positions (int indices into the grid) of a stream at rate_hz (a divisor of SIM_RATE)."""
        return np.nonzero(self.tl.idx % (SIM_RATE // rate_hz) == 0)[0]

    def tool_T(self, i: int) -> np.ndarray:
        """Pose (4, 4) world <- tool0 at grid position i."""
        Tm = np.eye(4)
        Tm[:3, :3] = self.place.R_tool0 @ rot_y(self.plan.beta[i])
        Tm[:3, 3] = self.tool_pos[i]
        return Tm

    def obj_T(self, i: int) -> np.ndarray:
        """Pose (4, 4) world <- object at grid position i."""
        R_tool0 = self.place.R_tool0
        Tm = np.eye(4)
        Tm[:3, :3] = R_tool0 @ rot_y(self.obj_motion[i, 2]) @ R_tool0.T @ self.place.R_obj0
        Tm[:3, 3] = self.obj_pos[i]
        return Tm

    def tool_poses(self, sel: np.ndarray) -> np.ndarray:
        """(len(sel), 7) [x y z qx qy qz qw] world <- tool0."""
        ey = np.array([0.0, 1.0, 0.0])
        rot = self._rot_tool0 * Rotation.from_rotvec(self.plan.beta[sel, None] * ey[None, :])
        return np.concatenate([self.tool_pos[sel], _canon(rot.as_quat())], axis=1)

    def object_poses(self, sel: np.ndarray) -> np.ndarray:
        """(len(sel), 7) [x y z qx qy qz qw] world <- object (noise free)."""
        ey = np.array([0.0, 1.0, 0.0])
        rot = (self._rot_tool0 * Rotation.from_rotvec(self.obj_motion[sel, 2][:, None] * ey[None, :])
               * self._rot_tool0.inv() * self._rot_obj0)
        return np.concatenate([self.obj_pos[sel], _canon(rot.as_quat())], axis=1)
