"""Each metric against a case whose answer is known in closed form, noise-free and noisy."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import optimize

from analysis import metrics as m

RATE_HZ = 200.0


# --- step metrics ---------------------------------------------------------------------------------------------


def first_order_step(t_s: np.ndarray, onset_s: float, tau_s: float, y0: float, y1: float) -> np.ndarray:
    after = np.clip(t_s - onset_s, 0, None)
    return y0 + (y1 - y0) * (1 - np.exp(-after / tau_s))


def second_order_unit(t: np.ndarray | float, zeta: float, wn: float) -> np.ndarray:
    wd = wn * np.sqrt(1 - zeta**2)
    t = np.asarray(t, dtype=float)
    y = 1 - np.exp(-zeta * wn * t) / np.sqrt(1 - zeta**2) * np.sin(wd * t + np.arccos(zeta))
    return np.where(t >= 0, y, 0.0)


@pytest.mark.parametrize("tau_s", [0.02, 0.1, 0.3])
def test_first_order_step_rise_settling_no_overshoot(tau_s: float) -> None:
    t = np.arange(0, 4, 1 / 1000)
    y = first_order_step(t, 0.5, tau_s, 5.0, 95.0)
    s = m.step_metrics(t, y, onset_s=0.5, target=95.0)
    assert s.rise_status == m.OK and s.settling_status == m.OK
    assert s.rise_time_s == pytest.approx(tau_s * np.log(9), rel=1e-3, abs=2e-4)
    assert s.settling_time_s == pytest.approx(tau_s * np.log(1 / m.SETTLING_BAND), rel=1e-3, abs=2e-4)
    assert s.overshoot_pct == pytest.approx(0.0, abs=1e-9)
    assert s.baseline == pytest.approx(5.0)
    assert s.delay_s == pytest.approx(tau_s * np.log(1 / 0.9), rel=1e-3, abs=2e-4)


def test_negative_step_is_measured_the_same_way() -> None:
    t = np.arange(0, 3, 1 / 1000)
    up = m.step_metrics(t, first_order_step(t, 0.5, 0.1, 5, 95), 0.5, 95)
    down = m.step_metrics(t, first_order_step(t, 0.5, 0.1, 95, 5), 0.5, 5)
    assert down.rise_time_s == pytest.approx(up.rise_time_s)
    assert down.settling_time_s == pytest.approx(up.settling_time_s)


@pytest.mark.parametrize("zeta", [0.2, 0.45, 0.7])
def test_second_order_step_matches_closed_form(zeta: float) -> None:
    wn = 2 * np.pi * 3.0
    onset = 0.25
    t = np.arange(0, 5, 1 / 2000)
    y = 10 + 100 * second_order_unit(t - onset, zeta, wn)
    s = m.step_metrics(t, y, onset_s=onset, target=110.0)
    assert s.overshoot_pct == pytest.approx(100 * np.exp(-np.pi * zeta / np.sqrt(1 - zeta**2)), rel=1e-3)
    # rise time: the roots of the closed-form response at 10 % and 90 % (first crossings, before the peak)
    t_peak = np.pi / (wn * np.sqrt(1 - zeta**2))
    t10 = optimize.brentq(lambda x: second_order_unit(x, zeta, wn) - 0.1, 1e-9, t_peak)
    t90 = optimize.brentq(lambda x: second_order_unit(x, zeta, wn) - 0.9, 1e-9, t_peak)
    assert s.rise_time_s == pytest.approx(t90 - t10, abs=1e-4)
    # settling: the last time the closed-form response touches the band edge
    dense = np.linspace(0, 4.7, 200_001)
    out = np.flatnonzero(np.abs(second_order_unit(dense, zeta, wn) - 1) > m.SETTLING_BAND)
    j = out[-1]
    edge = lambda x: abs(second_order_unit(x, zeta, wn) - 1) - m.SETTLING_BAND  # noqa: E731
    t_settle = optimize.brentq(edge, dense[j], dense[j + 1])
    assert s.settling_time_s == pytest.approx(t_settle, abs=1e-3)


def test_step_that_never_reaches_90_pct_says_so() -> None:
    t = np.arange(0, 4, 1 / RATE_HZ)
    y = first_order_step(t, 0.5, 0.1, 5.0, 5.0 + 0.8 * 100)  # settles at 80 % of the commanded step
    s = m.step_metrics(t, y, onset_s=0.5, target=105.0)
    assert s.rise_time_s is None and s.rise_status == m.DID_NOT_REACH_90
    assert s.settling_time_s is None and s.settling_status == m.DID_NOT_SETTLE


def test_step_that_oscillates_to_the_end_did_not_settle() -> None:
    t = np.arange(0, 2, 1 / RATE_HZ)
    y = 100 * second_order_unit(t - 0.1, 0.01, 2 * np.pi * 4)
    s = m.step_metrics(t, y, onset_s=0.1, target=100.0, baseline=0.0)
    assert s.rise_status == m.OK
    assert s.settling_time_s is None and s.settling_status == m.DID_NOT_SETTLE
    assert s.overshoot_pct > 80


def test_step_metrics_with_noise_stay_close() -> None:
    rng = np.random.default_rng(3)
    t = np.arange(0, 4, 1 / RATE_HZ)
    tau = 0.15
    y = first_order_step(t, 0.5, tau, 5.0, 105.0) + rng.normal(0, 0.3, t.size)
    from analysis.signals import lowpass

    s = m.step_metrics(t, lowpass(y, RATE_HZ), onset_s=0.5, target=105.0)
    assert s.rise_time_s == pytest.approx(tau * np.log(9), rel=0.1)
    assert s.settling_time_s == pytest.approx(tau * np.log(20), rel=0.1)


def test_step_without_a_step_is_bad_input() -> None:
    t = np.arange(0, 1, 0.01)
    with pytest.raises(ValueError, match="no step"):
        m.step_metrics(t, np.ones_like(t), 0.5, target=1.0)


# --- sinusoids, delays, bandwidth -----------------------------------------------------------------------------


@pytest.mark.parametrize("f_hz,amp_ratio,phase_deg", [(0.05, 1.0, 0.0), (0.5, 0.7, -30.0), (2.5, 1.3, 45.0), (1.0, 0.5, -170.0)])
def test_gain_phase_of_known_sinusoids(f_hz: float, amp_ratio: float, phase_deg: float) -> None:
    t = np.arange(0, 60, 1 / RATE_HZ)
    ref = 75 * (np.sin(2 * np.pi * f_hz * t - np.pi / 2) + 1)
    meas = 75 * (amp_ratio * np.sin(2 * np.pi * f_hz * t - np.pi / 2 + np.radians(phase_deg)) + 1) + 3.0
    g, p = m.gain_phase(t, ref, meas, f_hz)
    assert g == pytest.approx(amp_ratio, rel=1e-3)
    assert p == pytest.approx(phase_deg, abs=0.05)


def test_gain_phase_with_noise_and_a_partial_last_cycle() -> None:
    rng = np.random.default_rng(7)
    f = 0.35
    t = np.arange(0, 21.3, 1 / RATE_HZ)  # not a whole number of periods
    ref = 40 * np.sin(2 * np.pi * f * t) + 50
    meas = 0.8 * 40 * np.sin(2 * np.pi * f * t - np.radians(20)) + 50 + rng.normal(0, 3, t.size)
    g, p = m.gain_phase(t, ref, meas, f)
    assert g == pytest.approx(0.8, abs=0.01)
    assert p == pytest.approx(-20, abs=1.0)


@pytest.mark.parametrize("delay_s", [0.0, 0.005, 0.12, 0.3])
def test_pure_delay_gives_lag_and_linear_phase(delay_s: float) -> None:
    t = np.arange(0, 40, 1 / RATE_HZ)
    rng = np.random.default_rng(1)
    # a smooth random signal: a sum of sinusoids below 2 Hz
    fs = rng.uniform(0.05, 2.0, 12)
    ph = rng.uniform(0, 2 * np.pi, 12)
    x = lambda tt: np.sum(np.sin(2 * np.pi * fs[:, None] * tt[None, :] + ph[:, None]), axis=0)  # noqa: E731
    ref, meas = x(t), x(t - delay_s)
    assert m.cross_correlation_lag_s(ref, meas, RATE_HZ, max_lag_s=1.0) == pytest.approx(delay_s, abs=1e-3)
    f = 0.4
    g, p = m.gain_phase(t, np.sin(2 * np.pi * f * t), np.sin(2 * np.pi * f * (t - delay_s)), f)
    assert g == pytest.approx(1.0, rel=1e-6)
    assert p == pytest.approx(-360 * f * delay_s, abs=0.01)


def test_lag_with_noise_and_sign() -> None:
    rng = np.random.default_rng(5)
    t = np.arange(0, 30, 1 / RATE_HZ)
    ref = np.sin(2 * np.pi * 0.3 * t) + 0.5 * np.sin(2 * np.pi * 0.7 * t + 1)
    lead = np.sin(2 * np.pi * 0.3 * (t + 0.08)) + 0.5 * np.sin(2 * np.pi * 0.7 * (t + 0.08) + 1)
    lead += rng.normal(0, 0.1, t.size)
    assert m.cross_correlation_lag_s(ref, lead, RATE_HZ, max_lag_s=1.0) == pytest.approx(-0.08, abs=0.01)


def test_first_order_bandwidth_in_closed_form() -> None:
    tau = 0.08
    freqs = np.geomspace(0.05, 10.0, 120)
    ratio = 1 / np.sqrt(1 + (2 * np.pi * freqs * tau) ** 2)
    c = m.gain_crossing(freqs, m.gain_db(ratio), -3.0)
    g0 = 10 * np.log10(1 + (2 * np.pi * 0.05 * tau) ** 2)  # the low-frequency level is the lowest tested point
    expected = np.sqrt(10 ** ((3 + g0) / 10) - 1) / (2 * np.pi * tau)
    assert c.status == m.OK
    assert c.frequency_hz == pytest.approx(expected, rel=2e-3)


def test_bandwidth_from_simulated_sine_trials() -> None:
    """The chain a session uses: gain per frequency from sine responses, then the -3 dB crossing."""
    tau = 0.1
    rng = np.random.default_rng(2)
    freqs = np.round(np.arange(0.1, 4.01, 0.1), 2)
    gains = []
    for f in freqs:
        t = np.arange(0, max(10.0, 5 / f), 1 / RATE_HZ)
        h = 1 / (1 + 2j * np.pi * f * tau)
        ref = np.sin(2 * np.pi * f * t)
        meas = abs(h) * np.sin(2 * np.pi * f * t + np.angle(h)) + rng.normal(0, 0.01, t.size)
        gains.append(m.gain_phase(t, ref, meas, f)[0])
    c = m.gain_crossing(freqs, m.gain_db(np.array(gains)), -3.0)
    assert c.frequency_hz == pytest.approx(np.sqrt(10**0.3 - 1) / (2 * np.pi * tau), rel=0.03)


def test_second_order_resonance_rise_of_3_db() -> None:
    zeta, fn = 0.2, 1.0
    freqs = np.geomspace(0.01, 3, 400)
    r = freqs / fn
    ratio = 1 / np.sqrt((1 - r**2) ** 2 + (2 * zeta * r) ** 2)
    c = m.gain_crossing(freqs, m.gain_db(ratio), +3.0)
    # |H|^2 = 10^0.3  <=>  x^2 + (4 zeta^2 - 2) x + 1 - 10^-0.3 = 0 with x = r^2; the lower root
    b, cc = 4 * zeta**2 - 2, 1 - 10**-0.3
    x = (-b - np.sqrt(b**2 - 4 * cc)) / 2
    assert c.frequency_hz == pytest.approx(fn * np.sqrt(x), rel=2e-3)


def test_bandwidth_not_reached_within_the_tested_range_is_a_result() -> None:
    c = m.gain_crossing([0.05, 0.1, 0.5, 1.0], [0.0, -0.5, -1.0, -2.9], -3.0)
    assert c.frequency_hz is None and c.status == m.NOT_REACHED_IN_RANGE
    c = m.gain_crossing([0.05, 0.1, 0.5, 1.0], [0.0, 1.0, 2.0, 2.5], +3.0)
    assert c.frequency_hz is None and c.status == m.NOT_REACHED_IN_RANGE


# --- errors ---------------------------------------------------------------------------------------------------


def test_rmse_known_values() -> None:
    t = np.arange(0, 10, 1 / RATE_HZ)
    ref = 50 + 40 * np.sin(2 * np.pi * 0.5 * t)
    assert m.rmse(ref, ref + 2.0) == pytest.approx(2.0)
    assert m.rmse(ref, ref + 3 * np.sin(2 * np.pi * 0.5 * t)) == pytest.approx(3 / np.sqrt(2), rel=1e-3)
    with pytest.raises(ValueError, match="shape"):
        m.rmse(ref, ref[:-1])


def test_rmse_by_target_pools_samples_of_each_target() -> None:
    refs = [np.zeros(100), np.zeros(300), np.zeros(100)]
    meas = [np.full(100, 1.0), np.full(300, 3.0), np.full(100, 2.0)]
    out = m.rmse_by_group(refs, meas, [30, 30, 60])
    assert out[30] == pytest.approx(np.sqrt((100 * 1 + 300 * 9) / 400))
    assert out[60] == pytest.approx(2.0)


def test_force_error_parts_add_up_and_are_kept_apart() -> None:
    t = np.arange(0, 10, 1 / RATE_HZ)
    ref = 60 + 40 * np.sin(2 * np.pi * 0.5 * t)
    meas = ref + 10 * np.sin(2 * np.pi * 0.5 * t)  # symmetric error: mean 0, parts +-
    neg, pos = m.normalised_force_error_pct(meas, ref)
    # mean of the positive half-wave of 10 sin / 100, over all samples: 10 / (pi * 100)
    assert pos == pytest.approx(100 * 10 / (np.pi * 100), rel=1e-3)
    assert neg == pytest.approx(-pos, rel=1e-3)
    neg2, pos2 = m.normalised_force_error_pct(ref - 5, ref)
    assert pos2 == 0.0 and neg2 == pytest.approx(-5.0)


# --- SPARC ----------------------------------------------------------------------------------------------------


def minimum_jerk_speed(duration_s: float, rate_hz: float, amplitude: float = 1.0) -> np.ndarray:
    tau = np.arange(0, duration_s + 1e-12, 1 / rate_hz) / duration_s
    return amplitude * (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / duration_s


@pytest.mark.parametrize("rate_hz", [100.0, 200.0])
def test_sparc_of_minimum_jerk_matches_the_published_value(rate_hz: float) -> None:
    assert round(m.sparc(minimum_jerk_speed(1.0, rate_hz), rate_hz), 4) == -1.4058


@settings(max_examples=25, deadline=None)
@given(amplitude=st.floats(0.01, 1000.0), duration_s=st.floats(0.5, 3.0))
def test_sparc_does_not_depend_on_amplitude_or_duration(amplitude: float, duration_s: float) -> None:
    unit = m.sparc(minimum_jerk_speed(duration_s, 200.0), 200.0)
    assert m.sparc(minimum_jerk_speed(duration_s, 200.0, amplitude), 200.0) == pytest.approx(unit, rel=1e-9)
    # duration: equal up to where the 0.05 threshold falls on the discrete, zero-padded frequency grid
    assert unit == pytest.approx(-1.4058, abs=0.02)


def test_sparc_falls_for_a_jerky_movement() -> None:
    smooth = minimum_jerk_speed(1.0, 200.0)
    two_submoves = np.concatenate([smooth, smooth])
    assert m.sparc(two_submoves, 200.0) < m.sparc(smooth, 200.0) - 0.5


def _published_sparc(v: np.ndarray, rate_hz: float) -> float:
    """The published algorithm step by step: zero-padded FFT, normalised, cut at 10 Hz, then at 0.05."""
    n_fft = int(2 ** (np.ceil(np.log2(v.size)) + 4))
    f = np.arange(n_fft) * rate_hz / n_fft
    mag = np.abs(np.fft.fft(v, n_fft))
    mag /= mag.max()
    f, mag = f[f <= 10.0], mag[f <= 10.0]
    keep = np.flatnonzero(mag >= 0.05)
    f, mag = f[keep[0]: keep[-1] + 1], mag[keep[0]: keep[-1] + 1]
    return float(-np.sum(np.sqrt((np.diff(f) / (f[-1] - f[0])) ** 2 + np.diff(mag) ** 2)))


def test_sparc_both_spectrum_paths_equal_the_published_algorithm() -> None:
    rng = np.random.default_rng(11)
    v = np.abs(np.cumsum(rng.normal(size=3000))) + 0.1  # a rough, positive speed profile: zoom-FFT path
    assert m.sparc(v, 200.0) == pytest.approx(_published_sparc(v, 200.0), rel=1e-9)
    w = v - 0.2 * v.mean()  # values below zero: full-FFT path
    assert np.any(w < 0)
    assert m.sparc(w, 100.0) == pytest.approx(_published_sparc(w, 100.0), rel=1e-9)
