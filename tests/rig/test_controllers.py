"""Discrete behaviour of each controller on its own (no plant): error steps,
anti-windup, limits, pretension floor, pull-only, trips, e-stop and reset."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.config import Anthropometrics, CableGeometry, ControllerGains, RigConfig
from rig.controllers import (
    COMMAND_FORCE_MAX_N,
    CONTROL_PERIOD_S,
    DEFAULT_GAINS,
    MODE_CURRENT,
    MODE_DISABLED,
    MODE_SPEED,
    Controller,
)
from rig.friction import friction_feedforward_n
from rig.ga_model import ga_force_n_array, geometric_ga_model
from rig.interface import Fault

DT = CONTROL_PERIOD_S


def make(controller: str, **kw) -> Controller:
    return Controller(RigConfig(controller=controller, **kw))


def test_df_error_step_is_p_times_error_plus_reference_then_integral_ramps():
    c = make("DF", gains=ControllerGains(p=2.0, i=50.0))
    ref, measured = 60.0, 50.0  # e = 10 N
    mode, u = c.step(ref, 0.0, 0.0, measured, 0.0)
    assert mode == MODE_CURRENT
    # first step: integral holds one sample, e * dt
    assert u == pytest.approx(ref + 2.0 * 10.0 + 50.0 * 10.0 * DT)
    for _ in range(99):
        mode, u = c.step(ref, 0.0, 0.0, measured, 0.0)
    assert u == pytest.approx(ref + 2.0 * 10.0 + 50.0 * 10.0 * 100 * DT)
    assert c.force_ref_n == ref


def test_dff_uses_friction_feedforward_and_the_reference_switch():
    on = make("DFF", gains=ControllerGains(p=1.0, i=0.0, dff_reference_feedforward=True))
    off = make("DFF", gains=ControllerGains(p=1.0, i=0.0, dff_reference_feedforward=False))
    v = 0.1
    _, u_on = on.step(80.0, 0.0, 0.0, 70.0, v)
    _, u_off = off.step(80.0, 0.0, 0.0, 70.0, v)
    assert u_off == pytest.approx(10.0 + friction_feedforward_n(v))
    assert u_on == pytest.approx(10.0 + friction_feedforward_n(v) + 80.0)
    assert DEFAULT_GAINS["DFF"].dff_reference_feedforward is True


def test_if_commands_cable_speed_from_error_and_arm_speed():
    c = make("IF", gains=ControllerGains(p=0.002, i=0.0, k_s_m=0.09))
    mode, u = c.step(50.0, 1.0, 0.5, 40.0, 0.0)
    assert mode == MODE_SPEED
    assert u == pytest.approx(0.002 * 10.0 + 0.09 * 0.5)
    # too much force: pay out (negative speed) as long as the cable is taut
    _, u = c.step(50.0, 1.0, 0.0, 60.0, 0.0)
    assert u < 0.0


def test_if_never_pays_out_a_cable_below_pretension():
    c = make("IF", gains=ControllerGains(p=0.01, i=0.0, k_s_m=0.09))
    # arm lowering fast while the cable is already below pretension
    _, u = c.step(5.0, 0.5, -3.0, 2.0, 0.0)
    assert u >= 0.0


def test_if_force_error_does_not_pay_out_what_the_sheath_holds_near_pretension():
    c = make("IF", gains=ControllerGains(p=0.01, i=1.0, k_s_m=0.09))
    # 8 N measured where 5 N is asked: the sheath may be holding it; paying out would only add slack
    for _ in range(100):
        _, u = c.step(5.0, 0.5, 0.0, 8.0, 0.0)
        assert u == 0.0
    assert c.integral >= 0.0
    # the arm-speed term still moves the cable with a lowering arm
    _, u = c.step(5.0, 0.5, -1.0, 8.0, 0.0)
    assert u == pytest.approx(-0.09)
    # well above the guard the force error pays out as usual
    _, u = c.step(50.0, 0.5, 0.0, 60.0, 0.0)
    assert u < 0.0


@pytest.mark.parametrize("controller", ["DF", "DFF"])
def test_force_commands_stay_within_pretension_and_ceiling(controller):
    c = make(controller, gains=ControllerGains(p=5.0, i=100.0), pretension_n=5.0)
    # measured far above the reference (but below the trip): command floors at pretension, never pushes
    for _ in range(50):
        _, u = c.step(10.0, 0.0, 0.0, 150.0, 0.0)
        assert u == pytest.approx(5.0)
    c.reset()
    for _ in range(50):
        _, u = c.step(190.0, 0.0, 0.0, 0.0, 0.0)
        assert u <= COMMAND_FORCE_MAX_N


def test_anti_windup_output_leaves_saturation_as_soon_as_the_error_reverses():
    c = make("DF", gains=ControllerGains(p=1.0, i=100.0))
    for _ in range(5000):  # 5 s of saturation: a plain integrator would hold 5e5 N s * 100
        _, u = c.step(190.0, 0.0, 0.0, 0.0, 0.0)
    assert u == pytest.approx(COMMAND_FORCE_MAX_N)
    integral_contribution = 100.0 * c.integral
    assert integral_contribution <= COMMAND_FORCE_MAX_N - 5.0 + 1e-9
    # error reverses: the command must drop below the ceiling within a few steps
    outs = [c.step(20.0, 0.0, 0.0, 40.0, 0.0)[1] for _ in range(3)]
    assert outs[-1] < COMMAND_FORCE_MAX_N - 50.0


def test_reference_from_ga_model_is_assistance_times_model_clamped():
    ga = geometric_ga_model(Anthropometrics(), CableGeometry())
    c = make("DF", reference_source="ga_model", ga_model=ga, assistance=0.75, gains=ControllerGains(p=0.0, i=0.0))
    for angle_deg in (2.0, 30.0, 60.0, 90.0):
        theta = math.radians(angle_deg)
        _, u = c.step(math.nan, theta, 0.0, 0.0, 0.0)
        expected = min(max(0.75 * float(ga_force_n_array(np.array([theta]), ga)[0]), 5.0), 200.0)
        assert c.force_ref_n == pytest.approx(expected)
        assert u == pytest.approx(expected)  # p = i = 0: the command is the reference


def test_missing_setpoint_means_pretension():
    c = make("DF", gains=ControllerGains(p=0.0, i=0.0), pretension_n=7.0)
    _, u = c.step(math.nan, 0.0, 0.0, 7.0, 0.0)
    assert u == pytest.approx(7.0)


def test_force_limit_trip_latches_safe_state_until_reset():
    c = make("IF", force_limit_n=100.0)
    mode, u = c.step(50.0, 0.0, 0.0, 101.0, 0.0)
    assert c.faults & Fault.FORCE_LIMIT
    assert (mode, u) == (MODE_DISABLED, 0.0)
    # stays safe although the force is back to normal
    mode, u = c.step(50.0, 0.0, 0.0, 40.0, 0.0)
    assert (mode, u) == (MODE_DISABLED, 0.0) and c.in_safe_state
    c.reset()
    mode, _ = c.step(50.0, 0.0, 0.0, 40.0, 0.0)
    assert mode == MODE_SPEED and not c.faults


def test_speed_limit_trip():
    c = make("DF", speed_limit_m_s=0.3)
    c.step(50.0, 0.0, 0.0, 40.0, -0.31)
    assert c.faults & Fault.SPEED_LIMIT and c.in_safe_state


def test_estop_reaches_safe_state_on_the_next_step():
    c = make("IF")
    for _ in range(10):
        c.step(80.0, 0.0, 0.0, 20.0, 0.0)
    c.estop()
    mode, u = c.step(80.0, 0.0, 0.0, 20.0, 0.0)
    assert (mode, u) == (MODE_DISABLED, 0.0)
    assert c.integral == 0.0


def test_reset_clears_integral_and_estop():
    c = make("DF", gains=ControllerGains(p=0.0, i=10.0))
    for _ in range(100):
        c.step(50.0, 0.0, 0.0, 40.0, 0.0)
    assert c.integral > 0.0
    c.estop()
    c.reset()
    assert c.integral == 0.0 and not c.in_safe_state
    _, u = c.step(50.0, 0.0, 0.0, 50.0, 0.0)
    assert u == pytest.approx(50.0)


def test_position_controller_pulls_to_lift_and_feeds_the_reference_rate_forward():
    c = make("position", gains=ControllerGains(p=0.1, i=0.0, k_s_m=0.08))
    mode, u = c.step(math.radians(40.0), math.radians(30.0), 0.0, 30.0, 0.0)
    assert mode == MODE_SPEED and u == pytest.approx(0.1 * math.radians(10.0))
    # a reference moving at 0.5 rad/s, tracked exactly: the command settles at k_s * 0.5
    theta = math.radians(30.0)
    for _ in range(300):
        theta += 0.5 * DT
        _, u = c.step(theta, theta, 0.5, 30.0, 0.0)
    assert u == pytest.approx(0.08 * 0.5, rel=1e-3)


def test_speed_and_open_force_pass_their_setpoints_within_limits():
    s = make("speed", speed_limit_m_s=0.2)
    assert s.step(0.05, 0.0, 0.0, 10.0, 0.0) == (MODE_SPEED, pytest.approx(0.05))
    assert s.step(0.5, 0.0, 0.0, 10.0, 0.0)[1] == pytest.approx(0.2)
    assert s.step(-0.05, 0.0, 0.0, 1.0, 0.0)[1] == 0.0  # slack: no paying out
    o = make("open_force", force_limit_n=150.0)
    assert o.step(42.0, 0.0, 0.0, 10.0, 0.0) == (MODE_CURRENT, pytest.approx(42.0))
    assert o.step(0.0, 0.0, 0.0, 10.0, 0.0)[1] == pytest.approx(5.0)
    assert o.step(400.0, 0.0, 0.0, 10.0, 0.0)[1] == pytest.approx(150.0)


def test_unpowered_disables_the_motor():
    assert make("unpowered").step(50.0, 0.0, 0.0, 0.0, 0.0) == (MODE_DISABLED, 0.0)


@settings(max_examples=60, deadline=None)
@given(
    controller=st.sampled_from(["DF", "DFF", "IF", "position", "speed", "open_force"]),
    seq=st.lists(st.tuples(st.floats(-50, 300), st.floats(-0.5, 2.5), st.floats(-5, 5), st.floats(0, 199), st.floats(-0.4, 0.4)), min_size=1, max_size=40),
)
def test_outputs_always_within_limits(controller, seq):
    c = make(controller, force_limit_n=200.0, speed_limit_m_s=0.5)
    for setpoint, angle, rate, force, speed in seq:
        mode, u = c.step(setpoint, angle, rate, force, speed)
        assert math.isfinite(u)
        if mode == MODE_CURRENT:
            assert 5.0 - 1e-9 <= u <= COMMAND_FORCE_MAX_N + 1e-9
        elif mode == MODE_SPEED:
            assert -0.5 - 1e-9 <= u <= 0.5 + 1e-9
            if force < 5.0:
                assert u >= 0.0
