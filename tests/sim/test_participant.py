"""The simulated participant on a simple arm: J theta'' = tau_h + support G sin(theta) - G sin(theta).

The arm is integrated here (semi-implicit Euler, 1 kHz), not by the sim's plant,
so these tests pin the person's behaviour on its own.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hs
from numba import njit

from sim import participant as P

ARM_INERTIA_KG_M2 = 0.35
ARM_GRAVITY_NM = 9.0
DT_S = 1e-3
PERSON_SEEDS = range(5)


@njit(cache=False)
def _run_arm(p, st, ref_t_s, ref_angle_rad, noise, n, inertia, gravity_nm, support, theta0):
    """Closed loop of person and arm; the rig gives `support` x gravity torque."""
    theta = np.empty(n)
    torque = np.empty(n)
    th = theta0
    om = 0.0
    for k in range(n):
        tau = P.participant_torque_nm(p, st, k * 1e-3, ref_t_s, ref_angle_rad, th, om, noise[k])
        torque[k] = tau
        theta[k] = th
        acc = (tau + (support - 1.0) * gravity_nm * np.sin(th)) / inertia
        om += acc * 1e-3
        th += om * 1e-3
    return theta, torque


def run(p, ref_t_s, ref_angle_rad, *, duration_s=None, noise_seed=0, support=0.0, theta0=None,
        inertia=ARM_INERTIA_KG_M2, gravity_nm=ARM_GRAVITY_NM, noise=None):
    duration_s = duration_s if duration_s is not None else float(ref_t_s[-1])
    n = int(round(duration_s / DT_S))
    if noise is None:
        noise = np.random.default_rng(noise_seed).standard_normal((n, P.NOISE_PER_CALL))
    th0 = float(ref_angle_rad[0]) if theta0 is None else theta0
    t = np.arange(n) * DT_S
    theta, torque = _run_arm(p, P.new_participant_state(), ref_t_s, ref_angle_rad, noise, n,
                             inertia, gravity_nm, support, th0)
    return t, theta, torque


def person(seed, preview_s=2.0, **kw):
    return P.pack_participant(np.random.default_rng(seed), inertia_kg_m2=ARM_INERTIA_KG_M2,
                              gravity_torque_max_nm=ARM_GRAVITY_NM, preview_s=preview_s, **kw)


def mjt_reference(target_deg, peak_speed_deg_s=84.0, hold_s=2.0, lead_in_s=1.0, dt_s=0.005):
    """Minimum-jerk move 0 -> target -> 0 with holds; duration T = 1.875 A / v_peak."""
    move_s = 1.875 * target_deg / peak_speed_deg_s
    t = np.arange(0.0, lead_in_s + 2 * move_s + 2 * hold_s, dt_s)

    def mj(u):
        u = np.clip(u, 0.0, 1.0)
        return 10 * u**3 - 15 * u**4 + 6 * u**5

    up = mj((t - lead_in_s) / move_s)
    down = mj((t - lead_in_s - move_s - hold_s) / move_s)
    return t, np.radians(target_deg * (up - down))


def sine_reference(frequency_hz, duration_s, dt_s=0.005):
    t = np.arange(0.0, duration_s, dt_s)
    return t, np.radians(50.0 + 40.0 * np.sin(2 * np.pi * frequency_hz * t))


def rmse_deg(t, theta, ref_t_s, ref_angle_rad, from_s=0.0):
    m = t >= from_s
    r = np.interp(t[m], ref_t_s, ref_angle_rad)
    return float(np.degrees(np.sqrt(np.mean((theta[m] - r) ** 2))))


@pytest.mark.parametrize("target_deg", [30, 60, 90])
def test_mjt_tracking_rmse_is_a_few_degrees(target_deg):
    rt, ra = mjt_reference(target_deg)
    errors = [rmse_deg(*run(person(s), rt, ra, noise_seed=s)[:2], rt, ra) for s in PERSON_SEEDS]
    assert 2.0 <= np.mean(errors) <= 6.0, errors
    assert all(1.0 <= e <= 8.0 for e in errors), errors


def test_tracking_without_preview_is_worse():
    rt, ra = mjt_reference(60)
    for s in PERSON_SEEDS:
        with_preview = rmse_deg(*run(person(s, 2.0), rt, ra, noise_seed=s)[:2], rt, ra)
        without = rmse_deg(*run(person(s, 0.0), rt, ra, noise_seed=s)[:2], rt, ra)
        assert without > 1.5 * with_preview, (s, with_preview, without)


def test_longer_delay_tracks_worse():
    rt, ra = mjt_reference(60)
    base = P.PersonParams()
    errs = []
    for delay_s in (0.15, 0.30):
        p = P.pack_participant(None, person=dataclasses.replace(base, delay_s=delay_s),
                               inertia_kg_m2=ARM_INERTIA_KG_M2, gravity_torque_max_nm=ARM_GRAVITY_NM)
        errs.append(rmse_deg(*run(p, rt, ra)[:2], rt, ra))
    assert errs[1] > errs[0], errs


def _fourier_ratio_phase(t, x, ref, f):
    w = np.exp(-2j * np.pi * f * t)
    h = np.sum((x - x.mean()) * w) / np.sum((ref - ref.mean()) * w)
    return abs(h), np.degrees(np.angle(h))


def test_sine_tracking_degrades_with_frequency():
    freqs = (0.1, 0.5, 1.0)
    rmse = np.zeros((len(freqs), 3))
    ratio = np.zeros_like(rmse)
    lag = np.zeros_like(rmse)
    for i, f in enumerate(freqs):
        rt, ra = sine_reference(f, duration_s=max(12.0, 4.0 / f) + 2.0)
        for j in range(3):
            t, th, _ = run(person(j), rt, ra, noise_seed=j)
            m = t >= 2.0
            rmse[i, j] = rmse_deg(t, th, rt, ra, from_s=2.0)
            ratio[i, j], phase = _fourier_ratio_phase(t[m], th[m], np.interp(t[m], rt, ra), f)
            lag[i, j] = -phase
    mean_rmse = rmse.mean(axis=1)
    assert np.all(np.diff(mean_rmse) > 0), mean_rmse
    assert np.all(np.abs(ratio[0] - 1.0) < 0.05), ratio[0]  # slow sines are followed in full
    assert np.all(lag[0] < 5.0), lag[0]
    assert np.all(lag[2] > lag[0]), lag  # phase lag grows with frequency
    assert mean_rmse[2] > 3.0 * mean_rmse[0], mean_rmse


def _step_reference(step_at_s, duration_s, step_deg):
    t = np.arange(0.0, duration_s, 0.001)
    base = np.full_like(t, np.radians(40.0))
    stepped = base + np.where(t >= step_at_s, np.radians(step_deg), 0.0)
    return t, base, stepped


@pytest.mark.parametrize("preview_s", [0.0, 2.0])
def test_reaction_to_a_step_comes_after_the_delay_and_before_it_with_preview(preview_s):
    step_at_s = 4.0
    t_ref, base, stepped = _step_reference(step_at_s, 7.0, 20.0)
    params = dataclasses.replace(P.PersonParams(), delay_s=0.25)
    p = P.pack_participant(None, person=params, inertia_kg_m2=ARM_INERTIA_KG_M2,
                           gravity_torque_max_nm=ARM_GRAVITY_NM, preview_s=preview_s)
    t, _, tau_base = run(p, t_ref, base, noise_seed=3)
    _, _, tau_step = run(p, t_ref, stepped, noise_seed=3)
    first_visible_s = step_at_s - preview_s + params.delay_s - 0.001  # one reference sample of interpolation
    differs = np.flatnonzero(tau_step != tau_base)
    assert differs.size > 0
    onset_s = t[differs[0]]
    assert onset_s >= first_visible_s - 1e-9  # nobody reacts to what the screen has not shown yet
    if preview_s > 0:
        # The person aims horizon_s minus the residual lag ahead, so they start before the step.
        aim_ahead_s = params.horizon_s - (1 - params.delay_cancel) * params.delay_s
        assert step_at_s - aim_ahead_s - 0.05 <= onset_s < step_at_s
    else:
        assert onset_s <= first_visible_s + params.replan_max_s + 0.002  # the next re-plan picks it up


def test_same_noise_gives_the_same_run_bit_for_bit():
    rt, ra = mjt_reference(90)
    a = run(person(7), rt, ra, noise_seed=11)
    b = run(person(7), rt, ra, noise_seed=11)
    c = run(person(7), rt, ra, noise_seed=12)
    assert np.array_equal(a[2], b[2]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[2], c[2])
    assert np.array_equal(person(7), person(7))
    assert not np.array_equal(person(7), person(8))


def _hold_reference(angle_deg, duration_s):
    t = np.array([0.0, duration_s])
    return t, np.radians([angle_deg, angle_deg])


@pytest.mark.parametrize("support", [0.0, 0.5, 0.75])
def test_own_gravity_torque_falls_as_the_expected_support_rises(support):
    rt, ra = _hold_reference(60.0, 8.0)
    p = person(2, expected_support=support)
    t, th, tau = run(p, rt, ra, support=support)
    m = t > 4.0
    expected = (1.0 - support) * p[P.P_GRAVITY_HAT_NM] * np.sin(np.radians(60.0))
    # The person's own torque balances what the rig leaves; the arm stays on target.
    assert np.mean(tau[m]) == pytest.approx((1.0 - support) * ARM_GRAVITY_NM * np.sin(th[m]).mean(), abs=0.15)
    assert np.mean(tau[m]) == pytest.approx(expected, abs=0.1 * ARM_GRAVITY_NM)
    assert abs(np.degrees(np.mean(th[m])) - 60.0) < 1.5


def test_missing_support_shows_as_a_sag_that_the_person_then_corrects():
    rt, ra = _hold_reference(60.0, 12.0)
    p = person(4, expected_support=0.75)
    t, th, _ = run(p, rt, ra, support=0.0)  # the person relies on support the rig does not give
    err_deg = np.degrees(th) - 60.0
    assert err_deg.min() < -5.0  # a visible sag first
    assert np.abs(err_deg[t > 8.0]).max() < 3.0  # then the compensatory loop brings the arm back


def test_reliance_is_learned_over_time():
    rt, ra = _hold_reference(60.0, 40.0)
    p = person(5, expected_support=0.75)
    st = P.new_participant_state()
    noise = np.zeros((40000, P.NOISE_PER_CALL))
    p[P.P_EXPECTED_SUPPORT] = 0.0
    _run_arm(p, st, rt, ra, noise, 5000, ARM_INERTIA_KG_M2, ARM_GRAVITY_NM, 0.0, np.radians(60.0))
    assert st[P.S_SUPPORT] == 0.0
    P.set_expected_support(p, 0.75)
    # continue the same person's run (times go on from 5 s)
    th = np.radians(60.0)
    for k in range(5000, 40000):
        P.participant_torque_nm(p, st, k * DT_S, rt, ra, th, 0.0, noise[k])
    tau_learn = p[P.P_SUPPORT_LEARN_TAU_S]
    assert st[P.S_SUPPORT] == pytest.approx(0.75 * (1 - np.exp(-35.0 / tau_learn)), rel=1e-3)


def test_relaxed_person_ignores_the_screen_and_barely_holds_the_arm():
    rt, ra = mjt_reference(90)
    p = person(6)
    P.set_relaxed(p, True)
    noise = np.random.default_rng(0).standard_normal((4000, P.NOISE_PER_CALL))
    torques = []
    for ref in (ra, np.zeros_like(ra)):
        st = P.new_participant_state()
        out = []
        for k in range(4000):
            th = np.radians(10.0 + 80.0 * k / 4000)  # the rig lifts the arm
            out.append(P.participant_torque_nm(p, st, k * DT_S, rt, ref, th, np.radians(20.0), noise[k]))
        torques.append(out)
    tau_a, tau_b = torques
    assert np.array_equal(tau_a, tau_b)
    assert np.max(np.abs(tau_a)) < 0.1 * ARM_GRAVITY_NM + 0.5 * np.radians(20.0)


def test_leaving_relaxed_mode_starts_from_where_the_arm_is():
    rt, ra = _hold_reference(50.0, 10.0)
    p = person(1)
    P.set_relaxed(p, True)
    st = P.new_participant_state()
    noise = np.random.default_rng(1).standard_normal((10000, P.NOISE_PER_CALL))
    for k in range(2000):
        P.participant_torque_nm(p, st, k * DT_S, rt, ra, np.radians(80.0), 0.0, noise[k])
    P.set_relaxed(p, False)
    theta, _ = _run_arm(p, st, rt, ra, noise[2000:], 8000, ARM_INERTIA_KG_M2, ARM_GRAVITY_NM, 0.0, np.radians(80.0))
    # no jump: the first 50 ms stay near where the rig left the arm, then the person goes to the target
    assert np.abs(np.degrees(theta[:50]) - 80.0).max() < 2.0
    assert abs(np.degrees(theta[-1000:]).mean() - 50.0) < 2.0


def test_joint_limits_push_back_and_the_hand_has_none():
    rt, ra = _hold_reference(170.0, 1.0)
    p = person(0)
    P.set_relaxed(p, True)
    zero = np.zeros(P.NOISE_PER_CALL)
    beyond = np.radians(p[P.P_THETA_HI] * 180 / np.pi + 10.0)
    tau_beyond = P.participant_torque_nm(p, P.new_participant_state(), 0.0, rt, ra, beyond, 0.0, zero)
    inside = np.radians(p[P.P_THETA_HI] * 180 / np.pi - 10.0)
    tau_inside = P.participant_torque_nm(p, P.new_participant_state(), 0.0, rt, ra, inside, 0.0, zero)
    assert tau_beyond < tau_inside - 0.9 * p[P.P_K_LIM] * np.radians(10.0)
    hand = P.pack_participant(np.random.default_rng(0), inertia_kg_m2=0.55, gravity_torque_max_nm=11.0,
                              experimenter_hand=True)
    assert hand[P.P_EXPERIMENTER_HAND] == 1.0 and hand[P.P_THETA_HI] > 100.0


def test_experimenter_hand_moves_the_pendulum_along_the_screen():
    rt, ra = mjt_reference(90)
    errors = []
    for s in range(3):
        hand = P.pack_participant(np.random.default_rng(s), inertia_kg_m2=0.55, gravity_torque_max_nm=11.0,
                                  experimenter_hand=True)
        t, th, _ = run(hand, rt, ra, noise_seed=s, inertia=0.55, gravity_nm=11.0)
        errors.append(rmse_deg(t, th, rt, ra))
    assert all(e < 6.0 for e in errors), errors


def test_no_reference_means_holding_still():
    empty = np.zeros(0)
    t, th, _ = run(person(3), empty, empty, duration_s=6.0, theta0=np.radians(45.0))
    err_deg = np.degrees(th) - 45.0
    assert np.abs(err_deg).max() < 5.0  # sway and the first sag of an imperfect internal gravity model
    assert abs(err_deg[t > 3.0].mean()) < 1.5  # no drift


def test_compensatory_crossover_is_in_the_reported_range():
    for s in range(50):
        k_i, w_x = P.compensatory_gain_rad_s(P.draw_person(np.random.default_rng(s)))
        assert 1.0 < w_x < 4.5 and k_i > 0.0


@pytest.mark.parametrize("kw, field", [
    ({"inertia_kg_m2": 0.0, "gravity_torque_max_nm": 9.0}, "inertia_kg_m2"),
    ({"inertia_kg_m2": 0.35, "gravity_torque_max_nm": float("nan")}, "gravity_torque_max_nm"),
    ({"inertia_kg_m2": 0.35, "gravity_torque_max_nm": 9.0, "preview_s": -1.0}, "preview_s"),
])
def test_bad_arguments_name_the_field(kw, field):
    with pytest.raises(ValueError, match=field):
        P.pack_participant(None, **kw)


@njit(cache=False)
def _run_arm_with_display(p, st, ref_t_s, ref_angle_rad, noise, n, bias_rad, theta0):
    """As _run_arm (no support), the screen showing the angle plus a sensor bias."""
    theta = np.empty(n)
    th = theta0
    om = 0.0
    for k in range(n):
        st[P.S_DISPLAY_ANGLE] = th + bias_rad
        tau = P.participant_torque_nm(p, st, k * 1e-3, ref_t_s, ref_angle_rad, th, om, noise[k])
        theta[k] = th
        om += (tau - ARM_GRAVITY_NM * np.sin(th)) / ARM_INERTIA_KG_M2 * 1e-3
        th += om * 1e-3
    return theta


def test_the_person_puts_the_screen_trace_not_the_arm_on_target():
    rt, ra = _hold_reference(60.0, 10.0)
    noise = np.random.default_rng(0).standard_normal((10000, P.NOISE_PER_CALL))
    bias_deg = 5.0
    theta = _run_arm_with_display(person(1), P.new_participant_state(), rt, ra, noise, 10000,
                                  np.radians(bias_deg), np.radians(60.0))
    assert np.degrees(theta[6000:]).mean() == pytest.approx(60.0 - bias_deg, abs=1.0)
    assert np.isnan(P.new_participant_state()[P.S_DISPLAY_ANGLE])


def test_resting_lowers_the_arm_under_control_instead_of_dropping_it():
    rt, ra = _hold_reference(80.0, 10.0)
    p = person(2)
    P.set_resting(p, True)
    t, th, _ = run(p, rt, ra, theta0=np.radians(80.0), duration_s=6.0)
    deg = np.degrees(th)
    assert deg.min() > -5.0  # no limp swing through the hanging position
    assert np.abs(deg[t > 3.0]).max() < 3.0  # down and held
    P.set_relaxed(p, True)
    _, th_limp, _ = run(p, rt, ra, theta0=np.radians(80.0), duration_s=6.0)
    assert np.degrees(th_limp).min() < -20.0  # a limp arm swings


def test_a_pause_between_calls_restarts_from_the_arm_without_a_jerk():
    rt, ra = _hold_reference(50.0, 100.0)
    p = person(3)
    st = P.new_participant_state()
    noise = np.random.default_rng(2).standard_normal((20000, P.NOISE_PER_CALL))
    _run_arm(p, st, rt, ra, noise, 3000, ARM_INERTIA_KG_M2, ARM_GRAVITY_NM, 0.0, np.radians(50.0))
    # 30 s later the arm is found at 20 deg (someone else moved it): no stored correction fires
    zero = np.zeros(P.NOISE_PER_CALL)
    tau = P.participant_torque_nm(p, st, 33.0, rt, ra, np.radians(20.0), 0.0, zero)
    hold_20 = p[P.P_GRAVITY_HAT_NM] * np.sin(np.radians(20.0))
    assert abs(tau - hold_20) < 1.0
    assert st[P.S_CORR] == 0.0

_finite = hs.floats(-3.0, 3.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(x0=_finite, v0=_finite, a0=_finite, xf=_finite, vf=_finite, af=_finite, big_t=hs.floats(0.1, 1.0))
def test_minimum_jerk_plan_meets_its_boundary_conditions(x0, v0, a0, xf, vf, af, big_t):
    st = P.new_participant_state()
    P._set_quintic(st, 10.0, big_t, x0, v0, a0, xf, vf, af)
    start = P._plan_eval(st, 10.0)
    # just before the end (at the end the plan holds its final position with zero rates)
    end = P._plan_eval(st, 10.0 + big_t * (1 - 1e-9))
    assert np.allclose(start, (x0, v0, a0), atol=1e-9)
    assert np.allclose(end, (xf, vf, af), atol=1e-5 * (1 + abs(xf) + abs(vf) + abs(af)) / big_t**2)
