"""Properties of the reference trajectories."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from protocols import trajectories as tj

angles = st.floats(0.0, 180.0, allow_nan=False)
speeds = st.floats(5.0, 300.0, allow_nan=False)


def _speed(f, t: np.ndarray, h: float) -> np.ndarray:
    return (f(t + h) - f(t - h)) / (2 * h)


def _accel(f, t: np.ndarray, h: float) -> np.ndarray:
    return (f(t + h) - 2 * f(t) + f(t - h)) / h**2


@settings(max_examples=60, deadline=None)
@given(start=angles, end=angles, peak=speeds)
def test_min_jerk_peak_speed_endpoints_and_rest_at_both_ends(start: float, end: float, peak: float) -> None:
    delta = end - start
    if abs(delta) < 1.0:
        return
    duration = tj.min_jerk_duration_s(delta, peak)
    assert duration == 1.875 * abs(delta) / peak

    def f(t):
        return tj.min_jerk_deg(t, start, end, duration)

    t = np.linspace(0.0, duration, 4001)
    h = duration * 1e-5
    measured_peak = np.max(np.abs(_speed(f, t, h)))
    assert abs(measured_peak - peak) <= 1e-3 * peak
    assert f(np.array([0.0]))[0] == start
    assert f(np.array([duration]))[0] == end
    assert f(np.array([-1.0, duration + 1.0])).tolist() == [start, end]
    ends = np.array([0.0, duration])
    h_end = duration * 1e-4
    assert np.all(np.abs(_speed(f, ends, h_end)) < 1e-6 * peak)
    # acceleration at the ends: one-sided, inside the move (the hold outside is flat anyway)
    inside = np.array([h_end, duration - h_end])
    accel_scale = peak / duration
    assert np.all(np.abs(_accel(f, inside, h_end)) < 1e-2 * accel_scale)


@settings(max_examples=30, deadline=None)
@given(start=st.floats(0, 20), target=st.floats(30, 150), peak=speeds, hold=st.floats(0, 3))
def test_out_and_back_reaches_target_and_returns(start: float, target: float, peak: float, hold: float) -> None:
    duration = tj.out_and_back_duration_s(start, target, peak, hold)
    move = tj.min_jerk_duration_s(target - start, peak)
    assert np.isclose(duration, 2 * hold + 2 * move)
    t = np.linspace(0, duration, 20001)
    theta = tj.out_and_back_deg(t, start, target, peak, hold)
    assert theta[0] == start and theta[-1] == start
    assert np.isclose(theta.max(), target)
    v = np.gradient(theta, t)
    assert abs(np.abs(v).max() - peak) < 5e-3 * peak  # both moves at the same peak speed


@settings(max_examples=40, deadline=None)
@given(offset=st.floats(20, 100), amplitude=st.floats(1, 60), f=st.floats(0.05, 2.5))
def test_sine_has_its_amplitude_offset_and_frequency(offset: float, amplitude: float, f: float) -> None:
    cycles = 5
    n = 4000
    t = np.arange(n) * (cycles / f) / n
    theta = tj.sine_deg(t, offset, amplitude, f)
    spectrum = np.fft.rfft(theta) / n
    assert np.isclose(spectrum[0].real, offset, atol=1e-9 * offset)
    assert np.argmax(np.abs(spectrum[1:])) + 1 == cycles  # all energy at the driving frequency
    assert np.isclose(2 * np.abs(spectrum[cycles]), amplitude, rtol=1e-9)
    assert tj.sine_deg(np.array([0.0]), offset, amplitude, f)[0] == offset  # starts at the offset


def test_whole_cycles_duration_rounds_up() -> None:
    assert tj.whole_cycles_duration_s(57.9, 0.1) == 60.0
    assert np.isclose(tj.whole_cycles_duration_s(20.0, 1.0), 20.0)
    assert np.isclose(tj.whole_cycles_duration_s(1.0, 0.05), 20.0)  # at least one cycle


def test_sine_sweep_is_continuous_over_whole_cycles() -> None:
    freqs = [0.5, 1.0, 2.0]
    durations = [tj.whole_cycles_duration_s(3.3, f) for f in freqs]
    t = np.linspace(0, sum(durations), 200001)
    theta = tj.sine_sweep_deg(t, 50, 40, freqs, durations)
    assert np.max(np.abs(np.diff(theta))) < 0.1  # no jumps at the frequency changes
    assert np.isclose(theta[-1], 50)


def test_raised_sine_spans_zero_to_peak_and_starts_flat() -> None:
    f, peak = 0.5, 150.0
    t = np.linspace(0, 4 / f, 8001)
    force = tj.raised_sine_force_n(t, peak, f)
    assert np.isclose(force.min(), 0.0, atol=1e-9) and np.isclose(force.max(), peak)
    assert np.isclose(force[0], 0.0, atol=1e-12)
    assert np.isclose(tj.raised_sine_force_n(np.array([0.5 / f]), peak, f)[0], peak)
    assert abs(np.gradient(force, t)[0]) < 1.0  # smooth start: slope ~ 0


def test_step_train_levels_and_rests_at_pretension() -> None:
    amps = np.arange(15, 151, 15)
    t = np.arange(0, 80, 0.01)
    f = tj.step_train_force_n(t, amps, hold_s=4, rest_s=4, pretension_n=5)
    for k, a in enumerate(amps):
        assert np.all(f[(t >= 8 * k) & (t < 8 * k + 4)] == a)
        assert np.all(f[(t >= 8 * k + 4) & (t < 8 * k + 8)] == 5)
    single = tj.step_force_n(np.array([0.0, 3.99, 4.0, 7.0]), 60, 4, 5)
    assert single.tolist() == [60, 60, 5, 5]


def test_ramp_slope_peak_and_floor() -> None:
    t = np.arange(0, 9, 0.001)
    f = tj.ramp_force_n(t, peak_n=150, rate_n_s=50, lead_s=1, hold_s=1, pretension_n=5)
    rising = (t > 1.2) & (t < 3.9)
    assert np.allclose(np.gradient(f[rising], t[rising]), 50.0)
    assert np.isclose(f[np.searchsorted(t, 4.0)], 150.0)
    assert f.min() == 5.0 and f[-1] == 5.0
    assert tj.ramp_duration_s(150, 50, 1, 1, 4) == 9.0


def test_calibration_sweep_visits_ends_three_times() -> None:
    t = np.arange(0, 30.0001, 0.01)
    theta = tj.calibration_sweep_deg(t, 10, 90, 5, 3)
    assert theta[0] == 10 and theta[-1] == 10
    for k in range(3):
        assert np.isclose(theta[np.searchsorted(t, 10 * k + 5 - 1e-9)], 90)
        assert np.isclose(theta[np.searchsorted(t, 10 * k + 10 - 1e-9)], 10, atol=1e-9)
    v = np.gradient(theta, t)
    assert np.isclose(v.max(), 1.875 * 80 / 5, rtol=2e-3)
    assert np.all(tj.calibration_sweep_deg(np.array([-1.0, 31.0]), 10, 90, 5, 3) == 10)


def test_friction_speeds_are_log_spaced_between_the_ends() -> None:
    v = tj.friction_speeds_m_s(0.0012, 0.22, 27)
    assert len(v) == 27 and np.isclose(v[0], 0.0012) and np.isclose(v[-1], 0.22)
    ratios = v[1:] / v[:-1]
    assert np.allclose(ratios, ratios[0])


@settings(max_examples=30, deadline=None)
@given(speed=st.floats(0.0012, 0.22), distance=st.floats(0.005, 0.05))
def test_friction_pull_pays_back_what_it_pulled(speed: float, distance: float) -> None:
    pull_s = tj.friction_pull_s(speed, distance, 0.4)
    assert pull_s >= 0.4 and pull_s * speed >= distance - 1e-12
    return_s = speed * pull_s / 0.05
    dt = 1e-4
    t = np.arange(0, pull_s + return_s + 0.5, dt)
    v = tj.friction_speed_profile_m_s(t, speed, pull_s, 0.05, 0.5)
    assert np.isclose(v[0], speed) and v[-1] == 0.0
    assert abs(np.sum(v) * dt) < 2 * max(speed, 0.05) * dt  # net cable travel ~ 0


def test_breakaway_ramp() -> None:
    t = np.array([0.0, 1.0, 3.49, 3.5, 5.0])
    f = tj.breakaway_force_n(t, pretension_n=5, rate_n_s=10, peak_n=40)
    assert np.allclose(f, [5.0, 15.0, 39.9, 5.0, 5.0])
