"""The simulated participant: the person's own shoulder torque while following the screen.

The same model is the experimenter's hand on the pendulum bench
(`pack_participant(..., experimenter_hand=True)`).

Structure (after van der El et al. 2016/2018: a "far-viewpoint" feed-forward on
the previewed target plus a compensatory feedback, both behind the
visual-motor delay; McRuer & Jex 1967 for the compensatory loop's crossover
behaviour; Gawthrop et al. 2011 for intermittent re-planning):

1. Pursuit (intermittent, re-planned minimum-jerk).  At re-plan instants t_k,
   spaced by a random interval in [replan_min_s, replan_max_s], the person plans
   a fifth-order (minimum-jerk) path from the previous plan's state
   (theta_p, omega_p, alpha_p)(t_k) to the perceived reference at the aim
   instant  s_k = t_k + T - (1 - delay_cancel) * delay_s,  i.e. to
   (r, r', r'')(s_k) + aim error, reached at t_k + T.  Aiming ahead on
   the preview cancels the person's own lag, but only partly: a residual lag
   (1 - delay_cancel) * delay_s remains.  The person can read the reference only
   up to  t - delay_s + preview_s;  beyond that they extrapolate the last visible
   slope with gain extrapolation_gain (< 1: people under-extrapolate), which is
   what makes tracking worse without preview.
   The plan's duration is horizon_s, or min_horizon_s when the preview is
   shorter than that (a target can only be aimed at as far ahead as it shows):
   T = min(horizon_s, max(min_horizon_s, preview_s)).
   Quintic from (x0, v0, a0) to (xf, vf, af) in T:
       x(u) = x0 + v0 u + a0/2 u^2 + c3 u^3 + c4 u^4 + c5 u^5,
       c3 = (20 dx - (8 vf + 12 v0) T - (3 a0 - af) T^2) / (2 T^3)
       c4 = (-30 dx + (14 vf + 16 v0) T + (3 a0 - 2 af) T^2) / (2 T^4)
       c5 = (12 dx - 6 (vf + v0) T - (a0 - af) T^2) / (2 T^5),   dx = xf - x0.

2. Compensatory (crossover-like) feedback.  The person sees their arm's trace
   on the screen, and recalls their intended path (efference copy), delay_s
   late, and corrects the deviation  e_v(t) = theta_p(t - delay_s) -
   theta_seen(t - delay_s)  with an integrator plus lead.  theta_seen is the
   displayed (IMU) angle when the caller writes it to p_state[S_DISPLAY_ANGLE]
   before each call, else the true angle; so an IMU bias shifts the true arm by
   minus that bias, as it would a real participant who watches the trace:
       dc/dt = k_i e_v,    c_set = c + k_i lead_s e_v,    |c|, |c_set| <= correction_max_rad.
   This is what removes a mismatch between the support the person relies on
   and the support the rig gives.  k_i follows McRuer & Jex's crossover
   regression: the person sets it for a phase margin phase_margin_deg of
       L(jw) = k_i (1 + lead_s jw) / (jw) exp(-jw delay_s) H(jw),
       H = w_n^2 / (w_n^2 - w^2 + 2j zeta w_n w)   (the arm on its impedance),
   which puts the crossover at 1.2-4.3 rad/s over the drawn persons
   (McRuer & Jex 1967: 2-5 rad/s); see `compensatory_gain_rad_s`.  The pursuit
   lag (1 - delay_cancel) delay_s is not seen as an error: it stays in the RMSE.

3. Execution: an internal inverse model with reliance on the assistance, plus
   the arm's muscular impedance about the set point theta_set = theta_p + c:
       tau_vol = J_hat alpha_p + (1 - s_learned) G_hat sin(theta)
                 + K (theta_set - theta) + B (omega_p - omega)
       tau_vol <- tau_vol + n(t) (noise_const_nm + noise_sdn |tau_vol|)
       tau_vol <- clip(tau_vol, -torque_max_nm, torque_max_nm)
   K = J_hat omega_n^2, B = 2 zeta sqrt(K J_hat).  n(t) is unit-variance noise
   low-passed with time constant noise_tau_s (signal-dependent noise: Harris &
   Wolpert 1998; the low-pass stands for muscle twitch dynamics).
   Reliance: s_learned relaxes toward the expected support level (set by the
   kernel from the configured assistance; 0 unpowered) with time constant
   support_learn_tau_s, so the person's own gravity feed-forward falls as
   support rises; a mismatch between the rig's real support and the learned one
   shows as a tracking error that the compensatory loop then corrects.

4. Passive joint (always on):  tau_pass = -passive_damping omega
   + k_lim (theta_lo - theta) if theta < theta_lo, - k_lim (theta - theta_hi)
   if theta > theta_hi (with damping b_lim inside the limit zone).
   Modes (p_params[P_MODE], set by the kernel): MODE_TRACKING follows the
   screen; MODE_RELAXED (calibration sweep, the rig moves the arm) replaces
   tau_vol by relaxed_help * G_hat sin(theta) (people do not relax completely),
   and plan and correction restart from the arm's state when voluntary control
   resumes; MODE_RESTING (no target, e.g. rest between conditions) plans to
   the hanging arm (0 rad) instead of the reference and holds it there.

Returned: tau_vol + tau_pass, N m, positive = elevating.

Parameters (per person, drawn uniformly from these ranges by `draw_person`;
`PersonParams()` is the mid-range person):

| field | range | unit | source |
| --- | --- | --- | --- |
| delay_s | 0.15 - 0.30 | s | visual-motor delay, McRuer & Jex 1967 |
| delay_cancel | 0.5 - 0.8 | - | fraction of own lag cancelled by aiming ahead; van der El 2016/2018 (residual lag), estimate |
| horizon_s | 0.4 - 0.7 | s | far-viewpoint look-ahead, van der El 2018 order of magnitude; estimate |
| replan_min_s / replan_max_s | 0.10 / 0.20 | s | intermittent control interval (brief; Gawthrop et al. 2011 order) |
| aim_sd_deg | 0.5 - 2.0 | deg | visual estimation error of the aim point, estimate |
| extrapolation_gain | 0.4 - 0.8 | - | extrapolation of unseen reference, estimate |
| phase_margin_deg | 45 - 65 | deg | sets k_i (crossover regression, McRuer & Jex 1967); estimate |
| lead_s | 0.10 - 0.20 | s | lead of the compensatory loop, estimate |
| min_horizon_s | 0.20 - 0.30 | s | shortest corrective sub-movement, estimate |
| inertia_error | -0.15 - +0.15 | - | internal-model error of J, estimate |
| gravity_error | -0.10 - +0.10 | - | internal-model error of G, estimate |
| omega_n_rad_s | 6 - 9 | rad/s | arm impedance: shoulder stiffness about 10-30 N m/rad at 0.35 kg m^2, estimate |
| zeta | 0.5 - 0.8 | - | impedance damping ratio, estimate |
| noise_sdn | 0.04 - 0.10 | - | signal-dependent motor noise, Harris & Wolpert 1998 / Jones et al. 2002 order |
| noise_const_nm | 0.05 - 0.15 | N m | constant motor noise (tremor), estimate |
| noise_tau_s | 0.03 - 0.06 | s | muscle twitch low-pass, estimate |
| support_learn_tau_s | 5 - 20 | s | how fast reliance on the support is learned, estimate |
| relaxed_help | 0.0 - 0.08 | - | residual own gravity support while "relaxed", estimate |
| passive_damping_nms | 0.2 - 0.5 | N m s/rad | relaxed shoulder, estimate |
| torque_max_nm | 40 (hand 30) | N m | shoulder flexion strength order (hand on pendulum), estimate |
| theta_lo_deg / theta_hi_deg | -30 / 170 | deg | anatomical limits in elevation; none for the hand |
| k_lim / b_lim | 60 / 2 | N m/rad, N m s/rad | limit stiffness / damping, estimate |
| correction_max_deg | 30 | deg | bound of the compensatory integrator, estimate |

Behaviour on a simple arm (J = 0.35 kg m^2, G = 9 N m, integrated at 1 kHz in
tests/sim/test_participant.py; 10 persons): minimum-jerk moves 0 -> target -> 0
at 84 deg/s peak, angle RMSE with the 2 s preview 1.6-5.1 deg (means 2.3 / 3.1
/ 3.4 deg for 30 / 60 / 90 deg), without preview 7-13 deg; sines 50 + 40
sin(2 pi f t) deg with preview, RMSE / amplitude ratio / phase (means of 6):
0.05 Hz 1.1 deg / 1.00 / -1 deg, 0.25 Hz 3.8 / 1.02 / -7, 0.5 Hz 9.1 / 1.03 / -18,
0.75 Hz 13.7 / 0.91 / -28, 1.0 Hz 13.3 / 0.77 / -26 (at 1 Hz the plan horizon is
about half a period and the quintic path cuts the peaks: the loss shows as gain).
Holding still: sway 0.6-1.1 deg SD.  These are true joint angles; the rig's
IMU adds its own error (`sim.sensors`).

Noise: every call takes `noise`, a row of at least `NOISE_PER_CALL` fresh
standard-normal draws (pre-drawn by the caller from its numpy Generator):
noise[0] motor noise, noise[1] re-plan interval (mapped to uniform),
noise[2] aim error.  Nothing here touches numba's global RNG.

Timing: t_s and ref_t_s are on the same clock (seconds).  The reference is the
screen's setpoint samples, drawn as a line (linear interpolation), the first
value held before the first stamp and the last after the end; empty arrays
mean "no target": the person holds the current plan.  `angle_rad` and
`angular_velocity_rad_s` are the true joint state (muscle mechanics, gravity
feed-forward); the screen's trace enters through p_state[S_DISPLAY_ANGLE].  Call at a
steady rate (the plant/control rate, 1 kHz in the sim); the delay line holds
`BUFFER_LEN` calls, which is enough for delay_s at up to 3 kHz.  After a pause
of more than MAX_CALL_GAP_S between calls the person starts afresh from where
the arm is (their learned reliance on the support is kept).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

NOISE_PER_CALL = 3
MAX_CALL_GAP_S = 0.05  # a longer pause between calls restarts the plan from the arm's state

# Values of p_params[P_MODE]
MODE_TRACKING = 0.0  # follow the screen
MODE_RELAXED = 1.0  # limp arm: the rig moves it (calibration sweep)
MODE_RESTING = 2.0  # no target: lower the arm to hanging under own control and hold it there

# ---- p_params layout -------------------------------------------------------
P_DELAY_S = 0
P_DELAY_CANCEL = 1
P_PREVIEW_S = 2
P_HORIZON_S = 3
P_REPLAN_MIN_S = 4
P_REPLAN_MAX_S = 5
P_AIM_SD_RAD = 6
P_EXTRAP_GAIN = 7
P_COMP_GAIN_RAD_S = 8
P_INERTIA_HAT = 9
P_GRAVITY_HAT_NM = 10
P_STIFFNESS_NM_RAD = 11
P_DAMPING_NMS_RAD = 12
P_NOISE_SDN = 13
P_NOISE_CONST_NM = 14
P_NOISE_TAU_S = 15
P_EXPECTED_SUPPORT = 16  # set by the kernel from the configured assistance (0 unpowered)
P_SUPPORT_LEARN_TAU_S = 17
P_MODE = 18  # MODE_*: set by the kernel (set_relaxed / set_resting)
P_RELAXED_HELP = 19
P_PASSIVE_DAMPING = 20
P_THETA_LO = 21
P_THETA_HI = 22
P_K_LIM = 23
P_B_LIM = 24
P_TORQUE_MAX_NM = 25
P_CORRECTION_MAX_RAD = 26
P_EXPERIMENTER_HAND = 27
P_LEAD_S = 28
P_MIN_HORIZON_S = 29
N_PARAMS = 30

# ---- p_state layout --------------------------------------------------------
S_STARTED = 0
S_T_LAST = 1
S_PLAN_T0 = 2
S_PLAN_T = 3
S_NEXT_REPLAN = 4
S_C0 = 5  # ... S_C0 + 5: quintic coefficients
S_CORR = 11
S_NOISE = 12
S_SUPPORT = 13
S_WAS_RELAXED = 14
S_BUF_W = 15  # number of samples written
S_BUF_R = 16  # index (count) of the newest sample not newer than t - delay
S_LAST_TORQUE = 17
S_CORR_SET = 18  # correction applied to the set point: integral + lead
S_DT_CACHED = 19
S_LEARN_GAIN = 20
S_NOISE_POLE = 21
S_NOISE_GAIN = 22
S_DISPLAY_ANGLE = 23  # the angle the screen shows (IMU), written by the caller before each call; NaN = none
S_HEADER = 24
BUFFER_LEN = 1024  # a power of two: slots are count & BUFFER_MASK
BUFFER_MASK = BUFFER_LEN - 1
S_BUF_T = S_HEADER
S_BUF_ANGLE = S_HEADER + BUFFER_LEN
S_BUF_PLAN = S_HEADER + 2 * BUFFER_LEN
N_STATE = S_HEADER + 3 * BUFFER_LEN


@dataclass(frozen=True)
class PersonParams:
    """One person's (or experimenter's hand's) parameters; defaults = mid-range.

    See the module docstring for each field's meaning, unit and source.
    """

    delay_s: float = 0.22
    delay_cancel: float = 0.65
    horizon_s: float = 0.55
    min_horizon_s: float = 0.25
    replan_min_s: float = 0.10
    replan_max_s: float = 0.20
    aim_sd_deg: float = 0.65
    extrapolation_gain: float = 0.6
    phase_margin_deg: float = 55.0
    lead_s: float = 0.15
    inertia_error: float = 0.0
    gravity_error: float = 0.0
    omega_n_rad_s: float = 7.5
    zeta: float = 0.65
    noise_sdn: float = 0.05
    noise_const_nm: float = 0.065
    noise_tau_s: float = 0.045
    support_learn_tau_s: float = 12.0
    relaxed_help: float = 0.04
    passive_damping_nms: float = 0.35
    torque_max_nm: float = 40.0
    theta_lo_deg: float = -30.0
    theta_hi_deg: float = 170.0
    k_lim_nm_rad: float = 60.0
    b_lim_nms_rad: float = 2.0
    correction_max_deg: float = 30.0


# (low, high) of the uniform draw per person; fields not listed are fixed.
PERSON_RANGES: dict[str, tuple[float, float]] = {
    "delay_s": (0.15, 0.30),
    "delay_cancel": (0.5, 0.8),
    "horizon_s": (0.4, 0.7),
    "min_horizon_s": (0.2, 0.3),
    "aim_sd_deg": (0.3, 1.0),
    "extrapolation_gain": (0.4, 0.8),
    "phase_margin_deg": (45.0, 65.0),
    "lead_s": (0.1, 0.2),
    "inertia_error": (-0.15, 0.15),
    "gravity_error": (-0.10, 0.10),
    "omega_n_rad_s": (6.0, 9.0),
    "zeta": (0.5, 0.8),
    "noise_sdn": (0.03, 0.07),
    "noise_const_nm": (0.03, 0.10),
    "noise_tau_s": (0.03, 0.06),
    "support_learn_tau_s": (5.0, 20.0),
    "relaxed_help": (0.0, 0.08),
    "passive_damping_nms": (0.2, 0.5),
}


def draw_person(rng: np.random.Generator, experimenter_hand: bool = False) -> PersonParams:
    """Draw one person's parameters uniformly within `PERSON_RANGES` (fixed order, so
    the same generator state gives the same person)."""
    values = {name: float(rng.uniform(lo, hi)) for name, (lo, hi) in PERSON_RANGES.items()}
    if experimenter_hand:
        # A hand on a bench pendulum: no anatomical limits of the pendulum, never relaxed.
        values.update(relaxed_help=0.0, torque_max_nm=30.0, theta_lo_deg=-1e6, theta_hi_deg=1e6)
    return PersonParams(**values)


def pack_participant(
    rng: np.random.Generator | None,
    *,
    inertia_kg_m2: float,
    gravity_torque_max_nm: float,
    experimenter_hand: bool = False,
    preview_s: float = 2.0,
    expected_support: float = 0.0,
    person: PersonParams | None = None,
) -> np.ndarray:
    """Pack a person into the float64 parameter vector `participant_torque_nm` reads.

    rng: draws the person (`draw_person`) unless `person` is given; with both None
    the mid-range person is used.
    inertia_kg_m2, gravity_torque_max_nm: the limb (or pendulum) the person moves;
    the person's internal model is these times (1 + inertia_error / gravity_error).
    experimenter_hand: the pendulum bench's experimenter instead of a participant.
    preview_s: how far ahead the screen shows the reference (2 s in the study).
    expected_support: fraction of gravity the person expects the rig to carry (the
    kernel sets it from the configured assistance, 0 unpowered; see `set_expected_support`).
    """
    if not (inertia_kg_m2 > 0 and math.isfinite(inertia_kg_m2)):
        raise ValueError(f"inertia_kg_m2 = {inertia_kg_m2!r}: accepted a positive finite number")
    if not (gravity_torque_max_nm >= 0 and math.isfinite(gravity_torque_max_nm)):
        raise ValueError(f"gravity_torque_max_nm = {gravity_torque_max_nm!r}: accepted a finite number >= 0")
    if not (0.0 <= preview_s <= 30.0):
        raise ValueError(f"preview_s = {preview_s!r}: accepted 0 to 30 s")
    if person is None:
        person = draw_person(rng, experimenter_hand) if rng is not None else PersonParams()
    p = np.zeros(N_PARAMS)
    j_hat = inertia_kg_m2 * (1.0 + person.inertia_error)
    k = j_hat * person.omega_n_rad_s**2
    p[P_DELAY_S] = person.delay_s
    p[P_DELAY_CANCEL] = person.delay_cancel
    p[P_PREVIEW_S] = preview_s
    p[P_HORIZON_S] = person.horizon_s
    p[P_REPLAN_MIN_S] = person.replan_min_s
    p[P_REPLAN_MAX_S] = person.replan_max_s
    p[P_AIM_SD_RAD] = math.radians(person.aim_sd_deg)
    p[P_EXTRAP_GAIN] = person.extrapolation_gain
    p[P_COMP_GAIN_RAD_S] = compensatory_gain_rad_s(person)[0]
    p[P_INERTIA_HAT] = j_hat
    p[P_GRAVITY_HAT_NM] = gravity_torque_max_nm * (1.0 + person.gravity_error)
    p[P_STIFFNESS_NM_RAD] = k
    p[P_DAMPING_NMS_RAD] = 2.0 * person.zeta * math.sqrt(k * j_hat)
    p[P_NOISE_SDN] = person.noise_sdn
    p[P_NOISE_CONST_NM] = person.noise_const_nm
    p[P_NOISE_TAU_S] = person.noise_tau_s
    p[P_EXPECTED_SUPPORT] = expected_support
    p[P_SUPPORT_LEARN_TAU_S] = person.support_learn_tau_s
    p[P_MODE] = 0.0
    p[P_RELAXED_HELP] = person.relaxed_help
    p[P_PASSIVE_DAMPING] = person.passive_damping_nms
    p[P_THETA_LO] = math.radians(person.theta_lo_deg)
    p[P_THETA_HI] = math.radians(person.theta_hi_deg)
    p[P_K_LIM] = person.k_lim_nm_rad
    p[P_B_LIM] = person.b_lim_nms_rad
    p[P_TORQUE_MAX_NM] = person.torque_max_nm
    p[P_CORRECTION_MAX_RAD] = math.radians(person.correction_max_deg)
    p[P_EXPERIMENTER_HAND] = 1.0 if experimenter_hand else 0.0
    p[P_LEAD_S] = person.lead_s
    p[P_MIN_HORIZON_S] = person.min_horizon_s
    return p


def compensatory_gain_rad_s(person: PersonParams) -> tuple[float, float]:
    """Integrator gain of the compensatory loop and the crossover frequency it gives.

    Crossover regression (McRuer & Jex 1967): the operator sets the gain so the
    open loop keeps a phase margin.  The loop is
        L(jw) = k_i (1 + T_L jw) / (jw) * exp(-jw delay_s) * H(jw),
        H(jw) = w_n^2 / (w_n^2 - w^2 + 2j zeta w_n w)   (the arm on its impedance),
    and w_x solves  arg L(j w_x) = -180 deg + phase_margin_deg;  k_i = 1 / |L(j w_x) / k_i|.
    Returns (k_i in rad/s per rad of error, w_x in rad/s).
    """
    wn, zeta, lead, delay = person.omega_n_rad_s, person.zeta, person.lead_s, person.delay_s

    def shape(w: float) -> complex:
        h = wn * wn / complex(wn * wn - w * w, 2.0 * zeta * wn * w)
        return complex(1.0, lead * w) / complex(0.0, w) * complex(math.cos(w * delay), -math.sin(w * delay)) * h

    def phase_deg(w: float) -> float:
        # unwrapped: each factor's phase added separately
        h_phase = math.atan2(2.0 * zeta * wn * w, wn * wn - w * w)
        return math.degrees(-math.pi / 2 + math.atan(lead * w) - w * delay - h_phase)

    target = -180.0 + person.phase_margin_deg
    lo, hi = 1e-3, 50.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if phase_deg(mid) > target:
            lo = mid
        else:
            hi = mid
    w_x = 0.5 * (lo + hi)
    return 1.0 / abs(shape(w_x)), w_x


def set_expected_support(p_params: np.ndarray, support: float) -> None:
    """Set the support fraction (0-1) the person expects; they learn it over
    support_learn_tau_s (the kernel may also write p_params[P_EXPECTED_SUPPORT])."""
    p_params[P_EXPECTED_SUPPORT] = min(max(support, 0.0), 1.0)


def set_relaxed(p_params: np.ndarray, relaxed: bool) -> None:
    """Relaxed mode for the calibration sweep (the rig moves the arm)."""
    p_params[P_MODE] = MODE_RELAXED if relaxed else MODE_TRACKING


def set_resting(p_params: np.ndarray, resting: bool) -> None:
    """Resting (no target on the screen, e.g. between conditions): the person lowers
    the arm to hanging with the same re-planned movements and holds it there, instead
    of dropping it limp."""
    p_params[P_MODE] = MODE_RESTING if resting else MODE_TRACKING


def new_participant_state() -> np.ndarray:
    """A fresh state: the person starts from wherever the arm is at the first call."""
    st = np.zeros(N_STATE)
    st[S_DISPLAY_ANGLE] = np.nan
    return st


@njit(cache=True)
def _ref_at(ref_t_s: np.ndarray, ref_angle_rad: np.ndarray, s: float) -> float:
    """The screen's reference at time s: linear between samples, held outside."""
    n = ref_t_s.shape[0]
    if s <= ref_t_s[0]:
        return ref_angle_rad[0]
    if s >= ref_t_s[n - 1]:
        return ref_angle_rad[n - 1]
    i = np.searchsorted(ref_t_s, s, side="right")  # ref_t_s[i-1] <= s < ref_t_s[i]
    t0 = ref_t_s[i - 1]
    dt = ref_t_s[i] - t0
    if dt <= 0.0:
        return ref_angle_rad[i]
    w = (s - t0) / dt
    return ref_angle_rad[i - 1] + w * (ref_angle_rad[i] - ref_angle_rad[i - 1])


