"""Reference trajectories of the study: pure functions of a time array.

Every function takes `t_s`, seconds from the start of the segment (any shape),
and returns an array of the same shape. Angles are in degrees (the protocol
files and the participant screen speak degrees), forces in newtons, cable
speeds in m/s. Outside its segment a trajectory holds its end values, so
segments compose with `numpy.where` without special cases.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

# Peak speed of a fifth-order minimum-jerk move is 15/8 of its mean speed.
MIN_JERK_PEAK_FACTOR = 1.875


def min_jerk_duration_s(delta_deg: float, peak_speed_deg_s: float) -> float:
    """Duration of a minimum-jerk move with a given peak speed.

    ``T = 1.875 |delta| / v_peak`` (Flash & Hogan 1985: the polynomial's speed
    peaks at mid-move at 15/8 of the mean speed ``|delta| / T``).
    """
    if peak_speed_deg_s <= 0:
        raise ValueError(f"peak_speed_deg_s must be positive (got {peak_speed_deg_s})")
    return MIN_JERK_PEAK_FACTOR * abs(delta_deg) / peak_speed_deg_s


def min_jerk_deg(t_s: ArrayLike, start_deg: float, end_deg: float, duration_s: float) -> NDArray[np.float64]:
    """Fifth-order minimum-jerk move from `start_deg` to `end_deg` in `duration_s`.

    ``theta(t) = theta0 + (theta1 - theta0) (10 tau^3 - 15 tau^4 + 6 tau^5)``,
    ``tau = clip(t / T, 0, 1)`` (Flash & Hogan 1985). Velocity and acceleration
    are zero at both ends; before the move it holds `start_deg`, after it `end_deg`.
    A zero duration is a hold at `end_deg` from t = 0.
    """
    t = np.asarray(t_s, dtype=np.float64)
    if duration_s <= 0:
        return np.where(t < 0, start_deg, end_deg).astype(np.float64)
    tau = np.clip(t / duration_s, 0.0, 1.0)
    moving = start_deg + (end_deg - start_deg) * tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
    # Snap the last 1e-12 of the move to the exact end (the polynomial is within 1e-35 of it there),
    # so the end holds exactly despite rounding in start + delta and in t - offset.
    return np.where(tau >= 1.0 - 1e-12, float(end_deg), moving)


def hold(t_s: ArrayLike, value: float) -> NDArray[np.float64]:
    """A constant reference: ``x(t) = value`` (deg, N or m/s, as given)."""
    return np.full(np.shape(t_s), float(value), dtype=np.float64)


def out_and_back_duration_s(start_deg: float, target_deg: float, peak_speed_deg_s: float, hold_s: float) -> float:
    """Duration of `out_and_back_deg`: ``2 hold + 2 T``, ``T = 1.875 |target - start| / v_peak``."""
    return 2.0 * hold_s + 2.0 * min_jerk_duration_s(target_deg - start_deg, peak_speed_deg_s)


def out_and_back_deg(
    t_s: ArrayLike, start_deg: float, target_deg: float, peak_speed_deg_s: float, hold_s: float
) -> NDArray[np.float64]:
    """One minimum-jerk task trial: hold, move to the target, hold, move back.

    Segments: ``[0, h)`` hold at start; ``[h, h+T)`` minimum-jerk move to the
    target; ``[h+T, 2h+T)`` hold at the target; ``[2h+T, 2h+2T]`` move back,
    with ``T = 1.875 |target - start| / v_peak`` so both moves peak at `peak_speed_deg_s`.
    """
    t = np.asarray(t_s, dtype=np.float64)
    move_s = min_jerk_duration_s(target_deg - start_deg, peak_speed_deg_s)
    up = min_jerk_deg(t - hold_s, start_deg, target_deg, move_s)
    down = min_jerk_deg(t - (2.0 * hold_s + move_s), target_deg, start_deg, move_s)
    return np.where(t < hold_s + move_s, up, down)


def sine_deg(t_s: ArrayLike, offset_deg: float, amplitude_deg: float, frequency_hz: float) -> NDArray[np.float64]:
    """Sine tracking task: ``theta(t) = offset + A sin(2 pi f t)`` (study: 50 + 40 sin(2 pi f t) deg)."""
    t = np.asarray(t_s, dtype=np.float64)
    return offset_deg + amplitude_deg * np.sin(2.0 * np.pi * frequency_hz * t)


def whole_cycles_duration_s(duration_s: float, frequency_hz: float) -> float:
    """`duration_s` rounded up to a whole number of periods: ``ceil(D f) / f``.

    A sine that lasts whole cycles ends where it began, so the next frequency of
    a sweep starts without a jump.
    """
    cycles = max(1, int(np.ceil(duration_s * frequency_hz - 1e-9)))
    return cycles / frequency_hz


def sine_sweep_deg(
    t_s: ArrayLike, offset_deg: float, amplitude_deg: float, frequencies_hz: ArrayLike, durations_s: ArrayLike
) -> NDArray[np.float64]:
    """A frequency sweep: one `sine_deg` segment per frequency, each restarting at phase 0.

    Segment k runs from ``sum(D[:k])`` for ``D[k]`` seconds; with whole-cycle
    durations (see `whole_cycles_duration_s`) the sweep is continuous. After the
    last segment it holds `offset_deg`.
    """
    t = np.asarray(t_s, dtype=np.float64)
    f = np.asarray(frequencies_hz, dtype=np.float64)
    d = np.asarray(durations_s, dtype=np.float64)
    starts = np.concatenate([[0.0], np.cumsum(d)])
    k = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(f) - 1)
    local = t - starts[k]
    inside = (t >= 0) & (t < starts[-1])
    return np.where(inside, offset_deg + amplitude_deg * np.sin(2.0 * np.pi * f[k] * local), offset_deg)


def step_force_n(t_s: ArrayLike, amplitude_n: float, hold_s: float, pretension_n: float) -> NDArray[np.float64]:
    """One bench step: ``F(t) = amplitude`` for ``0 <= t < hold``, else the pretension."""
    t = np.asarray(t_s, dtype=np.float64)
    return np.where((t >= 0) & (t < hold_s), amplitude_n, pretension_n).astype(np.float64)


def step_train_force_n(
    t_s: ArrayLike, amplitudes_n: ArrayLike, hold_s: float, rest_s: float, pretension_n: float
) -> NDArray[np.float64]:
    """A train of steps: step k holds ``amplitudes[k]`` during ``[k P, k P + hold)``, ``P = hold + rest``,
    and rests at the pretension in between (study: 15..150 N, 4 s hold, 4 s at 5 N)."""
    t = np.asarray(t_s, dtype=np.float64)
    a = np.asarray(amplitudes_n, dtype=np.float64)
    period_s = hold_s + rest_s
    k = np.floor(t / period_s).astype(np.int64)
    inside = (k >= 0) & (k < len(a))
    local = t - np.clip(k, 0, None) * period_s
    level = a[np.clip(k, 0, len(a) - 1)]
    return np.where(inside & (local < hold_s), level, pretension_n).astype(np.float64)


def ramp_duration_s(peak_n: float, rate_n_s: float, lead_s: float, hold_s: float, rest_s: float) -> float:
    """Duration of `ramp_force_n`: ``lead + peak / rate + hold + rest``."""
    return lead_s + peak_n / rate_n_s + hold_s + rest_s


def ramp_force_n(
    t_s: ArrayLike, peak_n: float, rate_n_s: float, lead_s: float, hold_s: float, pretension_n: float
) -> NDArray[np.float64]:
    """Bench ramp: ``F(t) = clip(rate (t - lead), pretension, peak)`` until ``lead + peak/rate + hold``,
    then back to the pretension (study: 0 to 150 N in 3 s, 50 N/s; the rig's floor is the pretension)."""
    t = np.asarray(t_s, dtype=np.float64)
    end_s = lead_s + peak_n / rate_n_s + hold_s
    rising = np.clip(rate_n_s * (t - lead_s), pretension_n, peak_n)
    return np.where(t < end_s, rising, pretension_n)


def raised_sine_force_n(t_s: ArrayLike, peak_n: float, frequency_hz: float) -> NDArray[np.float64]:
    """Bench sine: ``F(t) = F0/2 (sin(2 pi f t - pi/2) + 1)``: from 0 N up to `peak_n` = F0 and back, smooth at t = 0."""
    t = np.asarray(t_s, dtype=np.float64)
    return 0.5 * peak_n * (np.sin(2.0 * np.pi * frequency_hz * t - 0.5 * np.pi) + 1.0)


def calibration_sweep_deg(
    t_s: ArrayLike, low_deg: float, high_deg: float, sweep_s: float, cycles: int
) -> NDArray[np.float64]:
    """G/A calibration sweep for the position controller: `cycles` times up and down.

    Cycle k spans ``[2 k S, 2 (k+1) S)``: a minimum-jerk move from `low_deg` to
    `high_deg` in ``S = sweep_s`` seconds, then back (study: 10 -> 90 -> 10 deg,
    5 s each way, three times, the first cycle not analysed). Holds `low_deg` outside.
    """
    t = np.asarray(t_s, dtype=np.float64)
    period_s = 2.0 * sweep_s
    local = np.where((t >= 0) & (t < cycles * period_s), np.mod(t, period_s), 0.0)
    up = min_jerk_deg(local, low_deg, high_deg, sweep_s)
    down = min_jerk_deg(local - sweep_s, high_deg, low_deg, sweep_s)
    return np.where(local < sweep_s, up, down)


def friction_speeds_m_s(slowest_m_s: float, fastest_m_s: float, count: int) -> NDArray[np.float64]:
    """Log-spaced pulling speeds: ``v_k = v_min (v_max / v_min)^(k / (n-1))`` (study: 27 speeds, 0.0012-0.22 m/s)."""
    return np.geomspace(slowest_m_s, fastest_m_s, count)


def friction_pull_s(speed_m_s: float, distance_m: float, min_pull_s: float) -> float:
    """Duration of a constant-speed pull: ``max(d / v, t_min)``.

    A short fixed distance keeps the slow pulls from taking minutes each; the
    floor gives the fast pulls time to settle past the speed loop's transient.
    """
    return max(distance_m / speed_m_s, min_pull_s)


def friction_speed_profile_m_s(
    t_s: ArrayLike, speed_m_s: float, pull_s: float, return_speed_m_s: float, pause_s: float
) -> NDArray[np.float64]:
    """Cable-speed setpoint for one friction pull: ``+v`` for the pull, ``-v_r`` until the
    pulled length ``v t_pull`` is paid back out, then zero for `pause_s` (positive = pulling)."""
    t = np.asarray(t_s, dtype=np.float64)
    return_s = speed_m_s * pull_s / return_speed_m_s
    out = np.where((t >= 0) & (t < pull_s), speed_m_s, 0.0)
    return np.where((t >= pull_s) & (t < pull_s + return_s), -return_speed_m_s, out).astype(np.float64)


def breakaway_force_n(
    t_s: ArrayLike, pretension_n: float, rate_n_s: float, peak_n: float
) -> NDArray[np.float64]:
    """Open-loop force ramp for static friction: ``F(t) = pretension + rate t`` up to `peak_n`,
    then the pretension again; the break-away force is read where the cable starts to move."""
    t = np.asarray(t_s, dtype=np.float64)
    ramp_s = (peak_n - pretension_n) / rate_n_s
    return np.where((t >= 0) & (t < ramp_s), pretension_n + rate_n_s * np.clip(t, 0, None), pretension_n)
