"""The 600 Hz contact dynamics of one grasp: finger control, foam normal force, stick-slip, object motion.

The object moves in the P plane (tool x and z, tilt theta about tool y, the grasp axis)
under gravity and the fingers' tangential force; the normal force follows the foam law of
contact.py with relaxation. Modelling choices:
  * the fingers are position controlled: the palpation press closes until 0.3 N, the grasp
    closes until the mean normal force reaches the configuration's grip force;
  * after gross slip during LIFT/ROTATE the gripper re-grips (raises its force target, up to
    3x the grip force), as an incipient-slip controller would;
  * the object rests on the table until the fingers lift it and again once lowered onto it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.catalog import ObjectSpec
from ..core.phases import GRASP, IDLE, LIFT, PALPATION, PLACE, ROTATE
from .contact import G_INF, K_PILLAR_T, MU_KINETIC_RATIO, TAU_RELAX, FoamContact, contact_mu
from .protocol import InteractionConfig
from .scene import Placement
from .trajectory import Timeline, ToolPlan

GRAVITY = 9.81
# finger opening rates (m/s of the opening d): palpation press, grasp, re-grip after slip, release
V_CLOSE, V_CLOSE_PALPATION, V_REGRIP, V_OPEN = 0.010, 0.025, 0.008, 0.030


@dataclass(frozen=True)
class TrialPhysics:
    """One trial's physical parameters, drawn around the object's catalogue values.

    stiffness Pa; mu_s the static pillar-skin friction coefficient; contacts the two pads'
    FoamContact (left, right); share_left the left pad's share of the grip force; K_lin N/m and
    kappa N m/rad the grasp's tangential and torsional stiffness; I_com kg m^2; c_lin, c_rot
    the matching damping.
    """

    mass: float
    stiffness: float
    mu_s: float
    contacts: tuple
    share_left: float
    K_lin: float
    kappa: float
    I_com: float
    c_lin: float
    c_rot: float


def draw_physics(obj: ObjectSpec, rng: np.random.Generator) -> TrialPhysics:
    """Draw the trial's stiffness, friction, pad placement and force share (fixed order on `rng`)."""
    a1, _, _ = obj.half_extents()
    E = obj.stiffness * (1.0 + rng.normal(0.0, 0.03))
    mu_s = contact_mu(obj.friction) * (1.0 + rng.normal(0.0, 0.04))
    m = obj.mass
    flat = obj.shape not in ("cylinder", "ellipsoid")
    contacts = tuple(FoamContact(obj, E, offset=tuple(rng.normal(0.0, 0.0015, 2)),
                                 tilt=tuple(rng.normal(0.0, 0.004, 2)) if flat else (0.0, 0.0))
                     for _ in range(2))
    share_left = float(np.clip(rng.normal(0.5, 0.02), 0.44, 0.56))
    k_finger = 1.0 / (1.0 / (9 * K_PILLAR_T) + 1.0 / (3.2 * E))
    K_lin = 2 * k_finger
    kappa = 0.6
    I_com = m * ((2 * a1) ** 2 + obj.height ** 2) / 12.0
    return TrialPhysics(mass=m, stiffness=E, mu_s=mu_s, contacts=contacts, share_left=share_left, K_lin=K_lin,
                        kappa=kappa, I_com=I_com, c_lin=2 * 0.5 * math.sqrt(K_lin * m),
                        c_rot=2 * 0.5 * math.sqrt(kappa * I_com))


@dataclass(frozen=True)
class ContactRecord:
    """What the dynamics loop recorded per grid sample (T = timeline size).

    finger_width (T,) m opening d; gz (T,) m TCP displacement along tool z as executed; delta (T,) m
    closing distance per finger; normal (T,) N per finger; force (T, 2) N tangential force (P x, z)
    of both fingers together; torque (T,) N m about the grasp axis; slipping (T,) bool gross slip;
    obj_motion (T, 3): COM x, z (m, P frame) and tilt theta (rad); n_slip_events during LIFT/ROTATE.
    """

    finger_width: np.ndarray
    gz: np.ndarray
    delta: np.ndarray
    normal: np.ndarray
    force: np.ndarray
    torque: np.ndarray
    slipping: np.ndarray
    obj_motion: np.ndarray
    n_slip_events: int


def simulate_contact(tl: Timeline, plan: ToolPlan, place: Placement, phys: TrialPhysics,
                     config: InteractionConfig) -> ContactRecord:
    """Run the grasp on the 600 Hz grid (a plain Python loop over floats: it is sequential by nature)."""
    T, dt = tl.size, tl.dt
    fc = phys.contacts[0]
    m, mu_s, K_lin, kappa, I_com, c_lin, c_rot = (phys.mass, phys.mu_s, phys.K_lin, phys.kappa, phys.I_com,
                                                  phys.c_lin, phys.c_rot)
    w_obj = place.grasp_width
    R_tool0, R_obj0, r_g_obj, r_c_obj = place.R_tool0, place.R_obj0, place.r_g_obj, place.r_c_obj
    t_press, t_open = plan.t_press, plan.t_open
    d_open, d_pre = w_obj + 0.024, w_obj + 0.008
    rx_o, rz_o = (R_tool0.T @ R_obj0 @ (r_g_obj - r_c_obj))[[0, 2]]   # COM -> grasp point, P coords at theta 0
    com0 = R_tool0.T @ (place.centre0 + R_obj0 @ r_c_obj - place.p_g0)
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
    F_target = config.grip_force
    F_cap = 3.0 * config.grip_force
    mode = "open"
    hold_until = 0.0
    relx_p = relz_p = relth_p = 0.0
    ratio_k = MU_KINETIC_RATIO
    cgz_l = plan.cgz.tolist()
    beta_l = plan.beta.tolist()
    retract_l = plan.retract.tolist()
    t_l = tl.t.tolist()
    ph_l = tl.phase.tolist()
    rec_d = np.empty(T)
    rec_delta = np.empty(T)
    rec_N = np.empty(T)
    rec_F = np.empty((T, 2))
    rec_tau = np.empty(T)
    rec_slip = np.zeros(T, dtype=bool)
    rec_obj = np.empty((T, 3))
    rec_gz = np.empty(T)
    n_slip_events = 0
    gz_hold = None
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
                d -= V_CLOSE_PALPATION * dt
                if Fe_prev * G_INF + h_relax >= 0.3 or d < w_obj - 0.02:
                    mode, hold_until = "press_hold", ti + 0.2
            elif mode == "press_hold":
                if ti >= hold_until:
                    mode = "press_open"
            elif mode == "press_open":
                d = min(d + V_CLOSE_PALPATION * dt, d_pre)
        elif ph == GRASP:
            if mode.startswith("press"):
                mode = "close"
                d = max(d, min(d, d_pre))
            if mode == "close":
                d -= V_CLOSE * dt
                if G_INF * Fe_prev + h_relax >= F_target:
                    mode = "hold"
        elif ph in (LIFT, ROTATE):
            if mode == "regrip":
                d -= V_REGRIP * dt
                if G_INF * Fe_prev + h_relax >= F_target:
                    mode = "hold"
        elif ph == PLACE:
            if ti >= t_open:
                d = min(d + V_OPEN * dt, d_open)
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
    return ContactRecord(finger_width=rec_d, gz=rec_gz, delta=rec_delta, normal=rec_N, force=rec_F, torque=rec_tau,
                         slipping=rec_slip, obj_motion=rec_obj, n_slip_events=n_slip_events)