@njit(cache=True)
def _perceived_ref(ref_t_s: np.ndarray, ref_angle_rad: np.ndarray, s: float, s_visible: float, gain: float,
                   max_span: float) -> float:
    """What the person believes the reference is at s, seeing it only up to s_visible."""
    if s <= s_visible:
        return _ref_at(ref_t_s, ref_angle_rad, s)
    h = 0.1
    r_vis = _ref_at(ref_t_s, ref_angle_rad, s_visible)
    slope = (r_vis - _ref_at(ref_t_s, ref_angle_rad, s_visible - h)) / h
    span = s - s_visible
    if span > max_span:
        span = max_span
    return r_vis + gain * slope * span


@njit(cache=True, inline="always")
def _plan_eval(st: np.ndarray, t_s: float) -> tuple[float, float, float]:
    """Position, velocity, acceleration of the current plan at t_s (end state held)."""
    u = t_s - st[S_PLAN_T0]
    if u > st[S_PLAN_T]:
        u = st[S_PLAN_T]
    if u < 0.0:
        u = 0.0
    c0 = st[S_C0]
    c1 = st[S_C0 + 1]
    c2 = st[S_C0 + 2]
    c3 = st[S_C0 + 3]
    c4 = st[S_C0 + 4]
    c5 = st[S_C0 + 5]
    x = c0 + u * (c1 + u * (c2 + u * (c3 + u * (c4 + u * c5))))
    v = c1 + u * (2.0 * c2 + u * (3.0 * c3 + u * (4.0 * c4 + u * 5.0 * c5)))
    a = 2.0 * c2 + u * (6.0 * c3 + u * (12.0 * c4 + u * 20.0 * c5))
    if t_s - st[S_PLAN_T0] > st[S_PLAN_T]:
        v = 0.0
        a = 0.0
    return x, v, a


