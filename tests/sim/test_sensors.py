"""Sensor models: IMU rate, delay and error statistics; load-cell noise, offset,
quantisation and range; encoder resolution and speed."""
from __future__ import annotations

import math

import numpy as np
import pytest
from numba import njit

from sim import sensors as S


@njit(cache=False)
def _imu_run(p, st, t, angle, rate, noise):
    out = np.empty((t.shape[0], 2))
    for k in range(t.shape[0]):
        a, r = S.imu_step(p, st, t[k], angle[k], rate[k], noise[k])
        out[k, 0] = a
        out[k, 1] = r
    return out


def ideal_imu(**kw):
    return S.pack_imu(None, bias_sd_deg=0.0, white_sd_deg=0.0, rate_white_sd_deg_s=0.0, **kw)


def run_imu(p, t, angle, rate=None, noise=None):
    rate = np.zeros_like(t) if rate is None else rate
    noise = np.zeros((t.size, S.IMU_NOISE_PER_CALL)) if noise is None else noise
    st = S.new_imu_state()
    return _imu_run(p, st, t, angle, rate, noise), st


def test_imu_samples_at_200_hz():
    t = np.arange(0.0, 2.0, 1e-3)
    out, st = run_imu(ideal_imu(), t, t.copy())  # angle = t: every sample differs
    n_updates = np.count_nonzero(np.diff(out[:, 0]))
    # 400 samples in 2 s; the first equals the power-up output, the last is still in flight
    assert n_updates == 398
    assert st[S.IS_N_RELEASED] == 399


@pytest.mark.parametrize("delay_s", [0.005, 0.02])
def test_imu_output_lags_by_its_delay(delay_s):
    t = np.arange(0.0, 1.0, 1e-4)  # fine calls so the delay is resolved
    out, _ = run_imu(ideal_imu(delay_s=delay_s), t, t.copy())
    lag = t - out[:, 0]
    steady = t > 0.1
    assert lag[steady].min() >= delay_s - 1e-9
    assert lag[steady].max() <= delay_s + 1 / 200 + 1e-4  # plus the zero-order hold of one sample
    # on average the delay plus half a sample period
    assert lag[steady].mean() == pytest.approx(delay_s + 0.5 / 200, abs=2e-4)


def test_imu_error_is_about_5_deg_rms_mostly_slow():
    """Over many simulated sessions the RMS error against the true angle is about the
    study's 5 deg, and most of it is slow (bias/drift), not sample-to-sample noise."""
    t = np.arange(0.0, 60.0, 1 / 200)  # called at the IMU rate: one sample per call
    angle = np.radians(50.0 + 40.0 * np.sin(2 * np.pi * 0.2 * t))
    rms, jitter = [], []
    for seed in range(40):
        rng = np.random.default_rng(seed)
        p = S.pack_imu(rng)
        noise = rng.standard_normal((t.size, S.IMU_NOISE_PER_CALL))
        out, _ = run_imu(p, t, angle, noise=noise)
        # compare with the true angle at the sample time (the output is one delay late)
        err = np.degrees(out[2:, 0] - angle[1:-1])
        rms.append(np.sqrt(np.mean(err**2)))
        jitter.append(np.std(np.diff(err)) / math.sqrt(2))
    total = math.sqrt(np.mean(np.square(rms)))
    assert 3.5 < total < 6.5, total
    assert np.mean(jitter) == pytest.approx(0.3, rel=0.15)  # the white part
    assert np.mean(jitter) < 0.2 * total


def test_imu_rate_noise_statistics():
    t = np.arange(0.0, 20.0, 1 / 200)
    rng = np.random.default_rng(3)
    p = S.pack_imu(rng)
    noise = rng.standard_normal((t.size, S.IMU_NOISE_PER_CALL))
    out, _ = run_imu(p, t, np.zeros_like(t), rate=np.full_like(t, 1.0), noise=noise)
    err = np.degrees(out[10:, 1] - 1.0)
    assert np.mean(err) == pytest.approx(math.degrees(p[S.I_RATE_BIAS_RAD_S]), abs=0.1)
    assert np.std(err) == pytest.approx(1.0, rel=0.1)


def test_imu_same_noise_same_output():
    t = np.arange(0.0, 2.0, 1e-3)
    angle = np.sin(t)
    a = run_imu(S.pack_imu(np.random.default_rng(1)), t, angle,
                noise=np.random.default_rng(2).standard_normal((t.size, 3)))[0]
    b = run_imu(S.pack_imu(np.random.default_rng(1)), t, angle,
                noise=np.random.default_rng(2).standard_normal((t.size, 3)))[0]
    c = run_imu(S.pack_imu(np.random.default_rng(1)), t, angle,
                noise=np.random.default_rng(3).standard_normal((t.size, 3)))[0]
    assert np.array_equal(a, b) and not np.array_equal(a, c)


