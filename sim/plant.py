"""Plant physics of the simulated rig, and the closed-loop kernel that runs it.

Everything is in *cable coordinates*: positions in m along the cable, + = toward
the motor (pulled in); forces in N along the cable.

Motor, gearhead and spool (one lumped mass)
-------------------------------------------
    m dv_m/dt = F_m - T_1 - b_m v_m - f_g sign(v_m)      dx_m/dt = v_m
    F_m = k_F i,   k_F = K_t N / r
    f_g (Coulomb, sticks at v_m = 0) = f_0 + (1 - eta) max(|F_m|, T_1)
The load-dependent Coulomb term is the gear's efficiency: driving, the cable gets
``eta F_m - f_0``; back-driven, the motor sees ``eta T_1 - f_0``.

Servo amplifier (ESCON 50/5)
----------------------------
Current loop (exact first-order update per sub-step):
    i <- i* + (i - i*) exp(-dt / tau_i),   i* = clip(i_cmd, +-i_max, (+-V - k_e v_m) / R)
(the supply voltage V limits the current once the back-EMF k_e v_m nears it: the
cable-speed limit). Current mode: i_cmd = F_cmd / k_F. Speed mode: a PI speed loop
i_cmd = K_pv (v_cmd - v_m) + K_iv int(v_cmd - v_m), integral clamped (anti-windup).
Disabled: i_cmd = 0.

Cable and sheath (one lumped capstan node)
------------------------------------------
    motor --k_1-- node (in the sheath) --T_2(s_2)-- end effector (load cell in series)
    T_1 = k_1 max(0, x_m - x_n)
    T_2 = max(0, k_2 s + k_2q s^2 + c_2 ds/dt)  for s = x_n - x_e > 0, else 0
                                         (tension only: a slack cable carries 0 N)
The node is massless, so it is placed by force balance, solved by backward Euler
(stable at any step). Capstan friction with ``E = exp(mu_k Theta)``:
    sliding in  (v_n > 0):  T_1 = E T_2 + F_c + c v_n
    sliding out (v_n < 0):  T_2 = E T_1 + F_c + c |v_n|
    stuck: until T_1 > E_s T_2 + F_s   (break-away pulling in, E_s = exp(mu_s Theta))
              or T_2 > E_s T_1 + F_s   (break-away paying out)
so the far-end tension sits anywhere in a dead band whose width grows with
tension; lifting and lowering give different force curves. The static constant
F_s is drawn anew (uniform in [F_s_min, F_s_max], from the seeded noise) each
time the node sticks, so break-away varies between repetitions by
F_s_max/F_s_min = 2.5 on top of the tension-proportional part. Stick-slip comes
from static above kinetic (E_s > E, F_s > F_c). One lumped node stands for the
distributed sheath: it makes stick-slip steps coarser than a real sheath's, but
keeps the dead band, its tension dependence and direction.

End effectors
-------------
- fixed: x_e = 0 (the fixed point; k_2 includes the load cell).
- friction_weight: a 500 g weight lifted through a pulley,
  m_w dv_e/dt = T_2 - m_w g - f_p sign(v_e), resting on the floor at x_e = 0.
- pendulum / suit: a joint at angle theta with
  J dtheta'/dt = T_2 l(theta) + tau_h - tau_g sin(theta) - b_j theta' - tau_c sign(theta')
  where the cable leaves the guide tip at distance a from the centre C and ties on
  at b:  d(theta) = sqrt(a^2 + b^2 + 2 a b cos(phi + theta)),
  x_e = d(0) - d(theta),  moment arm l = -dd/dtheta = a b sin(phi + theta) / d.
  Suit: J and tau_g from de Leva (1996) via `rig.ga_model.arm_segments`; k_2, k_2q
  are suit and soft tissue in series with the cable (soft, stiffening); tau_h is the
  participant's own torque (`sim.participant`). Untethered (unpowered): T_2 = 0.

Integration: sub-steps of dt = 100 us; motor and end-effector masses semi-implicit
(symplectic) Euler with exact Coulomb sticking; node backward Euler; current
exact. The slow motor-mass/cable mode (7-12 Hz) is the only explicit one. The
joint's cable geometry is exact once per control period and advanced by
dx_e = l dtheta in between.

The closed loop (`run_chunk`)
----------------------------
Per control period (1 ms): the sensors (`sim.sensors`: IMU at 200 Hz with 5 ms
delay and drifting bias on the joint, load cell at the end effector, motor
encoder differenced over the period) sample the plant; `rig.controllers.
controller_step` computes (mode, command), applied from the *next* period on
(one sample of delay); the participant's torque (`sim.participant`) is held over
the period; the plant runs PL_N_SUB sub-steps. Nothing in the plant knows which
controller runs: the differences between DF, DFF and IF come from the current
vs speed loop acting on the same mass, cable and sheath.

Identified friction, as this plant gives it: pulling the 500 g weight at v,
the motor force is (E (m_w g + f_p) + F_c + f_0 + (c + b_m) v) / eta =
11.1 N + 54.3 kg/s v (the study: 10.59 N + 54.71 kg/s v); break-away at the motor
(E_s m_w g + F_s + f_0) / eta = 15-22 N (the study: 20 N). The compensator's
F_ff(v) is an approximation of this, not a copy: the plant's friction grows with
tension and depends on direction, F_ff does not.

Parameters (index constants PL_*; values are `plant_params` defaults)
---------------------------------------------------------------------
| parameter | value | unit | source |
| --- | --- | --- | --- |
| K_t | 0.0749 | N m/A | maxon EC-i 40 36 V catalogue |
| k_e | 1/(127 rpm/V) = 0.0752 | V s/rad | maxon catalogue |
| R | 0.83 | ohm | maxon catalogue |
| rotor inertia | 44e-7 | kg m^2 | maxon catalogue |
| gear inertia | 12e-7 | kg m^2 | estimate (10-15 g cm^2) |
| N | 26 | - | GP42 26:1 |
| eta | 0.81 | - | GP42 max efficiency, maxon catalogue |
| r | 0.017 | m | study (34 mm spool) |
| m = J N^2 / r^2 | 13.1 | kg | derived |
| k_F | 114.6 | N/A | derived |
| f_0 | 0.5 | N | estimate (no-load friction at the cable) |
| b_m | 14 | N s/m | estimate (motor iron/viscous losses) |
| tau_i | 0.15 | ms | estimate (ESCON current loop) |
| i_max | 2.76 | A | nominal current, catalogue (current limit set to it: 316 N of motor force) |
| V | 24 | V | study supply |
| speed loop K_pv, K_iv | 28.7 A/(m/s), 1800 A/m | - | estimate: ~40 Hz with 13 kg |
| k_1 | 60 | kN/m | estimate (0.5 m of Dyneema, EA ~30 kN) |
| k_2 fixed / weight / pendulum | 60 / 20 / 20 | kN/m | estimate |
| k_2, k_2q suit | 1500 N/m, 1.5e5 N/m^2 | - | estimate: 1.5 N/mm slack-side, ~5 N/mm at 100 N |
| c_2 suit / others | 250 / 0 | N s/m | estimate: damping ratio ~0.3 of the arm-on-tissue mode (~1.5 Hz) |
| mu_k Theta, E | 0.30, 1.35 | -, - | estimate (mu 0.2, wrap 86 deg); with eta gives 0.60 transmission |
| F_c | 1.5 | N | DESIGN.md prototype note |
| c | 30 | N s/m | estimate: with b_m makes the identified 54.71 kg/s line |
| mu_s Theta, E_s | 0.375, 1.45 | - | estimate: static 25 % above kinetic |
| F_s_min, F_s_max | 4, 10 | N | estimate: break-away of the friction-id weight ~20 N at the motor (study), 2.5x spread (study) |
| m_w, f_p | 0.5 kg, 0.3 N | - | study / estimate |
| pendulum: J, tau_g, b_j, tau_c | 0.55 kg m^2, 11 N m, 0.02 N m s, 0.05 N m | - | estimate (needs ~115 N at 90 deg) |
| arm b_j | 0 (the participant model holds the passive shoulder's damping) | N m s | - |
| arm tau_c | 0.3 | N m | estimate: Coulomb-like passive resistance of capsule and soft tissue; part of the calibration sweep's hysteresis |
| geometry a, b, phi | from RigConfig.ga_model.geometry | m, m, rad | config |
"""
from __future__ import annotations