@njit(cache=True)
def _set_quintic(st: np.ndarray, t0: float, big_t: float, x0: float, v0: float, a0: float,
                 xf: float, vf: float, af: float) -> None:
    dx = xf - x0
    t2 = big_t * big_t
    t3 = t2 * big_t
    st[S_PLAN_T0] = t0
    st[S_PLAN_T] = big_t
    st[S_C0] = x0
    st[S_C0 + 1] = v0
    st[S_C0 + 2] = 0.5 * a0
    st[S_C0 + 3] = (20.0 * dx - (8.0 * vf + 12.0 * v0) * big_t - (3.0 * a0 - af) * t2) / (2.0 * t3)
    st[S_C0 + 4] = (-30.0 * dx + (14.0 * vf + 16.0 * v0) * big_t + (3.0 * a0 - 2.0 * af) * t2) / (2.0 * t3 * big_t)
    st[S_C0 + 5] = (12.0 * dx - 6.0 * (vf + v0) * big_t - (a0 - af) * t2) / (2.0 * t3 * t2)


@njit(cache=True)
def _replan(p: np.ndarray, st: np.ndarray, t_s: float, ref_t_s: np.ndarray, ref_angle_rad: np.ndarray,
            u_interval: float, z_aim: float, resting: bool) -> None:
    x0, v0, a0 = _plan_eval(st, t_s)
    # A target can only be aimed at as far ahead as it is shown.
    horizon = min(p[P_HORIZON_S], max(p[P_MIN_HORIZON_S], p[P_PREVIEW_S]))
    if resting:
        xf = 0.0  # hanging
        vf = 0.0
        af = 0.0
    elif ref_t_s.shape[0] == 0:
        xf = x0
        vf = 0.0
        af = 0.0
    else:
        delay = p[P_DELAY_S]
        s = t_s + horizon - (1.0 - p[P_DELAY_CANCEL]) * delay
        s_vis = t_s - delay + p[P_PREVIEW_S]
        g = p[P_EXTRAP_GAIN]
        h = 0.04
        rm = _perceived_ref(ref_t_s, ref_angle_rad, s - h, s_vis, g, delay)
        r0 = _perceived_ref(ref_t_s, ref_angle_rad, s, s_vis, g, delay)
        rp = _perceived_ref(ref_t_s, ref_angle_rad, s + h, s_vis, g, delay)
        xf = r0 + p[P_AIM_SD_RAD] * z_aim
        vf = (rp - rm) / (2.0 * h)
        af = (rp - 2.0 * r0 + rm) / (h * h)
    lo = p[P_THETA_LO] + 0.05
    hi = p[P_THETA_HI] - 0.05
    if xf < lo:
        xf = lo
        vf = 0.0
        af = 0.0
    elif xf > hi:
        xf = hi
        vf = 0.0
        af = 0.0
    _set_quintic(st, t_s, horizon, x0, v0, a0, xf, vf, af)
    st[S_NEXT_REPLAN] = t_s + p[P_REPLAN_MIN_S] + u_interval * (p[P_REPLAN_MAX_S] - p[P_REPLAN_MIN_S])


