"""The rig's controllers, as the microcontroller runs them: discrete time at 1 kHz.

One jitted function, `controller_step`, serves every controller kind; the
configuration is packed once into a float64 array (`pack_controller`), the
controller's memory lives in a second array (`new_controller_state`), so the
simulated rig's kernel (and a test) can call it at 1 kHz without Python.

Force error ``e = F_ref - F_e`` (reference minus measured cable force, N);
``int e`` is the rectangle-rule integral ``sum e_k dt`` with ``dt = 1 ms``.

===========  ====  =========================================================  =========
kind         mode  command                                                    unit
===========  ====  =========================================================  =========
unpowered    0     motor disabled                                             -
DF           1     F = P e + I int e + F_ref                                  N
DFF          1     F = P e + I int e + F_ff(v) [+ F_ref, see below]           N
IF           2     v = P e + I int e + K_s theta_dot                          m/s
position     2     v = P (theta_ref - theta) + I int (theta_ref - theta)      m/s
                   + K_s theta_ref_dot (low-passed, tau = 20 ms)
speed        2     v = setpoint (cable speed)                                 m/s
open_force   1     F = setpoint (force command, no feedback: break-away ramp) N
===========  ====  =========================================================  =========

Mode 1 = the servo amplifier in current mode (command = force at the cable),
mode 2 = speed mode (command = cable pulling speed, + = pulling in).

Reference ``F_ref``: ``assistance * ga_force_n(theta)`` (`rig.ga_model`) when the
configuration's ``reference_source`` is ``"ga_model"``, else the force setpoint;
either way clamped to ``[pretension_n, force_limit_n]``. A missing setpoint
(NaN) means pretension (force), hold the current angle (position), 0 m/s (speed).

Every controller has:
- output limits: force commands in ``[pretension_n, COMMAND_FORCE_MAX_N]`` (pull
  only, the pretension floor keeps the cable from going slack; open_force up to
  ``force_limit_n``); speed commands in ``[-speed_limit_m_s, +speed_limit_m_s]``,
  never paying out while the measured force is below the pretension (paying out
  a slack cable only adds slack); IF's force error pays out only above
  ``pretension_n + IF_SLACK_GUARD_N``;
- anti-windup by conditional integration: the integral stops while the output
  is saturated in the direction the error pushes, and its contribution is
  bounded by the output range;
- trips: measured force above ``force_limit_n`` raises `Fault.FORCE_LIMIT`,
  cable speed above ``speed_limit_m_s`` raises `Fault.SPEED_LIMIT`; either
  latches the safe state;
- the safe state (trip or e-stop, reached on the very next call, i.e. within
  one control period): **motor disabled**, integral cleared; it latches until
  `reset_controller` (what `arm()` does). Pretension-only in current mode was
  the alternative; on the simulated rig it is not safe: when a loaded cable is
  released the motor runs back, the cable goes slack, and a constant 5 N then
  accelerates the free 13 kg motor mass until it strikes the end at ~0.1 m/s
  (~70 N on the fixed point). Disabled, the far end keeps only what the sheath's
  friction holds (a few N) and a person's arm back-drives the motor freely.

DFF reference feed-forward (`ControllerGains.dff_reference_feedforward`):
the source's equation is ``P e + I int e + F_ff(v)`` while its text says the
friction compensation comes "on top of DF". Default **True** (DF plus F_ff):
without ``F_ref`` the integral alone must build up the whole force, so DFF
would trail every change of the reference by the time the integral needs for it
(seconds at the default I) and would not be "DF with friction compensation" at
all. False reproduces the equation as printed.

Default gains (`DEFAULT_GAINS`) were tuned on the simulated rig (`sim.plant`)
with the bench protocols (steps 15-150 N, ramps 50 N/s) and the suit tasks:
DF/DFF are capped by the undamped motor-mass/cable mode: current mode adds no
damping, so the feed-forward step alone overshoots 40-50 % at the load cell; the
integral must make up the ~40 % transmission loss, and I = 20 /s is the most
that keeps a 150 N step below the 200 N force limit; IF's P sets the force
bandwidth through the cable stiffness (``~P k`` rad/s: ~60 rad/s on the fixed
bench with k ~ 30 kN/m, a few rad/s through the suit's soft tissue); its
K_s = 0.09 m/rad is the moment arm of the default cable geometry near 60 deg.
"""
from __future__ import annotations

import hashlib
import math
import os
from pathlib import Path

import numpy as np

import numba

import rig.friction
import rig.ga_model
from rig.config import ControllerGains, RigConfig
from rig.friction import friction_feedforward_n
from rig.ga_model import GA_N_PARAMS, ga_force_n, pack_ga_params
from rig.interface import Fault

