"""Sensor models of the rig: IMU (elevation), load cell (cable force), motor encoder (cable speed).

Each sensor is a float64 parameter vector (`pack_*`), a float64 state vector
(`new_*_state`) and an njit step function called by the sim kernel at the
plant/control rate with the true physical quantity.  Random numbers enter as
`noise`, a row of at least `*_NOISE_PER_CALL` fresh standard-normal draws per
call, pre-drawn by the caller from its numpy Generator; per-run draws (biases,
scale errors) are made by `pack_*` from the same Generator.  Nothing here
touches numba's global RNG, so runs repeat bit for bit.

IMU (on the upper-arm cuff, orientation filter output)
------------------------------------------------------
Samples at t_m = t_first + m / rate_hz; a sample is taken from the true state
at the first call with t >= t_m (call at the plant rate so that is close to
t_m) and released delay_s after that call (the output holds the latest released
sample: zero-order hold).

    angle_meas = (1 + scale_error) theta(t_m) + b(t_m) + sigma_w w_m
    rate_meas  = omega(t_m) + rate_bias + sigma_wr w'_m
    b(t_{m+1}) = a b(t_m) + sigma_b sqrt(1 - a^2) n_m,   a = exp(-1 / (rate_hz tau_b))

The study reports about 5 deg RMS against motion capture; it does not give the
split, so it is modelled (estimate) as a slowly varying bias b (Ornstein-
Uhlenbeck: orientation-filter drift plus the cuff sliding on soft tissue),
a per-run scale error (soft-tissue artefact grows with elevation), and small
white noise:  sqrt(sigma_b^2 + (scale_sd * ~55 deg)^2 + sigma_w^2)
= sqrt(4.0^2 + 2.8^2 + 0.3^2) ~ 4.9 deg RMS over a 10-90 deg task (measured
over 100 simulated 60 s sessions: 4.9 deg; per session 2.9-6.6 deg, 10th-90th
percentile; tests/sim/test_sensors.py).
Noise row: noise[0] bias step, noise[1] angle white noise, noise[2] rate white
noise, used only at sample instants.

| parameter | value | unit | source |
| --- | --- | --- | --- |
| rate_hz | 200 | Hz | study |
| delay_s | 0.005 | s | study ("about 5 ms") |
| bias_sd_deg (sigma_b) | 4.0 | deg | estimate (split of the study's 5 deg RMS) |
| bias_tau_s (tau_b) | 30 | s | estimate |
| scale_sd (per run) | 0.05 | - | estimate |
| white_sd_deg (sigma_w) | 0.3 | deg | estimate (typical MEMS fusion output jitter) |
| rate_bias_sd_deg_s (per run) | 0.5 | deg/s | estimate (gyro bias after calibration) |
| rate_white_sd_deg_s | 1.0 | deg/s | estimate (gyro noise at 200 Hz incl. vibration) |

Load cell (445 N = 100 lbf range, in series at the end effector)
-----------------------------------------------------------------
    y_k   = y_{k-1} + (1 - exp(-2 pi f_c dt)) (F_true - y_{k-1})   (amplifier bandwidth)
    F_meas = q * round((clip(y_k + offset + sigma_f n_k, -range, range)) / q),
    q = 2 range / 2^bits

| parameter | value | unit | source |
| --- | --- | --- | --- |
| range_n | 445 | N | study |
| adc_bits | 16 | bit | estimate (the K66F's 16-bit ADC on the amplifier output; q = 0.0136 N) |
| noise_sd_n (sigma_f) | 0.2 | N | estimate |
| bandwidth_hz (f_c) | 500 | Hz | estimate (load-cell amplifier) |
| offset_sd_n (per run, residual after taring) | 0.3 | N | estimate |

Noise row: noise[0] white noise.  A 24-bit amplifier/ADC (q = 53 uN) is
`pack_load_cell(adc_bits=24)`; either way the 0.2 N noise dominates the step.

Motor encoder (cable speed)
---------------------------
    counts = floor(x_cable / (2 pi r / (cpr N))),   cpr = 4 lines (quadrature)
    v_cable = (counts_k - counts_{k-1}) * (2 pi r / (cpr N)) / T_ctrl
    motor speed (rpm) = v_cable / r * N * 60 / (2 pi)
updated once per control period T_ctrl (differencing over it), held between.
Resolution: 2 pi 0.017 / (4096 * 26) = 1.00 um per count, 1.00 mm/s per count at 1 kHz.

| parameter | value | unit | source |
| --- | --- | --- | --- |
| lines_per_rev | 1024 | 1/rev | estimate (maxon ENC 16 EASY-class encoder) |
| quadrature | 4 | - | standard |
| gear_ratio (N) | 26 | - | study (GP42 26:1) |
| spool_radius_m (r) | 0.017 | m | study (34 mm spool) |
| control_period_s (T_ctrl) | 0.001 | s | study (1 kHz controller) |
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

# ---- IMU -------------------------------------------------------------------
IMU_NOISE_PER_CALL = 3  # bias step, angle white noise, rate white noise
I_RATE_HZ = 0
I_DELAY_S = 1
I_BIAS_SD_RAD = 2
I_BIAS_TAU_S = 3
I_SCALE_ERROR = 4
I_WHITE_SD_RAD = 5
I_RATE_BIAS_RAD_S = 6
I_RATE_WHITE_SD_RAD_S = 7
I_BIAS0_RAD = 8
N_IMU_PARAMS = 9

IS_STARTED = 0
IS_T_FIRST = 1
IS_SAMPLE_INDEX = 2  # index m of the next sample instant t_first + m / rate_hz
IS_BIAS_RAD = 3
IS_OUT_ANGLE = 4
IS_OUT_RATE = 5
IS_N_RELEASED = 6  # samples released so far (the IMU's sequence counter)
IS_QUEUE_N = 7
IS_BIAS_POLE = 8
IS_BIAS_GAIN = 9
IS_NEXT_EVENT_T = 10  # earliest time anything changes (next sample or release)
IS_QUEUE = 11  # IMU_QUEUE_LEN entries of (release_t, angle, rate)
IMU_QUEUE_LEN = 8
N_IMU_STATE = IS_QUEUE + 3 * IMU_QUEUE_LEN


def pack_imu(
    rng: np.random.Generator | None,
    *,
    rate_hz: float = 200.0,
    delay_s: float = 0.005,
    bias_sd_deg: float = 4.0,
    bias_tau_s: float = 30.0,
    scale_sd: float = 0.05,
    white_sd_deg: float = 0.3,
    rate_bias_sd_deg_s: float = 0.5,
    rate_white_sd_deg_s: float = 1.0,
) -> np.ndarray:
    """IMU parameters; per-run scale error, initial bias and gyro bias drawn from rng
    (rng None: an ideal-calibration IMU with zero per-run errors)."""
    if not (0.0 < rate_hz <= 10000.0):
        raise ValueError(f"rate_hz = {rate_hz!r}: accepted 0 to 10000 Hz")
    if not (0.0 <= delay_s <= 0.5):
        raise ValueError(f"delay_s = {delay_s!r}: accepted 0 to 0.5 s")
    if delay_s * rate_hz > IMU_QUEUE_LEN - 2:
        raise ValueError(f"delay_s = {delay_s!r}: at most {(IMU_QUEUE_LEN - 2) / rate_hz:g} s at {rate_hz:g} Hz")
    p = np.zeros(N_IMU_PARAMS)
    p[I_RATE_HZ] = rate_hz
    p[I_DELAY_S] = delay_s
    p[I_BIAS_SD_RAD] = math.radians(bias_sd_deg)
    p[I_BIAS_TAU_S] = bias_tau_s
    p[I_WHITE_SD_RAD] = math.radians(white_sd_deg)
    p[I_RATE_WHITE_SD_RAD_S] = math.radians(rate_white_sd_deg_s)
    if rng is not None:
        z = rng.standard_normal(3)
        p[I_SCALE_ERROR] = scale_sd * z[0]
        p[I_BIAS0_RAD] = math.radians(bias_sd_deg) * z[1]
        p[I_RATE_BIAS_RAD_S] = math.radians(rate_bias_sd_deg_s) * z[2]
    return p


def new_imu_state() -> np.ndarray:
    """Fresh IMU state; the first sample is taken at the first call."""
    return np.zeros(N_IMU_STATE)


@njit(cache=True, inline="always")
def imu_step(imu_params: np.ndarray, imu_state: np.ndarray, t_s: float, angle_rad: float,
             angular_velocity_rad_s: float, noise: np.ndarray) -> tuple[float, float]:
    """Advance the IMU to t_s given the true elevation and rate; return the latest
    released (measured angle_rad, angular_velocity_rad_s).  Before the first release
    it returns the first sample without delay (a powered-up IMU has an output)."""
    p = imu_params
    st = imu_state
    # Fast path: nothing to sample and nothing due (most plant-rate calls).
    if st[IS_STARTED] != 0.0 and t_s < st[IS_NEXT_EVENT_T]:
        return st[IS_OUT_ANGLE], st[IS_OUT_RATE]
    period = 1.0 / p[I_RATE_HZ]
    if st[IS_STARTED] == 0.0:
        st[IS_STARTED] = 1.0
        st[IS_NEXT_EVENT_T] = t_s
        st[IS_T_FIRST] = t_s
        st[IS_SAMPLE_INDEX] = 0.0
        st[IS_BIAS_RAD] = p[I_BIAS0_RAD]
        st[IS_QUEUE_N] = 0.0
        st[IS_N_RELEASED] = 0.0
        st[IS_OUT_ANGLE] = (1.0 + p[I_SCALE_ERROR]) * angle_rad + p[I_BIAS0_RAD]
        st[IS_OUT_RATE] = angular_velocity_rad_s + p[I_RATE_BIAS_RAD_S]
        tau_b = p[I_BIAS_TAU_S]
        a = math.exp(-period / tau_b) if tau_b > 0.0 else 0.0
        st[IS_BIAS_POLE] = a
        st[IS_BIAS_GAIN] = p[I_BIAS_SD_RAD] * math.sqrt(1.0 - a * a)
    # Sample instants on an integer grid (no accumulated rounding); 1 ns tolerance
    # for callers whose clock is k * dt in floating point.
    next_sample_t = st[IS_T_FIRST] + st[IS_SAMPLE_INDEX] * period - 1e-9
    if t_s >= next_sample_t:
        st[IS_BIAS_RAD] = st[IS_BIAS_POLE] * st[IS_BIAS_RAD] + st[IS_BIAS_GAIN] * noise[0]
        meas_angle = (1.0 + p[I_SCALE_ERROR]) * angle_rad + st[IS_BIAS_RAD] + p[I_WHITE_SD_RAD] * noise[1]
        meas_rate = angular_velocity_rad_s + p[I_RATE_BIAS_RAD_S] + p[I_RATE_WHITE_SD_RAD_S] * noise[2]
        n = int(st[IS_QUEUE_N])
        if n < IMU_QUEUE_LEN:
            k = IS_QUEUE + 3 * n
            st[k] = t_s + p[I_DELAY_S]  # measured now, available delay_s later
            st[k + 1] = meas_angle
            st[k + 2] = meas_rate
            st[IS_QUEUE_N] = n + 1
        m = st[IS_SAMPLE_INDEX] + 1.0
        m_now = math.floor((t_s - st[IS_T_FIRST]) / period + 1e-9) + 1.0
        st[IS_SAMPLE_INDEX] = max(m, m_now)  # called slower than the IMU rate: skip missed instants
    # Release every queued sample that is due (the queue is in time order).
    n = int(st[IS_QUEUE_N])
    released = 0
    while released < n and st[IS_QUEUE + 3 * released] <= t_s + 1e-9:
        st[IS_OUT_ANGLE] = st[IS_QUEUE + 3 * released + 1]
        st[IS_OUT_RATE] = st[IS_QUEUE + 3 * released + 2]
        released += 1
    if released > 0:
        for j in range(3 * released, 3 * n):
            st[IS_QUEUE + j - 3 * released] = st[IS_QUEUE + j]
        st[IS_QUEUE_N] = n - released
        st[IS_N_RELEASED] += released
    next_event = st[IS_T_FIRST] + st[IS_SAMPLE_INDEX] * period - 1e-9
    if st[IS_QUEUE_N] > 0.0 and st[IS_QUEUE] - 1e-9 < next_event:
        next_event = st[IS_QUEUE] - 1e-9
    st[IS_NEXT_EVENT_T] = next_event
    return st[IS_OUT_ANGLE], st[IS_OUT_RATE]


# ---- load cell -------------------------------------------------------------
LOAD_CELL_NOISE_PER_CALL = 1
L_RANGE_N = 0
L_QUANTUM_N = 1
L_NOISE_SD_N = 2
L_BANDWIDTH_HZ = 3
L_OFFSET_N = 4
N_LOAD_CELL_PARAMS = 5

LS_STARTED = 0
LS_T_LAST = 1
LS_FILTERED_N = 2
LS_DT_CACHED = 3
LS_GAIN = 4
N_LOAD_CELL_STATE = 5


def pack_load_cell(
    rng: np.random.Generator | None,
    *,
    range_n: float = 445.0,
    adc_bits: int = 16,
    noise_sd_n: float = 0.2,
    bandwidth_hz: float = 500.0,
    offset_sd_n: float = 0.3,
) -> np.ndarray:
    """Load-cell parameters; the per-run zero offset is drawn from rng (None: 0)."""
    if not (range_n > 0.0):
        raise ValueError(f"range_n = {range_n!r}: accepted a positive number of N")
    if not (isinstance(adc_bits, int) and 8 <= adc_bits <= 32):
        raise ValueError(f"adc_bits = {adc_bits!r}: accepted an integer 8 to 32")
    if not (bandwidth_hz > 0.0):
        raise ValueError(f"bandwidth_hz = {bandwidth_hz!r}: accepted a positive number of Hz")
    p = np.zeros(N_LOAD_CELL_PARAMS)
    p[L_RANGE_N] = range_n
    p[L_QUANTUM_N] = 2.0 * range_n / 2.0**adc_bits
    p[L_NOISE_SD_N] = noise_sd_n
    p[L_BANDWIDTH_HZ] = bandwidth_hz
    if rng is not None:
        p[L_OFFSET_N] = offset_sd_n * float(rng.standard_normal())
    return p


def new_load_cell_state() -> np.ndarray:
    return np.zeros(N_LOAD_CELL_STATE)


@njit(cache=True, inline="always")
def load_cell_step(lc_params: np.ndarray, lc_state: np.ndarray, t_s: float, force_n: float,
                   noise: np.ndarray) -> float:
    """Measured cable force (N) at t_s given the true tension force_n: amplifier
    low-pass, offset, white noise, clipping to +-range, ADC quantisation."""
    p = lc_params
    st = lc_state
    if st[LS_STARTED] == 0.0:
        st[LS_STARTED] = 1.0
        st[LS_FILTERED_N] = force_n
        st[LS_T_LAST] = t_s
    dt = t_s - st[LS_T_LAST]
    if dt > 0.0:
        if abs(dt - st[LS_DT_CACHED]) > 1e-9:  # steady call rate; k * dt clocks jitter in the last bits
            st[LS_DT_CACHED] = dt
            st[LS_GAIN] = 1.0 - math.exp(-2.0 * math.pi * p[L_BANDWIDTH_HZ] * dt)
        st[LS_FILTERED_N] += st[LS_GAIN] * (force_n - st[LS_FILTERED_N])
    st[LS_T_LAST] = t_s
    y = st[LS_FILTERED_N] + p[L_OFFSET_N] + p[L_NOISE_SD_N] * noise[0]
    r = p[L_RANGE_N]
    if y > r:
        y = r
    elif y < -r:
        y = -r
    q = p[L_QUANTUM_N]
    return q * math.floor(y / q + 0.5)


# ---- motor encoder ---------------------------------------------------------
E_M_PER_COUNT = 0
E_CONTROL_PERIOD_S = 1
E_SPOOL_RADIUS_M = 2
E_GEAR_RATIO = 3
N_ENCODER_PARAMS = 4

ES_STARTED = 0
ES_T_LAST = 1
ES_COUNT_LAST = 2
ES_SPEED_M_S = 3
ES_MOTOR_RPM = 4
N_ENCODER_STATE = 5


def pack_encoder(
    *,
    lines_per_rev: int = 1024,
    quadrature: int = 4,
    gear_ratio: float = 26.0,
    spool_radius_m: float = 0.017,
    control_period_s: float = 0.001,
) -> np.ndarray:
    """Encoder parameters (no randomness: counts are exact)."""
    if not (isinstance(lines_per_rev, int) and lines_per_rev > 0):
        raise ValueError(f"lines_per_rev = {lines_per_rev!r}: accepted a positive integer")
    if quadrature not in (1, 2, 4):
        raise ValueError(f"quadrature = {quadrature!r}: accepted 1, 2 or 4")
    if not (gear_ratio > 0.0 and spool_radius_m > 0.0 and control_period_s > 0.0):
        raise ValueError("gear_ratio, spool_radius_m, control_period_s: accepted positive numbers "
                         f"(got {gear_ratio!r}, {spool_radius_m!r}, {control_period_s!r})")
    p = np.zeros(N_ENCODER_PARAMS)
    p[E_M_PER_COUNT] = 2.0 * math.pi * spool_radius_m / (lines_per_rev * quadrature * gear_ratio)
    p[E_CONTROL_PERIOD_S] = control_period_s
    p[E_SPOOL_RADIUS_M] = spool_radius_m
    p[E_GEAR_RATIO] = gear_ratio
    return p


def new_encoder_state() -> np.ndarray:
    return np.zeros(N_ENCODER_STATE)


@njit(cache=True, inline="always")
def encoder_step(enc_params: np.ndarray, enc_state: np.ndarray, t_s: float,
                 cable_position_m: float) -> tuple[float, float]:
    """Cable speed (m/s, + = pulling) and motor speed (rpm) from the encoder count of
    the spool surface position cable_position_m (+ = pulled in), differenced over the
    control period; held between control ticks."""
    p = enc_params
    st = enc_state
    if st[ES_STARTED] == 0.0:
        st[ES_STARTED] = 1.0
        st[ES_T_LAST] = t_s
        st[ES_COUNT_LAST] = math.floor(cable_position_m / p[E_M_PER_COUNT])
        return 0.0, 0.0
    elapsed = t_s - st[ES_T_LAST]
    period = p[E_CONTROL_PERIOD_S]
    if elapsed >= period * (1.0 - 1e-6):
        count = math.floor(cable_position_m / p[E_M_PER_COUNT])
        # Divide by whole nominal periods (the firmware knows its period, not a measured one).
        speed = (count - st[ES_COUNT_LAST]) * p[E_M_PER_COUNT] / (period * round(elapsed / period))
        st[ES_SPEED_M_S] = speed
        st[ES_MOTOR_RPM] = speed / p[E_SPOOL_RADIUS_M] * p[E_GEAR_RATIO] * 60.0 / (2.0 * math.pi)
        st[ES_COUNT_LAST] = count
        st[ES_T_LAST] = t_s
    return st[ES_SPEED_M_S], st[ES_MOTOR_RPM]