import math

import numba
import numpy as np

import rig.controllers
import rig.friction
import rig.ga_model
import sim.participant
import sim.sensors
from rig.controllers import (
    C_KIND,
    C_PRETENSION,
    KIND_UNPOWERED,
    MODE_CURRENT,
    MODE_DISABLED,
    MODE_SPEED,
    S_ESTOP,
    S_FAULTS,
    S_FORCE_REF,
    S_SAFE,
    controller_step,
    drop_stale_jit_cache,
    estop_controller,
)
from rig.interface import Fault, Status
from sim.participant import NOISE_PER_CALL, participant_torque_nm
from sim.sensors import IMU_NOISE_PER_CALL, encoder_step, imu_step, load_cell_step

drop_stale_jit_cache(__file__, [m.__file__ for m in (rig.controllers, rig.friction, rig.ga_model, sim.participant, sim.sensors)])

G_M_S2 = 9.80665

EE_FIXED = 0
EE_WEIGHT = 1
EE_PENDULUM = 2
EE_SUIT = 3
END_EFFECTOR_CODES = {"fixed": EE_FIXED, "friction_weight": EE_WEIGHT, "pendulum": EE_PENDULUM, "suit": EE_SUIT}

# ---------------------------------------------------------------- plant parameters
PL_DT = 0
PL_N_SUB = 1
PL_MASS_KG = 2
PL_K_F_N_A = 3
PL_K_E_V_S_M = 4  # back-EMF per cable speed, V/(m/s)
PL_R_OHM = 5
PL_V_SUPPLY = 6
PL_I_MAX = 7
PL_TAU_I = 8
PL_ETA = 9
PL_F0_N = 10
PL_B_M = 11
PL_KPV = 12
PL_KIV = 13
PL_K1 = 14
PL_K2 = 15
PL_K2Q = 16
PL_E_CAPSTAN = 17
PL_F_C = 18
PL_C_VISC = 19
PL_FS_MIN = 20
PL_FS_MAX = 21
PL_EE = 22
PL_TETHERED = 23
PL_W_MASS = 24
PL_W_FRICTION = 25
PL_J = 26
PL_TAU_G = 27
PL_B_J = 28
PL_TAU_C = 29
PL_A = 30
PL_B = 31
PL_PHI = 32
PL_E_STATIC = 33
PL_EXP_I = 34  # exp(-dt / tau_i), precomputed
PL_D0 = 35  # d(0), precomputed
PL_COS_PHI = 36
PL_SIN_PHI = 37
PL_C2 = 38  # damper of the end segment (suit and tissue), N s/m
PL_N_PARAMS = 39