def drop_stale_jit_cache(module_file: str, dependency_files: list[str]) -> None:
    """Delete a module's numba cache when a module it calls into has changed.

    numba's ``cache=True`` checks only the source of the cached function's own
    file, yet a jitted caller carries compiled copies of the jitted functions it
    calls: after an edit of ``rig/ga_model.py`` the cached controller would keep
    running the old G/A model. Call at import, before any jitted call. Works on
    the default cache location (``__pycache__`` next to the source); with
    NUMBA_CACHE_DIR set it does nothing.
    """
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    source = Path(module_file)
    digest = hashlib.sha256()
    for path in sorted(dependency_files):
        digest.update(Path(path).read_bytes())
    cache_dir = source.parent / "__pycache__"
    stamp = cache_dir / f"{source.stem}.jitdeps"
    try:
        if stamp.exists() and stamp.read_text() == digest.hexdigest():
            return
        for old in cache_dir.glob(f"{source.stem}.*.nb[ic]"):
            old.unlink(missing_ok=True)
        cache_dir.mkdir(exist_ok=True)
        stamp.write_text(digest.hexdigest())
    except OSError:
        pass  # a read-only install: numba then caches elsewhere or not at all


drop_stale_jit_cache(__file__, [rig.friction.__file__, rig.ga_model.__file__])

# ---------------------------------------------------------------- codes
KIND_UNPOWERED = 0
KIND_DF = 1
KIND_DFF = 2
KIND_IF = 3
KIND_POSITION = 4
KIND_SPEED = 5
KIND_OPEN_FORCE = 6
CONTROLLER_CODES: dict[str, int] = {
    "unpowered": KIND_UNPOWERED,
    "DF": KIND_DF,
    "DFF": KIND_DFF,
    "IF": KIND_IF,
    "position": KIND_POSITION,
    "speed": KIND_SPEED,
    "open_force": KIND_OPEN_FORCE,
}

MODE_DISABLED = 0
MODE_CURRENT = 1
MODE_SPEED = 2

CONTROL_PERIOD_S = 1e-3  # 1 kHz
# Ceiling of a current-mode command, as force at the cable (N): the amplifier's
# current limit (2.76 A) times K_t N / r. Above force_limit_n on purpose: the
# sheath and gear lose ~40 % on the way, and the *measured* force is what the
# force-limit trip guards.
COMMAND_FORCE_MAX_N = 300.0
# IF: below pretension + this the force error may not pay cable out. The sheath's
# static friction holds up to ~10 N at the far end with the motor side slack, so
# an admittance controller asked for 5 N there would pay out slack for ever (the
# prototype's finding) and then strike the end when the next step reels it in.
IF_SLACK_GUARD_N = 10.0

# ---------------------------------------------------------------- packed parameters
C_KIND = 0
C_P = 1
C_I = 2
C_KS = 3
C_DFF_REF = 4  # 1.0: DFF adds F_ref
C_REF_GA = 5  # 1.0: reference from the G/A model, 0.0: from the setpoint
C_ASSIST = 6
C_FORCE_LIMIT = 7  # N, trip and command ceiling
C_PRETENSION = 8  # N, command floor
C_SPEED_LIMIT = 9  # m/s, trip and command limit
C_DT = 10  # s
C_GA = 11  # first of GA_N_PARAMS packed G/A parameters
C_N_PARAMS = C_GA + GA_N_PARAMS

# ---------------------------------------------------------------- state
S_INTEGRAL = 0  # int e dt (N s; rad s for position)
S_FORCE_REF = 1  # reference force used by the last step (N), for telemetry
S_SAFE = 2  # 1.0 while the safe state is latched (trip or e-stop)
S_ESTOP = 3  # 1.0 while an e-stop is latched
S_FAULTS = 4  # latched Fault bits raised by the controller (as float)
S_MODE = 5  # last mode
S_COMMAND = 6  # last command
S_SATURATED = 7  # 1.0 if the last output was clipped
S_PREV_SETPOINT = 8  # position: last angle setpoint (rad), NaN before the first
S_REF_RATE = 9  # position: low-passed setpoint rate (rad/s)
S_N_STATE = 10

REF_RATE_TAU_S = 0.02  # low-pass of the position setpoint's rate (setpoints are a staircase)

_FAULT_FORCE_LIMIT = int(Fault.FORCE_LIMIT)
_FAULT_SPEED_LIMIT = int(Fault.SPEED_LIMIT)