@njit(cache=False)
def _lc_run(p, st, t, force, noise):
    out = np.empty(t.shape[0])
    for k in range(t.shape[0]):
        out[k] = S.load_cell_step(p, st, t[k], force[k], noise[k])
    return out


def run_load_cell(p, force, seed=0, dt=1e-3):
    t = np.arange(force.size) * dt
    noise = np.random.default_rng(seed).standard_normal((force.size, S.LOAD_CELL_NOISE_PER_CALL))
    return _lc_run(p, S.new_load_cell_state(), t, force, noise)


def test_load_cell_is_quantised_to_its_adc():
    p = S.pack_load_cell(None, adc_bits=16)
    q = 2 * 445.0 / 2**16
    out = run_load_cell(p, np.linspace(0.0, 200.0, 5000))
    steps = out / q
    assert np.allclose(steps, np.round(steps), atol=1e-6)
    coarse = run_load_cell(S.pack_load_cell(None, adc_bits=10, noise_sd_n=0.0), np.full(100, 50.3))
    q10 = 2 * 445.0 / 2**10
    assert np.all(coarse == q10 * round(50.3 / q10))


def test_load_cell_noise_and_offset_statistics():
    rng = np.random.default_rng(5)
    p = S.pack_load_cell(rng)
    out = run_load_cell(p, np.full(20000, 80.0), seed=6)
    assert np.std(out) == pytest.approx(0.2, rel=0.05)
    assert np.mean(out) == pytest.approx(80.0 + p[S.L_OFFSET_N], abs=0.01)
    assert p[S.L_OFFSET_N] != 0.0
    assert S.pack_load_cell(None)[S.L_OFFSET_N] == 0.0


def test_load_cell_clips_at_its_range():
    out = run_load_cell(S.pack_load_cell(None), np.array([0.0, 500.0, 1000.0, -600.0]), dt=1.0)
    assert out[1] <= 445.0 and out[2] <= 445.0 and out[3] >= -445.0
    assert out[2] == pytest.approx(445.0, abs=0.02)


def test_load_cell_bandwidth_smooths_a_step():
    p = S.pack_load_cell(None, noise_sd_n=0.0, bandwidth_hz=50.0)
    force = np.r_[np.zeros(10), np.full(200, 100.0)]
    out = run_load_cell(p, force, dt=1e-3)
    # first-order: 63 % after one time constant 1/(2 pi 50) = 3.2 ms
    k63 = 10 + int(np.argmax(out[10:] >= 63.2)) - 1
    assert 2 <= k63 - 9 <= 4
    assert out[-1] == pytest.approx(100.0, abs=0.02)


@njit(cache=False)
def _enc_run(p, st, t, x):
    out = np.empty((t.shape[0], 2))
    for k in range(t.shape[0]):
        v, rpm = S.encoder_step(p, st, t[k], x[k])
        out[k, 0] = v
        out[k, 1] = rpm
    return out


def test_encoder_resolution_and_speed():
    p = S.pack_encoder()
    m_per_count = 2 * math.pi * 0.017 / (1024 * 4 * 26)
    assert p[S.E_M_PER_COUNT] == pytest.approx(m_per_count)
    t = np.arange(0.0, 1.0, 1e-3)
    v_true = 0.1234
    out = _enc_run(p, S.new_encoder_state(), t, v_true * t + 3e-7)
    speeds = out[1:, 0]
    quantum = m_per_count / 1e-3
    assert np.allclose(speeds / quantum, np.round(speeds / quantum), atol=1e-6)  # whole counts per period
    assert np.all(np.abs(speeds - v_true) <= quantum + 1e-12)
    assert speeds.mean() == pytest.approx(v_true, abs=quantum / 100)
    rpm = out[1:, 1]
    assert rpm.mean() == pytest.approx(v_true / 0.017 * 26 * 60 / (2 * math.pi), rel=1e-3)


def test_encoder_differences_over_the_control_period_when_called_faster():
    p = S.pack_encoder(control_period_s=1e-3)
    t = np.arange(0.0, 0.1, 1e-4)  # plant sub-steps of 100 us
    out = _enc_run(p, S.new_encoder_state(), t, -0.05 * t)
    assert np.count_nonzero(np.diff(out[:, 0])) <= 100  # changes at most once per control period
    assert out[-500:, 0].mean() == pytest.approx(-0.05, abs=2e-3)


@pytest.mark.parametrize("factory, kw, field", [
    (S.pack_imu, {"rate_hz": 0.0}, "rate_hz"),
    (S.pack_imu, {"delay_s": 1.0}, "delay_s"),
    (S.pack_load_cell, {"adc_bits": 4}, "adc_bits"),
    (S.pack_load_cell, {"range_n": -1.0}, "range_n"),
])
def test_bad_sensor_parameters_name_the_field(factory, kw, field):
    with pytest.raises(ValueError, match=field):
        factory(None, **kw)


def test_bad_encoder_parameters_name_the_field():
    with pytest.raises(ValueError, match="lines_per_rev"):
        S.pack_encoder(lines_per_rev=0)