# ---------------------------------------------------------------- plant state
X_XM = 0
X_VM = 1
X_I = 2
X_VINT = 3  # speed-loop integral
X_XN = 4
X_STUCK = 5
X_SLIDE_DIR = 6
X_FS = 7  # static constant F_s of the present stick
X_XE = 8  # weight height (weight) / cable end (others)
X_VE = 9
X_TH = 10
X_OM = 11
X_T1 = 12
X_T2 = 13
X_MODE = 14  # command being applied (one sample of delay)
X_CMD = 15
X_TAU_H = 16
X_SAT = 17  # 1.0 while the current is at a limit
X_ARM = 18  # joint: present moment arm l(theta) (m)
X_SIN_TH = 19  # joint: sin(theta)
X_N_STATE = 20

# ---------------------------------------------------------------- telemetry rows
R_T_US = 0
R_ANGLE_DEG = 1
R_ANGVEL_DEG_S = 2
R_FORCE_N = 3
R_FORCE_REF_N = 4
R_CMD_FORCE_N = 5
R_CMD_SPEED_M_S = 6
R_MOTOR_RPM = 7
R_CABLE_SPEED_M_S = 8
R_MOTOR_FORCE_N = 9  # eta k_F i: the amplifier's actual current as force at the spool
R_STATUS = 10
R_FAULTS = 11
R_TRUE_ANGLE_DEG = 12
R_TRUE_T1_N = 13
R_TRUE_T2_N = 14
R_CURRENT_A = 15
R_HUMAN_TORQUE_NM = 16
R_N_COLS = 17

# ---------------------------------------------------------------- noise columns (per control tick)
NZ_STICK = 0  # uniform [0, 1): static friction of the next stick
NZ_LOADCELL = 1  # standard normals from here on
NZ_IMU = 2  # IMU_NOISE_PER_CALL columns
NZ_PARTICIPANT = NZ_IMU + IMU_NOISE_PER_CALL  # NOISE_PER_CALL columns
NZ_N = NZ_PARTICIPANT + NOISE_PER_CALL

_ST_CONFIGURED = int(Status.CONFIGURED)
_ST_ARMED = int(Status.ARMED)
_ST_ESTOP = int(Status.ESTOP)
_ST_FORCE = int(Status.FORCE_MODE)
_ST_SPEED = int(Status.SPEED_MODE)
_ST_STARVED = int(Status.SETPOINT_STARVED)
_ST_SAFE = int(Status.SAFE_STATE)
_F_SAT = int(Fault.MOTOR_SATURATED)
_F_SLACK = int(Fault.SLACK_CABLE)

MOTOR_RPM_PER_M_S = 26.0 / 0.017 * 60.0 / (2.0 * math.pi)