DEFAULT_GAINS: dict[str, ControllerGains] = {
    # p: N/N, i: 1/s  (force command per force error)
    "DF": ControllerGains(p=1.5, i=20.0),
    "DFF": ControllerGains(p=1.5, i=20.0, dff_reference_feedforward=True),
    # p: (m/s)/N, i: (m/s)/(N s), k_s_m: m/rad
    "IF": ControllerGains(p=0.002, i=0.01, k_s_m=0.09),
    # p: (m/s)/rad, i: (m/s)/(rad s)
    "position": ControllerGains(p=0.1, i=0.05, k_s_m=0.08),
    "speed": ControllerGains(),
    "open_force": ControllerGains(),
    "unpowered": ControllerGains(),
}


def gains_for(config: RigConfig) -> ControllerGains:
    """The configuration's gains, or the controller's documented defaults."""
    return config.gains if config.gains is not None else DEFAULT_GAINS[config.controller]


def pack_controller(config: RigConfig) -> np.ndarray:
    """Pack a RigConfig into the float64 array `controller_step` reads (layout: C_*)."""
    g = gains_for(config)
    p = np.zeros(C_N_PARAMS, dtype=np.float64)
    p[C_KIND] = CONTROLLER_CODES[config.controller]
    p[C_P] = g.p
    p[C_I] = g.i
    p[C_KS] = g.k_s_m
    p[C_DFF_REF] = 1.0 if g.dff_reference_feedforward else 0.0
    p[C_REF_GA] = 1.0 if config.reference_source == "ga_model" else 0.0
    p[C_ASSIST] = config.assistance
    p[C_FORCE_LIMIT] = config.force_limit_n
    p[C_PRETENSION] = config.pretension_n
    p[C_SPEED_LIMIT] = config.speed_limit_m_s
    p[C_DT] = CONTROL_PERIOD_S
    if config.ga_model is not None:
        p[C_GA : C_GA + GA_N_PARAMS] = pack_ga_params(config.ga_model)
    return p


def new_controller_state() -> np.ndarray:
    """A fresh controller memory (integral 0, no latched fault or e-stop)."""
    s = np.zeros(S_N_STATE, dtype=np.float64)
    s[S_PREV_SETPOINT] = np.nan
    return s


@numba.njit(cache=True)
def reset_controller(state: np.ndarray) -> None:
    """Clear the integral, latched faults, the safe state and the e-stop (what arm() does)."""
    for k in range(state.shape[0]):
        state[k] = 0.0
    state[S_PREV_SETPOINT] = np.nan


@numba.njit(cache=True)
def estop_controller(state: np.ndarray) -> None:
    """Latch the e-stop: the next `controller_step` returns the safe state."""
    state[S_ESTOP] = 1.0
    state[S_SAFE] = 1.0
    state[S_INTEGRAL] = 0.0


@numba.njit(cache=True)
def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else (hi if x > hi else x)


@numba.njit(cache=True)
def _pi_output(state: np.ndarray, p_gain: float, i_gain: float, error: float, feedforward: float, dt: float, lo: float, hi: float) -> float:
    """u = p e + i int e + feedforward, clipped to [lo, hi], with conditional integration."""
    integral = state[S_INTEGRAL]
    unclipped = p_gain * error + i_gain * integral + feedforward
    saturated_high = unclipped >= hi and error > 0.0
    saturated_low = unclipped <= lo and error < 0.0
    if not (saturated_high or saturated_low):
        integral += error * dt
        if i_gain > 0.0:
            # the integral's contribution never exceeds the output range
            span = (hi - lo) / i_gain
            integral = _clip(integral, -span, span)
        state[S_INTEGRAL] = integral
    u = p_gain * error + i_gain * integral + feedforward
    out = _clip(u, lo, hi)
    state[S_SATURATED] = 1.0 if out != u else 0.0
    return out


@numba.njit(cache=True)
def _safe_output(state: np.ndarray) -> tuple[int, float]:
    state[S_INTEGRAL] = 0.0
    state[S_FORCE_REF] = 0.0
    state[S_MODE] = MODE_DISABLED
    state[S_COMMAND] = 0.0
    return MODE_DISABLED, 0.0


