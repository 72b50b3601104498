"""Simulate one grasp-lift-rotate episode: all streams of DESIGN.md section 3 in memory.

Frames and conventions
  world   z up, table top at z = 0; the object stands near (0.55, 0, 0) (+-2 cm, yaw
          25..55 deg), the camera looks along +x from (0, 0, 0.28) towards (0.55, 0, 0.15),
          fx = fy = 320 px at 640 x 240 (90 x 41 deg).
  object  at the object's centre, z up; the grasp axis is object y.
  tool0   gripper TCP between the finger tips; z = approach direction (world down at
          the start), y = finger closing axis = grasp axis (rotation axis of ROTATE),
          x = y cross z. Left finger sits at tool -y, right finger at tool +y.
  tactile_left / tactile_right
          z = sensor normal pointing out of the pad into the object (left: +tool y,
          right: -tool y); y = -tool z (world up while the tool is not rotated) for
          both; x = y cross z (left: +tool x, right: -tool x). Pillar i at
          x = (i % 3 - 1) * 4.5 mm, y = (1 - i // 3) * 4.5 mm. Forces are the forces
          ON the pillars: fz > 0 compression; while the object hangs in the grasp
          fy < 0 (its weight pulls the pillar tips down).
  camera_color_optical_frame  REP 103 optical (z forward, x right, y down).

Time: 600 Hz simulation grid stamp_i = t0 + (i * 1e9) // 600 (i < 0 in the lead-in);
every other stream is a subsample of it (camera / action 30 Hz: every 20th, mocap
120 Hz: every 5th, gripper 100 Hz: every 6th), so t0 and every filter step t_k lie
on the camera grid.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..core.step_grid import NUM_STEPS, step_times_ns
from .catalog import ObjectSpec
from .contact import (G_INF, K_PILLAR_T, K_PILLAR_Z, MU_KINETIC_RATIO, PILLAR_XY, TAU_RELAX, FoamContact,
                      contact_mu, distribute_tangential)
from .protocol import (GRASP, IDLE, LIFT, PALPATION, PLACE, ROTATE, InteractionConfig)
from .render import Renderer, to_srgb

NS = 1_000_000_000
SIM_RATE = 600
CAMERA_RATE = 30
GRIPPER_RATE = 100
MOCAP_RATE = 120
T0_NS = 1_760_000_000 * NS      # palpation onset of every simulated episode (2025-10-09T08:53:20Z)
GRAVITY = 9.81
IMAGE_W, IMAGE_H = 640, 240
APPROACH_HEIGHT = 0.07          # m, pre-grasp height of the TCP above the grasp point
# camera (per trial: +-5 mm position and ~0.25 deg orientation jitter, published on /camera/pose)
CAMERA_EYE = np.array([0.0, 0.0, 0.28])
CAMERA_TARGET = np.array([0.55, 0.0, 0.15])
CAMERA_K = np.array([[320.0, 0.0, 319.5], [0.0, 320.0, 119.5], [0.0, 0.0, 1.0]])   # HFOV 90 deg, VFOV 41 deg

PHASE_IDLE, PHASE_PALPATION, PHASE_GRASP, PHASE_LIFT, PHASE_ROTATE, PHASE_PLACE = IDLE, PALPATION, GRASP, LIFT, ROTATE, PLACE


@dataclass
class CameraModel:
    width: int
    height: int
    K: np.ndarray
    T_world_cam: np.ndarray
    frame_id: str = "camera_color_optical_frame"


@dataclass
class TactileStream:
    sensor_id: int
    frame_id: str
    stamps_ns: np.ndarray
    pillar_disp: np.ndarray
    pillar_force: np.ndarray
    in_contact: np.ndarray
    slip_state: np.ndarray
    global_force: np.ndarray
    global_torque: np.ndarray
    is_contact: np.ndarray


@dataclass
class Episode:
    obj: ObjectSpec
    config: InteractionConfig
    seed: int
    repetition: int
    t0_ns: int
    camera: CameraModel
    frame_stamps_ns: np.ndarray
    color: np.ndarray
    depth: np.ndarray
    true_mask: np.ndarray
    clouds: list
    gripper_stamps_ns: np.ndarray
    gripper_pose: np.ndarray
    action_stamps_ns: np.ndarray
    action: np.ndarray
    phase: np.ndarray
    tactile: tuple
    mocap_stamps_ns: np.ndarray
    object_pose: np.ndarray
    info: dict = field(default_factory=dict)   # simulator internals (true normal force, slip, ...) for tests

    @property
    def end_ns(self) -> int:
        return int(self.tactile[0].stamps_ns[-1])


# --------------------------------------------------------------------------- helpers
def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _trapezoid(t, ta, tb, v, ramp):
    ramp = max(min(ramp, (tb - ta) / 2.0), 1e-6)
    return v * np.clip(np.minimum(t - ta, tb - t) / ramp, 0.0, 1.0) * ((t >= ta) & (t <= tb))


def _Ry(b):
    c, s = math.cos(b), math.sin(b)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _Rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _look_at(eye, target):
    f = target - eye
    f = f / np.linalg.norm(f)
    right = np.cross(f, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    T = np.eye(4)
    T[:3, :3] = np.stack([right, down, f], axis=1)
    T[:3, 3] = eye
    return T


def _small_rotation(rng, sigma):
    w = rng.normal(0.0, sigma, 3)
    return cv2.Rodrigues(w.reshape(3, 1))[0]


def phase_durations(duration_scale: float) -> list[tuple[int, float]]:
    s = float(duration_scale)
    # palpation and grasp keep (almost) their full length: finger speeds are physical
    return [(PALPATION, 4.0), (GRASP, max(3.5, 4.0 * s)), (LIFT, 6.0 * s),
            (ROTATE, 9.0 * s), (PLACE, 10.0 * s)]


# --------------------------------------------------------------------------- simulation
def simulate_episode(obj: ObjectSpec, config: InteractionConfig, seed: int, repetition: int = 0, *,
                     frame_rate_hz: float = 30.0, duration_scale: float = 1.0) -> Episode:
    """Simulate one episode. frame_rate_hz 30 (the camera) or 3 (frames only at the step times t_k)."""
    if frame_rate_hz not in (30.0, 3.0, 30, 3):
        raise ValueError(f"frame_rate_hz must be 30 (camera rate) or 3 (step grid), got {frame_rate_hz}")
    if not 0.05 <= duration_scale <= 1.0:
        raise ValueError(f"duration_scale must be in [0.05, 1], got {duration_scale}")
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, obj.index, config.config_id, int(repetition)])
    s_place, s_phys, s_tact, s_vis, s_cloud = ss.spawn(5)
    rng_place = np.random.default_rng(s_place)
    rng_phys = np.random.default_rng(s_phys)

    # ---------------------------------------------------------------- timeline
    durs = phase_durations(duration_scale)
    bounds = np.cumsum([0.0] + [d for _, d in durs])           # b0..b5 (s after t0)
    lead = 1.5 if duration_scale >= 1.0 else max(0.6, 1.5 * duration_scale)
    lead_out = 0.5
    i_first = -int(round(lead * SIM_RATE))
    i_last = int(math.ceil((bounds[-1] + lead_out) * SIM_RATE))
    idx = np.arange(i_first, i_last + 1, dtype=np.int64)
    stamps = T0_NS + (idx * NS) // SIM_RATE
    t = idx / SIM_RATE
    T = idx.size
    dt = 1.0 / SIM_RATE
    phase = np.zeros(T, dtype=np.uint8)
    for (ph, _), a, b in zip(durs, bounds[:-1], bounds[1:]):
        phase[(t >= a) & (t < b)] = ph
    b_palp, b_grasp, b_lift, b_rot, b_place, b_end = bounds[0], bounds[1], bounds[2], bounds[3], bounds[4], bounds[5]
    D_palp, D_lift, D_rot, D_place = durs[0][1], durs[2][1], durs[3][1], durs[4][1]

    # ---------------------------------------------------------------- placement (per trial)
    a1, a2, a3 = obj.half_extents()
    height = obj.height
    psi = math.radians(rng_place.uniform(25.0, 55.0))
    centre0 = np.array([0.55 + rng_place.uniform(-0.02, 0.02), rng_place.uniform(-0.025, 0.025), height / 2])
    R_obj0 = _Rz(psi)
    z_gc = rng_place.uniform(0.004, 0.014)                        # grasp point above the centre
    ex = rng_place.normal(0.0, 0.0015)                            # grasp offset along object x
    r_g_obj = np.array([ex, 0.0, z_gc])
    r_c_obj = np.array([rng_place.normal(0.0, 0.0015), 0.0, -rng_place.uniform(0.006, 0.012)])  # COM offset
    w_obj = 2 * a2 + rng_place.normal(0.0, 0.0004)
    g_axis = R_obj0[:, 1]
    up = np.array([0.0, 0.0, 1.0])
    R_tool0 = np.stack([np.cross(g_axis, -up), g_axis, -up], axis=1)
    p_g0 = centre0 + R_obj0 @ r_g_obj                             # world grasp point (TCP at grasp)
    # camera
    eye = CAMERA_EYE + rng_place.normal(0.0, 0.005, 3)
    T_cam = _look_at(eye, CAMERA_TARGET)
    T_cam[:3, :3] = T_cam[:3, :3] @ _small_rotation(rng_place, 0.004)
    K = CAMERA_K.copy()
    camera = CameraModel(IMAGE_W, IMAGE_H, K, T_cam)

    # ---------------------------------------------------------------- physical parameters (per trial)
    E = obj.stiffness * (1.0 + rng_phys.normal(0.0, 0.03))
    mu_s = contact_mu(obj.friction) * (1.0 + rng_phys.normal(0.0, 0.04))
    mu_k = MU_KINETIC_RATIO * mu_s
    m = obj.mass
    contacts = [FoamContact(obj, E, offset=tuple(rng_phys.normal(0.0, 0.0015, 2)),
                            tilt=tuple(rng_phys.normal(0.0, 0.004, 2)) if obj.shape not in ("cylinder", "ellipsoid") else (0.0, 0.0))
                for _ in range(2)]
    fc = contacts[0]
    share_left = float(np.clip(rng_phys.normal(0.5, 0.02), 0.44, 0.56))
    k_finger = 1.0 / (1.0 / (9 * K_PILLAR_T) + 1.0 / (3.2 * E))
    K_lin = 2 * k_finger
    kappa = 0.6
    I_com = m * ((2 * a1) ** 2 + height ** 2) / 12.0
    c_lin = 2 * 0.5 * math.sqrt(K_lin * m)
    c_rot = 2 * 0.5 * math.sqrt(kappa * I_com)
    F_grip = config.grip_force

    # ---------------------------------------------------------------- prescribed tool trajectory (P frame: tool0 at grasp, z down)
    ramp_l = 0.25
    t_l0, t_l1 = b_lift + D_lift / 12, b_lift + 11 * D_lift / 12
    vz_up = _trapezoid(t, t_l0, t_l1, config.lift_velocity, ramp_l)
    lift_dist = config.lift_velocity * (t_l1 - t_l0 - min(ramp_l, (t_l1 - t_l0) / 2))
    T_low = 0.5 * D_place
    ramp_d = min(ramp_l, T_low / 2)
    v_low = lift_dist / (T_low - ramp_d)
    vz_up = vz_up - _trapezoid(t, b_place, b_place + T_low, v_low, ramp_d)
    cgz = -np.cumsum(vz_up) * dt                                   # z down
    approach = APPROACH_HEIGHT * (1.0 - _smoothstep((t - b_palp) / (0.5 * D_palp)))
    t_retract = b_place + 0.75 * D_place
    retract = APPROACH_HEIGHT * _smoothstep((t - t_retract) / (0.25 * D_place))
    cgz = cgz - approach * (t < b_grasp)
    retract_l = retract.tolist()
    T_r = 8.0 / 9.0 * D_rot
    w = config.rotation_velocity
    r_r = min(0.15, T_r / 16)
    seg = T_r / 4
    w_mid = w * (2 * seg - 2 * r_r) / (2 * seg - r_r)
    vb = (_trapezoid(t, b_rot, b_rot + seg, w, r_r) - _trapezoid(t, b_rot + seg, b_rot + 3 * seg, w_mid, r_r)
          + _trapezoid(t, b_rot + 3 * seg, b_rot + T_r, w, r_r))
    beta = np.cumsum(vb) * dt
    beta[t >= b_place] = 0.0
    t_open = b_place + 0.6 * D_place
    t_press = b_palp + 0.5 * D_palp

    # ---------------------------------------------------------------- contact dynamics loop (600 Hz)
    d_open, d_pre = w_obj + 0.024, w_obj + 0.008
    rx_o, rz_o = (R_tool0.T @ R_obj0 @ (r_g_obj - r_c_obj))[[0, 2]]   # COM -> grasp point, P coords at theta 0
    rcx, rcz = (R_tool0.T @ R_obj0 @ r_c_obj)[[0, 2]]                  # centre -> COM
    com0 = R_tool0.T @ (centre0 + R_obj0 @ r_c_obj - p_g0)
    ox, oz = float(com0[0]), float(com0[2])
    oz_rest = oz
    vx = vz = th = om = 0.0
    resting = True
    qx = qz = qth = 0.0
    slipping = False
    in_contact = False
    h_relax = 0.0
    Fe_prev = 0.0
    decay = math.exp(-dt / TAU_RELAX)
    d = d_open
    F_target = F_grip
    F_cap = 3.0 * F_grip
    mode = "open"
    hold_until = 0.0
    relx_p = relz_p = relth_p = 0.0
    ratio_k = MU_KINETIC_RATIO
    cgz_l = cgz.tolist()
    beta_l = beta.tolist()
    t_l = t.tolist()
    ph_l = phase.tolist()
    rec_d = np.empty(T)
    rec_delta = np.empty(T)
    rec_N = np.empty(T)
    rec_F = np.empty((T, 2))
    rec_tau = np.empty(T)
    rec_slip = np.zeros(T, dtype=bool)
    rec_obj = np.empty((T, 3))
    n_slip_events = 0
    # finger opening rates (m/s of the opening d): palpation press, grasp, re-grip after slip, release
    v_close, v_close_palp, v_regrip, v_open = 0.010, 0.025, 0.008, 0.030
    gz_hold = None
    rec_gz = np.empty(T)
    for i in range(T):
        ti = t_l[i]
        ph = ph_l[i]
        N = 0.0
        # --- finger position control
        if ti < t_press:
            d = d_open
        elif ph == PALPATION:
            if mode == "open":
                mode = "press"
            if mode == "press":
                d -= v_close_palp * dt
                if Fe_prev * G_INF + h_relax >= 0.3 or d < w_obj - 0.02:
                    mode, hold_until = "press_hold", ti + 0.2
            elif mode == "press_hold":
                if ti >= hold_until:
                    mode = "press_open"
            elif mode == "press_open":
                d = min(d + v_close_palp * dt, d_pre)
        elif ph == GRASP:
            if mode.startswith("press"):
                mode = "close"
                d = max(d, min(d, d_pre))
            if mode == "close":
                d -= v_close * dt
                if G_INF * Fe_prev + h_relax >= F_target:
                    mode = "hold"
        elif ph in (LIFT, ROTATE):
            if mode == "regrip":
                d -= v_regrip * dt
                if G_INF * Fe_prev + h_relax >= F_target:
                    mode = "hold"
        elif ph == PLACE:
            if ti >= t_open:
                d = min(d + v_open * dt, d_open)
        # --- normal force (foam + relaxation)
        delta = (w_obj - d) * 0.5
        if delta > 0.0:
            Fe = fc.force(delta)
            h_relax = h_relax * decay + (1.0 - G_INF) * (Fe - Fe_prev)
            N = G_INF * Fe + h_relax
            if N < 0.0:
                N = 0.0
            Fe_prev = Fe
        else:
            Fe_prev = 0.0
            h_relax = 0.0
            N = 0.0
        # --- tangential contact (elasto-plastic stick-slip) and object dynamics in the P plane
        b = beta_l[i]
        cb, sb = math.cos(b), math.sin(b)
        gz = cgz_l[i]
        if ph == PLACE:
            # lowering stops once the object rests on the table again
            if gz_hold is None and resting and ti < t_open:
                gz_hold = gz
            if gz_hold is not None:
                gz = gz_hold
            gz -= retract_l[i]
        elif ph == IDLE and ti > 0.0:
            gz = (gz_hold if gz_hold is not None else gz) - retract_l[i]
        ct, st = math.cos(th), math.sin(th)
        rwx = ct * rx_o + st * rz_o
        rwz = -st * rx_o + ct * rz_o
        px, pz = ox + rwx, oz + rwz - gz
        relx = cb * px - sb * pz
        relz = sb * px + cb * pz
        relth = th - b
        Fx = Fz = tau = 0.0
        if N > 1e-6:
            if not in_contact:
                qx, qz, qth = relx, relz, relth
                relx_p, relz_p, relth_p = relx, relz, relth
                in_contact = True
            ex_, ez_, eth = qx - relx, qz - relz, qth - relth
            Ntot = 2.0 * N
            Fs = mu_s * Ntot
            Ts = Fs * fc.reff(delta)
            fx_e, fz_e, t_e = K_lin * ex_, K_lin * ez_, kappa * eth
            index = math.sqrt((fx_e * fx_e + fz_e * fz_e) / (Fs * Fs) + (t_e * t_e) / (Ts * Ts))
            if slipping:
                if index <= ratio_k:
                    slipping = False
            elif index > 1.0:
                slipping = True
                if ph in (LIFT, ROTATE):
                    n_slip_events += 1
                    F_target = min(max(F_target, N) * 1.15, F_cap)
                    mode = "regrip"
            if slipping and ph in (LIFT, ROTATE):
                # incipient-slip reflex: keep raising the grip target while the grasp slips
                F_target = min(F_target + 2.0 * dt, F_cap)
                mode = "regrip"
            if slipping:
                sc = ratio_k / index
                ex_, ez_, eth = ex_ * sc, ez_ * sc, eth * sc
                qx, qz, qth = relx + ex_, relz + ez_, relth + eth
                Fx, Fz, tau = K_lin * ex_, K_lin * ez_, kappa * eth
            else:
                Fx = K_lin * ex_ - c_lin * (relx - relx_p) / dt
                Fz = K_lin * ez_ - c_lin * (relz - relz_p) / dt
                tau = kappa * eth - c_rot * (relth - relth_p) / dt
        else:
            in_contact = False
            slipping = False
        relx_p, relz_p, relth_p = relx, relz, relth
        Fpx = cb * Fx + sb * Fz
        Fpz = -sb * Fx + cb * Fz
        tau_tot = tau + (rwz * Fpx - rwx * Fpz)
        if resting:
            if Fpz + m * GRAVITY < 0.0:
                resting = False
            else:
                th *= 0.97
        if not resting:
            vx += Fpx / m * dt
            vz += (Fpz / m + GRAVITY) * dt
            om += tau_tot / I_com * dt
            ox += vx * dt
            oz += vz * dt
            th += om * dt
            if oz >= oz_rest and vz > 0.0:
                oz, vx, vz, om = oz_rest, 0.0, 0.0, 0.0
                resting = True
        rec_d[i] = d
        rec_gz[i] = gz
        rec_delta[i] = delta
        rec_N[i] = N
        rec_F[i, 0] = Fx
        rec_F[i, 1] = Fz
        rec_tau[i] = tau
        rec_slip[i] = slipping
        rec_obj[i, 0] = ox
        rec_obj[i, 1] = oz
        rec_obj[i, 2] = th

    # ---------------------------------------------------------------- poses
    cgz = rec_gz
    tool_pos = p_g0[None, :] + cgz[:, None] * R_tool0[:, 2][None, :]
    vz_up = np.concatenate([[0.0], -np.diff(cgz) * SIM_RATE])
    cth, sth = np.cos(rec_obj[:, 2]), np.sin(rec_obj[:, 2])
    cx = rec_obj[:, 0] - (cth * rcx + sth * rcz)
    cz = rec_obj[:, 1] - (-sth * rcx + cth * rcz)
    obj_pos = p_g0[None, :] + cx[:, None] * R_tool0[:, 0][None, :] + cz[:, None] * R_tool0[:, 2][None, :]

    from scipy.spatial.transform import Rotation

    ey = np.array([0.0, 1.0, 0.0])
    rot_tool0 = Rotation.from_matrix(R_tool0)
    rot_obj0 = Rotation.from_matrix(R_obj0)

    def rot_tool(sel):
        return rot_tool0 * Rotation.from_rotvec(beta[sel, None] * ey[None, :])

    def rot_obj(sel):
        return rot_tool0 * Rotation.from_rotvec(rec_obj[sel, 2][:, None] * ey[None, :]) * rot_tool0.inv() * rot_obj0

    def tool_T(i):
        Tm = np.eye(4)
        Tm[:3, :3] = R_tool0 @ _Ry(beta[i])
        Tm[:3, 3] = tool_pos[i]
        return Tm

    def obj_T(i):
        Tm = np.eye(4)
        Tm[:3, :3] = R_tool0 @ _Ry(rec_obj[i, 2]) @ R_tool0.T @ R_obj0
        Tm[:3, 3] = obj_pos[i]
        return Tm

    def _canon(q):
        return np.where(q[:, 3:4] < 0, -q, q)

    sel_g = np.nonzero(idx % (SIM_RATE // GRIPPER_RATE) == 0)[0]
    gripper_pose = np.concatenate([tool_pos[sel_g], _canon(rot_tool(sel_g).as_quat())], axis=1)
    sel_m = np.nonzero(idx % (SIM_RATE // MOCAP_RATE) == 0)[0]
    rng_m = np.random.default_rng(s_phys.spawn(1)[0])
    object_pose = np.concatenate([obj_pos[sel_m], _canon(rot_obj(sel_m).as_quat())], axis=1)
    object_pose[:, :3] += rng_m.normal(0.0, 0.0002, (sel_m.size, 3))
    sel_a = np.nonzero(idx % (SIM_RATE // CAMERA_RATE) == 0)[0]
    action = np.stack([rec_d[sel_a], vz_up[sel_a], vb[sel_a]], axis=1).astype(np.float32)

    # ---------------------------------------------------------------- tactile streams
    tactile = _tactile_streams(stamps, rec_delta, rec_N, rec_F, rec_tau, rec_slip, contacts, share_left, mu_s,
                               np.random.default_rng(s_tact))

    # ---------------------------------------------------------------- vision
    renderer = Renderer(obj, K, T_cam, IMAGE_W, IMAGE_H, table_phase=float(rng_place.uniform(0, 2 * np.pi)))
    gain = float(rng_place.uniform(0.92, 1.08))
    vis = _FrameMaker(renderer, gain, s_vis)
    if frame_rate_hz in (3, 3.0):
        n_steps = min(NUM_STEPS, int(math.floor(b_end * 3.0 + 1e-9)) + 1)
        frame_stamps = step_times_ns(T0_NS, n_steps)
        frame_n = np.arange(n_steps) * 10
    else:
        frame_n = idx[sel_a] // (SIM_RATE // CAMERA_RATE)
        frame_stamps = stamps[sel_a]
    F = frame_n.size
    color = np.empty((F, IMAGE_H, IMAGE_W, 3), dtype=np.uint8)
    depth = np.empty((F, IMAGE_H, IMAGE_W), dtype=np.float32)
    mask = np.zeros((F, IMAGE_H, IMAGE_W), dtype=bool)
    for f, n in enumerate(frame_n):
        i = int(n) * (SIM_RATE // CAMERA_RATE) - i_first
        color[f], depth[f], mask[f] = vis.frame(int(n), obj_T(i), tool_T(i), float(rec_d[i]))

    # ---------------------------------------------------------------- exploration clouds (before t0)
    rng_c = np.random.default_rng(s_cloud)
    T_obj0 = obj_T(0)
    clouds = []
    for j, frac in enumerate((0.2, 0.45, 0.7)):
        n_c = int(round((-lead + frac * lead) * CAMERA_RATE))
        st_c = T0_NS + (n_c * NS) // CAMERA_RATE
        clouds.append((int(st_c), _exploration_cloud(renderer, T_obj0, obj, j, rng_c)))

    info = {"sim_stamps_ns": stamps, "normal_force": rec_N, "closing_delta": rec_delta, "slipping": rec_slip,
            "contact_force": rec_F, "contact_torque": rec_tau, "finger_width": rec_d, "phase": phase,
            "mu_contact": mu_s, "stiffness_trial": E, "n_slip_events": n_slip_events, "lift_distance": lift_dist,
            "phase_bounds_s": bounds, "tool_beta": beta}
    return Episode(obj=obj, config=config, seed=int(seed), repetition=int(repetition), t0_ns=int(T0_NS),
                   camera=camera, frame_stamps_ns=np.asarray(frame_stamps, dtype=np.int64), color=color,
                   depth=depth, true_mask=mask, clouds=clouds,
                   gripper_stamps_ns=stamps[sel_g].astype(np.int64), gripper_pose=gripper_pose,
                   action_stamps_ns=stamps[sel_a].astype(np.int64), action=action,
                   phase=phase[sel_a].astype(np.uint8), tactile=tactile,
                   mocap_stamps_ns=stamps[sel_m].astype(np.int64), object_pose=object_pose, info=info)


# --------------------------------------------------------------------------- tactile
def _tactile_streams(stamps, delta, N, F, tau, slip, contacts, share_left, mu_s, rng):
    T = stamps.size
    out = []
    for sid, (name, share, sx) in enumerate((("tactile_left", share_left, 1.0), ("tactile_right", 1 - share_left, -1.0))):
        fcs = contacts[sid]
        Ns = 2.0 * N * share
        w = fcs.pillar_weights(delta)
        fz = Ns[:, None] * w
        f_lin = np.stack([-sx * F[:, 0] * share, F[:, 1] * share], axis=1)
        torque = -sx * tau * share
        ft, ratio, local = distribute_tangential(fz, f_lin, torque, mu_s, slip)
        inc = fz > 2e-3
        # slip state (Contactile convention)
        last = np.where(inc, np.arange(T)[:, None], -10 ** 9)
        last = np.maximum.accumulate(last, axis=0)
        recently = (np.arange(T)[:, None] - last) <= int(0.25 * SIM_RATE)
        state = np.where(recently, -1, -2).astype(np.int8)
        st_in = np.where(local | slip[:, None], 3, np.where(ratio >= 0.3, 2, 1)).astype(np.int8)
        state = np.where(inc, st_in, state)
        force = np.concatenate([ft, fz[:, :, None]], axis=2)                  # (T, 9, 3)
        gain = 1.0 + rng.normal(0.0, 0.03)
        bias = rng.normal(0.0, 0.004, (1, 9, 3))
        noise = rng.normal(0.0, 1.0, (T, 9, 3)) * np.array([0.004, 0.004, 0.006])
        meas = force * gain + bias + noise
        disp = np.concatenate([ft / K_PILLAR_T, fz[:, :, None] / K_PILLAR_Z], axis=2)
        disp = disp + rng.normal(0.0, 8e-6, disp.shape)
        gforce = force.sum(axis=1) * gain + rng.normal(0.0, 0.01, 3) + rng.normal(0.0, 0.008, (T, 3))
        x, y = PILLAR_XY[:, 0], PILLAR_XY[:, 1]
        gtx = (force[:, :, 2] * y).sum(1)
        gty = -(force[:, :, 2] * x).sum(1)
        # torsion about the normal = the contact torque the sensor carries (equilibrium), also when
        # peripheral pillars slip locally
        gtz = torque
        gtorque = np.stack([gtx, gty, gtz], axis=1) * gain + rng.normal(0.0, 4e-5, (T, 3))
        # sensor resolution: 1 mN, 1 um, 1e-5 N m (also keeps the recorded bags compact)
        meas = np.round(meas / 1e-3) * 1e-3
        disp = np.round(disp / 1e-6) * 1e-6
        gforce = np.round(gforce / 1e-3) * 1e-3
        gtorque = np.round(gtorque / 1e-5) * 1e-5
        out.append(TactileStream(sensor_id=sid, frame_id=name, stamps_ns=stamps.astype(np.int64),
                                 pillar_disp=disp.astype(np.float32), pillar_force=meas.astype(np.float32),
                                 in_contact=inc, slip_state=state, global_force=gforce.astype(np.float32),
                                 global_torque=gtorque.astype(np.float32), is_contact=inc.any(axis=1)))
    return tuple(out)


# --------------------------------------------------------------------------- frames
class _FrameMaker:
    """Frame n of the 30 Hz camera grid; its noise depends on n only (same frame in 3 Hz and 30 Hz mode)."""

    PAD = 16

    def __init__(self, renderer: Renderer, gain: float, seedseq):
        self.r = renderer
        self.gain = gain
        rng = np.random.default_rng(seedseq)
        self.entropy = int(rng.integers(0, 2 ** 31))
        H, W, P = renderer.h, renderer.w, self.PAD
        noise = np.rint(rng.normal(0.0, 1.6, (3, H + P, W + P, 3)))
        self.noise_pos = np.clip(noise, 0, 255).astype(np.uint8)
        self.noise_neg = np.clip(-noise, 0, 255).astype(np.uint8)
        self.bg8 = np.clip(to_srgb(renderer.bg_lin, gain) + 0.5, 0, 255).astype(np.uint8)
        self.bg_depth = renderer.bg_depth

    def frame(self, n: int, T_obj, T_tool, width):
        r = self.r
        img = self.bg8.copy()
        depth = self.bg_depth.copy()
        mask = np.zeros((r.h, r.w), dtype=bool)
        out = r.render(T_obj, T_tool, width)
        if out is not None:
            v0, v1, u0, u1 = out["roi"]
            img[v0:v1, u0:u1] = np.clip(to_srgb(out["lin"], self.gain) + 0.5, 0, 255).astype(np.uint8)
            rng = np.random.default_rng([self.entropy, n + 1_000_000])
            fg = out["fg"]
            dz = out["depth"]
            # stereo depth error: spatially correlated (matching windows), grows with z^2
            hh, ww = fg.shape
            lo = rng.normal(0.0, 1.0, (hh // 4 + 2, ww // 4 + 2)).astype(np.float32)
            field = cv2.resize(lo, (ww, hh), interpolation=cv2.INTER_LINEAR)
            z = dz[fg]
            dz[fg] = z + field[fg] * (0.0016 * (z / 0.7) ** 2 + 0.0003)
            # stereo holes at depth discontinuities
            fg8 = fg.astype(np.uint8)
            k3 = np.ones((3, 3), np.uint8)
            edge = cv2.dilate(fg8, k3) != cv2.erode(fg8, k3)
            holes = edge & (field > 0.4)
            dz[holes] = np.nan
            depth[v0:v1, u0:u1] = dz
            mask[v0:v1, u0:u1] = out["obj"]
        k = n % self.noise_pos.shape[0]
        oy, ox = (n * 7) % self.PAD, (n * 11) % self.PAD
        img = cv2.add(img, np.ascontiguousarray(self.noise_pos[k, oy:oy + r.h, ox:ox + r.w]))
        img = cv2.subtract(img, np.ascontiguousarray(self.noise_neg[k, oy:oy + r.h, ox:ox + r.w]))
        return img, depth, mask


def _exploration_cloud(renderer: Renderer, T_obj, obj: ObjectSpec, view: int, rng) -> np.ndarray:
    """Partial point cloud of the object from one exploration view (world frame, float32)."""
    centre = T_obj[:3, 3]
    az = math.radians((-40.0, 0.0, 40.0)[view] + rng.normal(0, 3))
    el = math.radians((35.0, 25.0, 40.0)[view] + rng.normal(0, 3))
    dist = 0.45
    eye = centre + dist * np.array([-math.cos(el) * math.cos(az), -math.cos(el) * math.sin(az), math.sin(el)])
    Tv = _look_at(eye, centre)
    n = 72
    ext = 1.3 * max(obj.half_extents()) / dist
    u = np.linspace(-ext, ext, n)
    U, V = np.meshgrid(u, u)
    dirs = np.stack([U, V, np.ones_like(U)], axis=2).reshape(-1, 3) @ Tv[:3, :3].T
    pts, _ = renderer.cast(T_obj, eye, dirs)
    if pts.shape[0]:
        ray = pts - eye
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        pts = pts + ray * rng.normal(0.0, 0.0015, (pts.shape[0], 1)) + rng.normal(0.0, 0.0004, pts.shape)
    n_out = max(1, int(0.03 * pts.shape[0]))
    half = np.array(obj.half_extents()) * 1.6
    outl = centre + rng.uniform(-1, 1, (n_out, 3)) * half
    cloud = np.concatenate([pts, outl])
    cloud = cloud[rng.permutation(cloud.shape[0])]
    return cloud.astype(np.float32)