def plant_params(
    end_effector: str = "fixed",
    *,
    tethered: bool = True,
    geometry: tuple[float, float, float] = (0.12, 0.20, math.radians(20.0)),
    limb_inertia_kg_m2: float = 0.55,
    limb_gravity_torque_nm: float = 11.0,
    dt_s: float = 1e-4,
    n_sub: int = 10,
) -> np.ndarray:
    """The plant parameter array (layout PL_*, values in the module docstring)."""
    p = np.zeros(PL_N_PARAMS)
    n_gear, r_spool = 26.0, 0.017
    k_t, k_e = 0.0749, 60.0 / (2.0 * math.pi * 127.0)
    j_total = 44e-7 + 12e-7
    p[PL_DT] = dt_s
    p[PL_N_SUB] = n_sub
    p[PL_MASS_KG] = j_total * (n_gear / r_spool) ** 2
    p[PL_K_F_N_A] = k_t * n_gear / r_spool
    p[PL_K_E_V_S_M] = k_e * n_gear / r_spool
    p[PL_R_OHM] = 0.83
    p[PL_V_SUPPLY] = 24.0
    p[PL_I_MAX] = 2.76
    p[PL_TAU_I] = 0.15e-3
    p[PL_ETA] = 0.81
    p[PL_F0_N] = 0.5
    p[PL_B_M] = 14.0
    bandwidth = 2.0 * math.pi * 40.0
    p[PL_KPV] = p[PL_MASS_KG] * bandwidth / p[PL_K_F_N_A]
    p[PL_KIV] = p[PL_KPV] * 2.0 * math.pi * 10.0
    p[PL_K1] = 60e3
    ee = END_EFFECTOR_CODES[end_effector]
    p[PL_EE] = ee
    p[PL_K2] = {EE_FIXED: 60e3, EE_WEIGHT: 20e3, EE_PENDULUM: 20e3, EE_SUIT: 1500.0}[ee]
    p[PL_K2Q] = 1.5e5 if ee == EE_SUIT else 0.0
    p[PL_C2] = 250.0 if ee == EE_SUIT else 0.0
    p[PL_E_CAPSTAN] = math.exp(0.30)
    p[PL_F_C] = 1.5
    p[PL_C_VISC] = 30.0
    p[PL_E_STATIC] = math.exp(0.375)
    p[PL_FS_MIN] = 4.0
    p[PL_FS_MAX] = 10.0
    p[PL_TETHERED] = 1.0 if tethered else 0.0
    p[PL_W_MASS] = 0.5
    p[PL_W_FRICTION] = 0.3
    p[PL_J] = limb_inertia_kg_m2
    p[PL_TAU_G] = limb_gravity_torque_nm
    p[PL_B_J] = 0.02 if ee == EE_PENDULUM else 0.0
    p[PL_TAU_C] = {EE_PENDULUM: 0.05, EE_SUIT: 0.3}.get(ee, 0.0)
    p[PL_A], p[PL_B], p[PL_PHI] = geometry
    p[PL_EXP_I] = math.exp(-dt_s / p[PL_TAU_I])
    p[PL_D0] = cable_distance_m(0.0, p[PL_A], p[PL_B], p[PL_PHI])
    p[PL_COS_PHI] = math.cos(p[PL_PHI])
    p[PL_SIN_PHI] = math.sin(p[PL_PHI])
    return p


# ---------------------------------------------------------------- small pure functions
@numba.njit(cache=True)
def cable_distance_m(theta_rad: float, a_m: float, b_m: float, phi_rad: float) -> float:
    """d(theta) = sqrt(a^2 + b^2 + 2 a b cos(phi + theta)): guide tip to tether point (m)."""
    return math.sqrt(a_m * a_m + b_m * b_m + 2.0 * a_m * b_m * math.cos(phi_rad + theta_rad))


@numba.njit(cache=True)
def moment_arm_m(theta_rad: float, a_m: float, b_m: float, phi_rad: float) -> float:
    """l(theta) = -dd/dtheta = a b sin(phi + theta) / d(theta) (m)."""
    return a_m * b_m * math.sin(phi_rad + theta_rad) / cable_distance_m(theta_rad, a_m, b_m, phi_rad)


@numba.njit(cache=True)
def end_tension_n(stretch_m: float, k_n_m: float, kq_n_m2: float) -> float:
    """T_2(s) = k s + k_q s^2 for s > 0, else 0 (tension only)."""
    if stretch_m <= 0.0:
        return 0.0
    return stretch_m * (k_n_m + kq_n_m2 * stretch_m)


@numba.njit(cache=True)
def _joint_cable(p: np.ndarray, theta_rad: float) -> tuple[float, float, float]:
    """(x_e, moment arm l, sin theta) of the joint at theta:
    x_e = d(0) - d(theta), l = a b sin(phi + theta) / d."""
    a = p[PL_A]
    b = p[PL_B]
    c = math.cos(theta_rad)
    s = math.sin(theta_rad)
    cos_psi = c * p[PL_COS_PHI] - s * p[PL_SIN_PHI]
    sin_psi = s * p[PL_COS_PHI] + c * p[PL_SIN_PHI]
    d = math.sqrt(a * a + b * b + 2.0 * a * b * cos_psi)
    return p[PL_D0] - d, a * b * sin_psi / d, s


def cable_end_position_m(p: np.ndarray, x: np.ndarray) -> float:
    """Cable end x_e (m, + = toward the motor) of the end effector in state x."""
    ee = int(p[PL_EE])
    if ee == EE_PENDULUM or ee == EE_SUIT:
        return float(_joint_cable(p, float(x[X_TH]))[0])
    return float(x[X_XE])


@numba.njit(cache=True)
def end_segment_tension_n(s: float, k_eff: float, kq: float, c0: float) -> float:
    """T_2 = max(0, k_q s^2 + k_eff s - c0) for s > 0, else 0: the elastic end segment
    with its damper folded in (k_eff = k_2 + c_2/dt, c0 = c_2/dt max(s_old, 0))."""
    if s <= 0.0:
        return 0.0
    t = s * (k_eff + kq * s) - c0
    return t if t > 0.0 else 0.0


@numba.njit(cache=True)
def _node_residual(x: float, x0: float, xm: float, xe: float, k1: float, k_eff: float, kq: float, c0: float,
                   alpha: float, beta: float, c_dt: float) -> float:
    t1 = k1 * (xm - x) if xm > x else 0.0
    return t1 - alpha * end_segment_tension_n(x - xe, k_eff, kq, c0) - beta - c_dt * (x - x0)