@numba.njit(cache=True)
def controller_step(
    params: np.ndarray,
    state: np.ndarray,
    setpoint: float,
    angle_rad: float,
    angular_velocity_rad_s: float,
    force_n: float,
    cable_speed_m_s: float,
) -> tuple[int, float]:
    """One 1 kHz step: (mode, command) from the measurements (module docstring).

    setpoint: force (N) for DF/DFF/IF with a setpoint reference and for
    open_force, angle (rad) for position, cable speed (m/s) for speed; NaN = none.
    """
    kind = int(params[C_KIND])
    pretension = params[C_PRETENSION]
    force_limit = params[C_FORCE_LIMIT]
    speed_limit = params[C_SPEED_LIMIT]
    dt = params[C_DT]

    if kind != KIND_UNPOWERED:
        faults = int(state[S_FAULTS])
        if force_n > force_limit:
            faults |= _FAULT_FORCE_LIMIT
            state[S_SAFE] = 1.0
        if abs(cable_speed_m_s) > speed_limit:
            faults |= _FAULT_SPEED_LIMIT
            state[S_SAFE] = 1.0
        state[S_FAULTS] = faults
    if state[S_SAFE] != 0.0:
        return _safe_output(state)

    if kind == KIND_UNPOWERED:
        state[S_FORCE_REF] = 0.0
        state[S_MODE] = MODE_DISABLED
        state[S_COMMAND] = 0.0
        return MODE_DISABLED, 0.0

    if kind == KIND_DF or kind == KIND_DFF or kind == KIND_IF:
        if params[C_REF_GA] != 0.0:
            f_ref = params[C_ASSIST] * ga_force_n(angle_rad, params[C_GA : C_GA + GA_N_PARAMS])
        elif math.isnan(setpoint):
            f_ref = pretension
        else:
            f_ref = setpoint
        f_ref = _clip(f_ref, pretension, force_limit)
        state[S_FORCE_REF] = f_ref
        error = f_ref - force_n
        if kind == KIND_IF:
            lo = -speed_limit
            if force_n < pretension:
                lo = 0.0
            ff = params[C_KS] * angular_velocity_rad_s
            if force_n < pretension + IF_SLACK_GUARD_N:
                # the force error may not pay out here; the arm-speed term still may
                pi = _pi_output(state, params[C_P], params[C_I], error, 0.0, dt, 0.0, speed_limit)
                u = _clip(pi + ff, lo, speed_limit)
            else:
                u = _pi_output(state, params[C_P], params[C_I], error, ff, dt, lo, speed_limit)
            mode = MODE_SPEED
        else:
            ff = f_ref
            if kind == KIND_DFF:
                ff = friction_feedforward_n(cable_speed_m_s)
                if params[C_DFF_REF] != 0.0:
                    ff += f_ref
            u = _pi_output(state, params[C_P], params[C_I], error, ff, dt, pretension, COMMAND_FORCE_MAX_N)
            mode = MODE_CURRENT
    elif kind == KIND_POSITION:
        state[S_FORCE_REF] = 0.0
        target = angle_rad if math.isnan(setpoint) else setpoint
        rate = 0.0
        if not math.isnan(setpoint) and not math.isnan(state[S_PREV_SETPOINT]):
            rate = (setpoint - state[S_PREV_SETPOINT]) / dt
        state[S_PREV_SETPOINT] = setpoint
        a = dt / (REF_RATE_TAU_S + dt)
        state[S_REF_RATE] += a * (rate - state[S_REF_RATE])
        lo = -speed_limit
        if force_n < pretension:
            lo = 0.0
        ff = params[C_KS] * state[S_REF_RATE]
        u = _pi_output(state, params[C_P], params[C_I], target - angle_rad, ff, dt, lo, speed_limit)
        mode = MODE_SPEED
    elif kind == KIND_SPEED:
        state[S_FORCE_REF] = 0.0
        lo = -speed_limit
        if force_n < pretension:
            lo = 0.0
        u = 0.0 if math.isnan(setpoint) else _clip(setpoint, lo, speed_limit)
        mode = MODE_SPEED
    else:  # KIND_OPEN_FORCE
        u = pretension if math.isnan(setpoint) else _clip(setpoint, pretension, force_limit)
        state[S_FORCE_REF] = u
        mode = MODE_CURRENT
    state[S_MODE] = mode
    state[S_COMMAND] = u
    return mode, u


class Controller:
    """A controller with its own memory, for tests and readers; the simulated rig
    calls `controller_step` directly from its kernel."""

    def __init__(self, config: RigConfig):
        self.params = pack_controller(config)
        self.state = new_controller_state()

    def step(
        self, setpoint: float, angle_rad: float, angular_velocity_rad_s: float, force_n: float, cable_speed_m_s: float
    ) -> tuple[int, float]:
        """One control period: (mode, command); see `controller_step`."""
        return controller_step(
            self.params, self.state, float(setpoint), float(angle_rad), float(angular_velocity_rad_s), float(force_n), float(cable_speed_m_s)
        )

    def reset(self) -> None:
        reset_controller(self.state)

    def estop(self) -> None:
        estop_controller(self.state)

    @property
    def force_ref_n(self) -> float:
        return float(self.state[S_FORCE_REF])

    @property
    def integral(self) -> float:
        return float(self.state[S_INTEGRAL])

    @property
    def faults(self) -> Fault:
        return Fault(int(self.state[S_FAULTS]))

    @property
    def in_safe_state(self) -> bool:
        return bool(self.state[S_SAFE])