@njit(cache=True)
def _restart(p: np.ndarray, st: np.ndarray, t_s: float, angle_rad: float, angular_velocity_rad_s: float) -> None:
    """Plan from the arm's present state (first call, or leaving relaxed mode)."""
    _set_quintic(st, t_s, p[P_HORIZON_S], angle_rad, angular_velocity_rad_s, 0.0,
                 angle_rad, angular_velocity_rad_s, 0.0)
    st[S_C0 + 3] = 0.0
    st[S_C0 + 4] = 0.0
    st[S_C0 + 5] = 0.0
    st[S_PLAN_T] = 0.0  # hold the present angle until the first re-plan
    st[S_CORR] = 0.0
    st[S_CORR_SET] = 0.0
    st[S_NEXT_REPLAN] = t_s
    st[S_BUF_W] = 0.0  # forget the delay line: it held another mode's samples
    st[S_BUF_R] = 0.0


@njit(cache=True)
def participant_torque_nm(p_params: np.ndarray, p_state: np.ndarray, t_s: float, ref_t_s: np.ndarray,
                          ref_angle_rad: np.ndarray, angle_rad: float, angular_velocity_rad_s: float,
                          noise: np.ndarray) -> float:
    """The person's own shoulder torque (N m, + = elevating) at t_s; see the module docstring.

    Updates p_state in place.  noise: >= NOISE_PER_CALL fresh standard normals.
    """
    p = p_params
    st = p_state
    relaxed = p[P_MODE] == MODE_RELAXED
    resting = p[P_MODE] == MODE_RESTING
    if st[S_STARTED] == 0.0:
        st[S_STARTED] = 1.0
        st[S_T_LAST] = t_s
        st[S_SUPPORT] = p[P_EXPECTED_SUPPORT]
        st[S_NOISE] = 0.0
        st[S_DT_CACHED] = -1.0
        st[S_WAS_RELAXED] = 1.0 if relaxed else 0.0
        _restart(p, st, t_s, angle_rad, angular_velocity_rad_s)
    dt = t_s - st[S_T_LAST]
    if dt < 0.0:
        dt = 0.0
    st[S_T_LAST] = t_s
    gap = dt > MAX_CALL_GAP_S  # not called for a while (the kernel left the person out)
    if gap:
        dt = 0.0

    # The call rate is steady: recompute the filter poles only when it changes (k * dt
    # clocks differ in the last bits from call to call, hence the tolerance).
    if abs(dt - st[S_DT_CACHED]) > 1e-9:
        st[S_DT_CACHED] = dt
        tau_learn = p[P_SUPPORT_LEARN_TAU_S]
        st[S_LEARN_GAIN] = 1.0 - math.exp(-dt / tau_learn) if tau_learn > 0.0 else 1.0
        tau_n = p[P_NOISE_TAU_S]
        a_n = math.exp(-dt / tau_n) if tau_n > 0.0 else 0.0
        st[S_NOISE_POLE] = a_n
        st[S_NOISE_GAIN] = math.sqrt(1.0 - a_n * a_n)

    # Learned reliance on the support.
    st[S_SUPPORT] += (p[P_EXPECTED_SUPPORT] - st[S_SUPPORT]) * st[S_LEARN_GAIN]

    # Motor-noise process (unit variance, low-passed).
    st[S_NOISE] = st[S_NOISE_POLE] * st[S_NOISE] + st[S_NOISE_GAIN] * noise[0]

    g_sin = p[P_GRAVITY_HAT_NM] * math.sin(angle_rad)
    if relaxed:
        st[S_WAS_RELAXED] = 1.0
        tau_vol = p[P_RELAXED_HELP] * g_sin
    else:
        if st[S_WAS_RELAXED] != 0.0 or gap:
            st[S_WAS_RELAXED] = 0.0
            _restart(p, st, t_s, angle_rad, angular_velocity_rad_s)
        if t_s >= st[S_NEXT_REPLAN]:
            u_interval = 0.5 * (1.0 + math.erf(noise[1] / math.sqrt(2.0)))
            _replan(p, st, t_s, ref_t_s, ref_angle_rad, u_interval, noise[2], resting)
        x_p, v_p, a_p = _plan_eval(st, t_s)

        # Delay line: the person sees their arm on the screen (or, without a screen trace,
        # feels it), and recalls their plan, delay_s late.
        w = int(st[S_BUF_W])
        slot = w & BUFFER_MASK
        st[S_BUF_T + slot] = t_s
        shown = st[S_DISPLAY_ANGLE]
        st[S_BUF_ANGLE + slot] = angle_rad if math.isnan(shown) else shown
        st[S_BUF_PLAN + slot] = x_p
        w += 1
        st[S_BUF_W] = w
        r = int(st[S_BUF_R])
        if r < w - BUFFER_LEN + 1:
            r = w - BUFFER_LEN + 1
        t_seen = t_s - p[P_DELAY_S]
        while r + 1 < w and st[S_BUF_T + ((r + 1) & BUFFER_MASK)] <= t_seen:
            r += 1
        st[S_BUF_R] = r
        slot = r & BUFFER_MASK
        e_seen = st[S_BUF_PLAN + slot] - st[S_BUF_ANGLE + slot]

        # Compensatory loop: integral plus lead on the seen deviation from the plan.
        cmax = p[P_CORRECTION_MAX_RAD]
        c = st[S_CORR] + p[P_COMP_GAIN_RAD_S] * e_seen * dt
        c = min(max(c, -cmax), cmax)
        st[S_CORR] = c
        c_set = c + p[P_COMP_GAIN_RAD_S] * p[P_LEAD_S] * e_seen
        st[S_CORR_SET] = min(max(c_set, -cmax), cmax)

        tau_vol = (p[P_INERTIA_HAT] * a_p + (1.0 - st[S_SUPPORT]) * g_sin
                   + p[P_STIFFNESS_NM_RAD] * (x_p + st[S_CORR_SET] - angle_rad)
                   + p[P_DAMPING_NMS_RAD] * (v_p - angular_velocity_rad_s))
        tau_vol += st[S_NOISE] * (p[P_NOISE_CONST_NM] + p[P_NOISE_SDN] * abs(tau_vol))
    tmax = p[P_TORQUE_MAX_NM]
    if tau_vol > tmax:
        tau_vol = tmax
    elif tau_vol < -tmax:
        tau_vol = -tmax

    tau = tau_vol - p[P_PASSIVE_DAMPING] * angular_velocity_rad_s
    if angle_rad < p[P_THETA_LO]:
        tau += p[P_K_LIM] * (p[P_THETA_LO] - angle_rad) - p[P_B_LIM] * angular_velocity_rad_s
    elif angle_rad > p[P_THETA_HI]:
        tau -= p[P_K_LIM] * (angle_rad - p[P_THETA_HI]) + p[P_B_LIM] * angular_velocity_rad_s
    st[S_LAST_TORQUE] = tau
    return tau