@numba.njit(cache=True)
def _solve_quadratic_root(qa: float, qb: float, qc: float) -> float:
    """The larger root s of qa s^2 + qb s + qc = 0 with qa >= 0, qb > 0 (stable form)."""
    if qa <= 0.0:
        return -qc / qb
    disc = qb * qb - 4.0 * qa * qc
    if disc < 0.0:
        disc = 0.0
    return -2.0 * qc / (qb + math.sqrt(disc))


@numba.njit(cache=True)
def solve_sliding_node(x0: float, xm: float, xe: float, k1: float, k_eff: float, kq: float, c0: float,
                       alpha: float, beta: float, c_dt: float) -> float:
    """Backward-Euler node position x for T_1(x) = alpha T_2(x) + beta + c_dt (x - x0).

    T_1 = k1 max(0, xm - x); T_2 = `end_segment_tension_n`(x - xe, k_eff, kq, c0).
    The residual is strictly decreasing in x (c_dt > 0) with one kink where T_1
    vanishes (x = xm) and one where T_2 starts (x = xt), so the root is found
    region by region in closed form.
    """
    xt = xe + _solve_quadratic_root(kq, k_eff, -c0) if c0 > 0.0 else xe
    lo = xt if xt < xm else xm
    hi = xm if xt < xm else xt
    if _node_residual(lo, x0, xm, xe, k1, k_eff, kq, c0, alpha, beta, c_dt) <= 0.0:
        # below both kinks: T_2 = 0, T_1 taut
        return (k1 * xm - beta + c_dt * x0) / (k1 + c_dt)
    if _node_residual(hi, x0, xm, xe, k1, k_eff, kq, c0, alpha, beta, c_dt) >= 0.0:
        # above both: T_1 = 0; -alpha (kq s^2 + k_eff s - c0) - beta - c_dt (xe + s - x0) = 0
        return xe + _solve_quadratic_root(alpha * kq, alpha * k_eff + c_dt, beta - alpha * c0 + c_dt * (xe - x0))
    if xt < xm:
        # both carry: k1 (xm - xe - s) - alpha (kq s^2 + k_eff s - c0) - beta - c_dt (xe + s - x0) = 0
        return xe + _solve_quadratic_root(
            alpha * kq, k1 + alpha * k_eff + c_dt, -(k1 * (xm - xe) + alpha * c0 - beta - c_dt * (xe - x0))
        )
    # both slack between the kinks
    return x0 - beta / c_dt


@numba.njit(cache=True)
def _coulomb_velocity(v: float, impulse_free: float, impulse_friction_max: float) -> tuple[float, bool]:
    """Velocity after one step with Coulomb friction, exact sticking at 0."""
    v_trial = v + impulse_free
    if abs(v_trial) <= impulse_friction_max:
        return 0.0, True
    if v_trial > 0.0:
        return v_trial - impulse_friction_max, False
    return v_trial + impulse_friction_max, False


@numba.njit(cache=True)
def plant_advance(p: np.ndarray, x: np.ndarray, n_steps: int, mode: int, command: float, tau_h: float,
                  u_stick: float) -> None:
    """Advance the plant state x by n_steps sub-steps of dt with a constant command
    (module docstring). Parameters and state live in locals for the loop (the
    arrays may alias as far as the compiler knows), written back at the end.

    Within the call the joint's cable end moves by l(theta) dtheta with the moment
    arm of the call's start; geometry is exact again after the last step (the
    kernel calls once per control period: the error is O(dtheta^2), micrometres).
    """
    dt = p[PL_DT]
    m = p[PL_MASS_KG]
    k_f = p[PL_K_F_N_A]
    k1 = p[PL_K1]
    tethered = p[PL_TETHERED] != 0.0
    k2 = p[PL_K2] if tethered else 0.0
    k2q = p[PL_K2Q] if tethered else 0.0
    c2_dt = p[PL_C2] / dt if tethered else 0.0
    k_eff = k2 + c2_dt
    ee = int(p[PL_EE])
    joint = ee == EE_PENDULUM or ee == EE_SUIT
    kpv = p[PL_KPV]
    kiv = p[PL_KIV]
    i_max = p[PL_I_MAX]
    k_e = p[PL_K_E_V_S_M]
    v_supply = p[PL_V_SUPPLY]
    inv_r = 1.0 / p[PL_R_OHM]
    exp_i = p[PL_EXP_I]
    f0 = p[PL_F0_N]
    loss = 1.0 - p[PL_ETA]
    b_m = p[PL_B_M]
    dt_m = dt / m
    mw = p[PL_W_MASS]
    w_friction = p[PL_W_FRICTION]
    dt_j = dt / p[PL_J]
    tau_g = p[PL_TAU_G]
    b_j = p[PL_B_J]
    tau_c = p[PL_TAU_C]
    e_cap = p[PL_E_CAPSTAN]
    inv_e = 1.0 / e_cap
    f_c = p[PL_F_C]
    c_dt = p[PL_C_VISC] / dt
    e_s = p[PL_E_STATIC]
    fs_min = p[PL_FS_MIN]
    fs_span = p[PL_FS_MAX] - p[PL_FS_MIN]

    xm = x[X_XM]
    vm = x[X_VM]
    cur = x[X_I]
    vint = x[X_VINT]
    xn = x[X_XN]
    stuck = x[X_STUCK] != 0.0
    slide_dir = x[X_SLIDE_DIR]
    f_s = x[X_FS]
    xe = x[X_XE]  # kept up to date for every end effector
    ve = x[X_VE]
    th = x[X_TH]
    om = x[X_OM]
    arm = x[X_ARM]
    t1 = x[X_T1]
    t2 = x[X_T2]
    sat = 0.0

    for _ in range(n_steps):
        x_e_old = xe
        # ---- amplifier
        if mode == MODE_CURRENT:
            i_cmd = command / k_f
        elif mode == MODE_SPEED:
            ev = command - vm
            i_cmd = kpv * ev + kiv * vint
            if abs(i_cmd) < i_max or i_cmd * ev < 0.0:
                vint += ev * dt
        else:
            i_cmd = 0.0
            vint = 0.0
        back_emf = k_e * vm
        i_hi = min(i_max, (v_supply - back_emf) * inv_r)
        i_lo = max(-i_max, (-v_supply - back_emf) * inv_r)
        sat = 0.0
        if mode != MODE_DISABLED:
            if i_cmd > i_hi:
                i_cmd = i_hi
                sat = 1.0
            elif i_cmd < i_lo:
                i_cmd = i_lo
                sat = 1.0
        cur = i_cmd + (cur - i_cmd) * exp_i
        f_m = k_f * cur

        # ---- motor mass (Coulomb gear loss with exact sticking)
        f_g = f0 + loss * max(abs(f_m), t1)
        vm, _ = _coulomb_velocity(vm, dt_m * (f_m - t1 - b_m * vm), dt_m * f_g)
        xm += vm * dt

        # ---- end effector
        if ee == EE_WEIGHT:
            ve, _ = _coulomb_velocity(ve, dt / mw * (t2 - mw * G_M_S2), dt / mw * w_friction)
            xe += ve * dt
            if xe <= 0.0:  # the floor
                xe = 0.0
                if ve < 0.0:
                    ve = 0.0
        elif joint:
            torque = t2 * arm + tau_h - tau_g * math.sin(th) - b_j * om
            om, _ = _coulomb_velocity(om, dt_j * torque, dt_j * tau_c)
            th += om * dt
            xe += arm * om * dt  # dx_e = l dtheta

        # ---- capstan node (massless, backward Euler); the end segment's damper c_2
        # (suit and tissue) enters the balance through the stretch rate (s - s_old)/dt
        x_old = xn
        s_old = x_old - x_e_old
        c0 = c2_dt * s_old if s_old > 0.0 else 0.0
        x_new = x_old
        if not stuck:
            if slide_dir > 0.0:
                x_new = solve_sliding_node(x_old, xm, xe, k1, k_eff, k2q, c0, e_cap, f_c, c_dt)
            else:
                x_new = solve_sliding_node(x_old, xm, xe, k1, k_eff, k2q, c0, inv_e, -f_c * inv_e, c_dt * inv_e)
            if (x_new - x_old) * slide_dir <= 0.0:
                x_new = x_old
                stuck = True
                f_s = fs_min + fs_span * u_stick
        if stuck:
            t1s = k1 * (xm - x_old) if xm > x_old else 0.0
            t2s = end_segment_tension_n(x_old - xe, k_eff, k2q, c0)
            if t1s > e_s * t2s + f_s:
                x_new = solve_sliding_node(x_old, xm, xe, k1, k_eff, k2q, c0, e_cap, f_c, c_dt)
                if x_new > x_old:
                    stuck = False
                    slide_dir = 1.0
                else:
                    x_new = x_old
            elif t2s > e_s * t1s + f_s:
                x_new = solve_sliding_node(x_old, xm, xe, k1, k_eff, k2q, c0, inv_e, -f_c * inv_e, c_dt * inv_e)
                if x_new < x_old:
                    stuck = False
                    slide_dir = -1.0
                else:
                    x_new = x_old
        xn = x_new
        t1 = k1 * (xm - xn) if xm > xn else 0.0
        t2 = end_segment_tension_n(xn - xe, k_eff, k2q, c0)

    if joint:
        # exact geometry again (a micrometre-sized correction of the end); the
        # tension follows it elastically
        xe_lin = xe
        xe, arm, x[X_SIN_TH] = _joint_cable(p, th)
        if t2 > 0.0:
            t2 += end_tension_n(xn - xe, k2, k2q) - end_tension_n(xn - xe_lin, k2, k2q)
            if t2 < 0.0 or xn <= xe:
                t2 = 0.0
    x[X_XM] = xm
    x[X_VM] = vm
    x[X_I] = cur
    x[X_VINT] = vint
    x[X_XN] = xn
    x[X_STUCK] = 1.0 if stuck else 0.0
    x[X_SLIDE_DIR] = slide_dir
    x[X_FS] = f_s
    x[X_XE] = xe
    x[X_VE] = ve
    x[X_TH] = th
    x[X_OM] = om
    x[X_ARM] = arm
    x[X_T1] = t1
    x[X_T2] = t2
    x[X_SAT] = sat


def plant_substep(p: np.ndarray, x: np.ndarray, mode: int, command: float, tau_h: float, u_stick: float) -> None:
    """Advance the plant state x by one sub-step dt (`plant_advance` with n_steps = 1)."""
    plant_advance(p, x, 1, mode, command, tau_h, u_stick)


def initial_plant_state(p: np.ndarray, tension_n: float = 5.0, angle_rad: float = 0.0) -> np.ndarray:
    """A plant at rest: the joint at angle_rad, the cable at `tension_n` on both
    sides of the (stuck) node, weight on the floor, motor disabled."""
    x = np.zeros(X_N_STATE)
    x[X_TH] = angle_rad
    if int(p[PL_EE]) in (EE_PENDULUM, EE_SUIT):
        x[X_XE], x[X_ARM], x[X_SIN_TH] = _joint_cable(p, angle_rad)
    x[X_STUCK] = 1.0
    x[X_SLIDE_DIR] = 1.0
    x[X_FS] = 0.5 * (p[PL_FS_MIN] + p[PL_FS_MAX])
    xe = float(cable_end_position_m(p, x))
    k2, k2q = p[PL_K2], p[PL_K2Q]
    if p[PL_TETHERED] != 0.0 and tension_n > 0.0:
        if k2q > 0.0:
            s2 = (-k2 + math.sqrt(k2 * k2 + 4.0 * k2q * tension_n)) / (2.0 * k2q)
        else:
            s2 = tension_n / k2
        t = tension_n
    else:
        s2 = 0.0
        t = 0.0
    x[X_XN] = xe + s2
    x[X_XM] = x[X_XN] + t / p[PL_K1]
    x[X_T1] = t
    x[X_T2] = end_tension_n(s2, k2, k2q) if p[PL_TETHERED] != 0.0 else 0.0
    return x


def retether(p: np.ndarray, x: np.ndarray, tension_n: float) -> None:
    """Re-tie the cable end to the arm (after an untethered condition) at `tension_n`.

    The motor does not move (its encoder would see a jump); the node is placed
    `tension_n / k_1` short of it and the tie point's cable length d(0) in p is
    chosen so that the end segment carries `tension_n`: re-tying takes up the slack.
    """
    k2, k2q = p[PL_K2], p[PL_K2Q]
    if k2q > 0.0:
        s2 = (-k2 + math.sqrt(k2 * k2 + 4.0 * k2q * tension_n)) / (2.0 * k2q)
    else:
        s2 = tension_n / k2
    xn = x[X_XM] - tension_n / p[PL_K1]
    xe_now = float(_joint_cable(p, float(x[X_TH]))[0])
    p[PL_D0] += (xn - s2) - xe_now
    x[X_XE], x[X_ARM], x[X_SIN_TH] = _joint_cable(p, float(x[X_TH]))
    x[X_XN] = xn
    x[X_STUCK] = 1.0
    x[X_T1] = tension_n
    x[X_T2] = end_tension_n(xn - x[X_XE], k2, k2q)


# ---------------------------------------------------------------- sensors
@numba.njit(cache=True)
def motor_force_n(p: np.ndarray, x: np.ndarray) -> float:
    """Force the motor exerts on the cable at the spool as the rig reports it (N).

    F = eta k_F i = eta K_t N i / r: the amplifier's actual current i (what an
    ESCON puts on its analog "actual current" output) through the torque
    constant, gear ratio, gear efficiency and spool radius. Driving at constant
    speed this is T_1 + f_0 + b_m v_m (module docstring), so minus the far-end
    force it is the sheath's friction plus the small motor-side losses.
    """
    return p[PL_ETA] * p[PL_K_F_N_A] * x[X_I]


@numba.njit(cache=True)
def _sense(p: np.ndarray, x: np.ndarray, t_s: float, imu_p: np.ndarray, imu_s: np.ndarray, lc_p: np.ndarray,
           lc_s: np.ndarray, enc_p: np.ndarray, enc_s: np.ndarray, noise_row: np.ndarray) -> tuple[float, float, float, float]:
    """(angle_rad, angular_velocity_rad_s, force_n, cable_speed_m_s) as the rig measures
    them (`sim.sensors`): the IMU on the pendulum or the arm (none on the fixed point
    or the weight: 0), the load cell at the end effector, the motor encoder."""
    ee = int(p[PL_EE])
    angle = 0.0
    angvel = 0.0
    if ee == EE_PENDULUM or ee == EE_SUIT:
        angle, angvel = imu_step(imu_p, imu_s, t_s, x[X_TH], x[X_OM], noise_row[NZ_IMU:NZ_PARTICIPANT])
    force = load_cell_step(lc_p, lc_s, t_s, x[X_T2], noise_row[NZ_LOADCELL:NZ_IMU])
    cable_speed, _ = encoder_step(enc_p, enc_s, t_s, x[X_XM])
    return angle, angvel, force, cable_speed


# ---------------------------------------------------------------- closed loop
K_TICK = 0  # int64 clock array: control ticks done since start
K_NEXT_ROW = 1  # index of the next telemetry row
K_N = 2


@numba.njit(cache=True)
def run_chunk(
    ctrl_params: np.ndarray,
    ctrl_state: np.ndarray,
    plant_p: np.ndarray,
    plant_x: np.ndarray,
    part_params: np.ndarray,
    part_state: np.ndarray,
    imu_p: np.ndarray,
    imu_s: np.ndarray,
    lc_p: np.ndarray,
    lc_s: np.ndarray,
    enc_p: np.ndarray,
    enc_s: np.ndarray,
    clock: np.ndarray,
    n_ticks: int,
    setpoint: np.ndarray,
    starved: np.ndarray,
    ref_t_s: np.ndarray,
    ref_angle_rad: np.ndarray,
    noise: np.ndarray,
    armed: bool,
    estop_tick: int,
    base_status: int,
    human_active: bool,
    telemetry_rate_hz: float,
    rows: np.ndarray,
) -> int:
    """Advance the closed loop by n_ticks control periods (1 ms each).

    Per tick k (time t_k = clock[K_TICK] ms): the sensors sample the plant, the
    controller computes a command that is applied from the next tick on (one
    sample of delay), the participant's torque is evaluated, and the plant runs
    PL_N_SUB sub-steps. A telemetry row is written at the first tick at or after
    each multiple of 1/telemetry_rate_hz. Returns the number of rows written.
    """
    n_sub = int(plant_p[PL_N_SUB])
    n_rows = 0
    max_rows = rows.shape[0]
    pretension = ctrl_params[C_PRETENSION]
    tethered = plant_p[PL_TETHERED] != 0.0
    powered = int(ctrl_params[C_KIND]) != KIND_UNPOWERED
    for k in range(n_ticks):
        tick = clock[K_TICK]
        t_s = tick * 1e-3
        if k == estop_tick:
            estop_controller(ctrl_state)
        angle, angvel, force, cable_speed = _sense(plant_p, plant_x, t_s, imu_p, imu_s, lc_p, lc_s, enc_p, enc_s, noise[k])
        if armed:
            mode, command = controller_step(ctrl_params, ctrl_state, setpoint[k], angle, angvel, force, cable_speed)
        else:
            mode, command = MODE_DISABLED, 0.0
            ctrl_state[S_FORCE_REF] = 0.0
        tau_h = 0.0
        if human_active:
            tau_h = participant_torque_nm(part_params, part_state, t_s, ref_t_s, ref_angle_rad,
                                          plant_x[X_TH], plant_x[X_OM], noise[k, NZ_PARTICIPANT:])
        plant_x[X_TAU_H] = tau_h

        # telemetry of this tick: measurements and the command just computed
        due_us = math.ceil(clock[K_NEXT_ROW] * 1e6 / telemetry_rate_hz)
        if tick * 1000 >= due_us and n_rows < max_rows:
            row = rows[n_rows]
            row[R_T_US] = tick * 1000
            row[R_ANGLE_DEG] = math.degrees(angle)
            row[R_ANGVEL_DEG_S] = math.degrees(angvel)
            row[R_FORCE_N] = force
            row[R_FORCE_REF_N] = ctrl_state[S_FORCE_REF]
            row[R_CMD_FORCE_N] = command if mode == MODE_CURRENT else 0.0
            row[R_CMD_SPEED_M_S] = command if mode == MODE_SPEED else 0.0
            row[R_MOTOR_RPM] = cable_speed * MOTOR_RPM_PER_M_S
            row[R_CABLE_SPEED_M_S] = cable_speed
            row[R_MOTOR_FORCE_N] = motor_force_n(plant_p, plant_x)
            status = base_status
            if armed:
                status |= _ST_ARMED
            if ctrl_state[S_ESTOP] != 0.0:
                status |= _ST_ESTOP
            if mode == MODE_CURRENT:
                status |= _ST_FORCE
            elif mode == MODE_SPEED:
                status |= _ST_SPEED
            if mode == MODE_DISABLED or ctrl_state[S_SAFE] != 0.0 or not armed:
                status |= _ST_SAFE
            if starved[k] and armed:
                status |= _ST_STARVED
            faults = int(ctrl_state[S_FAULTS])
            if plant_x[X_SAT] != 0.0:
                faults |= _F_SAT
            if armed and powered and tethered and force < 0.5 * pretension:
                faults |= _F_SLACK
            row[R_STATUS] = status
            row[R_FAULTS] = faults
            row[R_TRUE_ANGLE_DEG] = math.degrees(plant_x[X_TH])
            row[R_TRUE_T1_N] = plant_x[X_T1]
            row[R_TRUE_T2_N] = plant_x[X_T2]
            row[R_CURRENT_A] = plant_x[X_I]
            row[R_HUMAN_TORQUE_NM] = tau_h
            n_rows += 1
            clock[K_NEXT_ROW] += 1

        applied_mode = int(plant_x[X_MODE])
        applied_cmd = plant_x[X_CMD]
        u_stick = noise[k, NZ_STICK]
        plant_advance(plant_p, plant_x, n_sub, applied_mode, applied_cmd, tau_h, u_stick)
        plant_x[X_MODE] = mode
        plant_x[X_CMD] = command
        clock[K_TICK] = tick + 1
    return n_rows
