"""Plant sanity: tension-only cable, capstan sheath (static hold, direction),
passive pendulum, energy of the passive plant, and the node solver."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.controllers import MODE_CURRENT, MODE_DISABLED, MODE_SPEED
from sim import plant as P


def run(p: np.ndarray, x: np.ndarray, seconds: float, mode: int, command, tau_h: float = 0.0, every: int = 10) -> dict[str, np.ndarray]:
    """Step the plant with a fixed (or per-step callable) command; log every `every` sub-steps."""
    n = int(round(seconds / p[P.PL_DT]))
    log: dict[str, list[float]] = {k: [] for k in ("t1", "t2", "theta", "omega", "xm", "vm", "xe", "energy")}
    for k in range(n):
        cmd = command(k * p[P.PL_DT]) if callable(command) else command
        P.plant_substep(p, x, mode, cmd, tau_h, 0.5)
        if k % every == 0:
            log["t1"].append(x[P.X_T1])
            log["t2"].append(x[P.X_T2])
            log["theta"].append(x[P.X_TH])
            log["omega"].append(x[P.X_OM])
            log["xm"].append(x[P.X_XM])
            log["vm"].append(x[P.X_VM])
            log["xe"].append(x[P.X_XE])
            log["energy"].append(energy_j(p, x))
    return {k: np.array(v) for k, v in log.items()}


def energy_j(p: np.ndarray, x: np.ndarray) -> float:
    """Kinetic + potential + elastic energy of the plant (J)."""
    e = 0.5 * p[P.PL_MASS_KG] * x[P.X_VM] ** 2
    s1 = max(0.0, x[P.X_XM] - x[P.X_XN])
    e += 0.5 * p[P.PL_K1] * s1 * s1
    if p[P.PL_TETHERED]:
        s2 = max(0.0, x[P.X_XN] - x[P.X_XE])  # the damper c_2 stores nothing
        e += 0.5 * p[P.PL_K2] * s2 * s2 + p[P.PL_K2Q] * s2**3 / 3.0
    ee = int(p[P.PL_EE])
    if ee in (P.EE_PENDULUM, P.EE_SUIT):
        e += 0.5 * p[P.PL_J] * x[P.X_OM] ** 2 + p[P.PL_TAU_G] * (1.0 - math.cos(x[P.X_TH]))
    if ee == P.EE_WEIGHT:
        e += 0.5 * p[P.PL_W_MASS] * x[P.X_VE] ** 2 + p[P.PL_W_MASS] * P.G_M_S2 * x[P.X_XE]
    return e


def test_tension_is_zero_for_a_slack_cable():
    assert P.end_tension_n(-1e-3, 60e3, 0.0) == 0.0
    assert P.end_tension_n(0.0, 1500.0, 1.5e5) == 0.0
    assert P.end_tension_n(1e-3, 60e3, 0.0) == pytest.approx(60.0)


def test_paying_out_slackens_the_cable_and_a_slack_cable_transmits_nothing():
    p = P.plant_params("fixed")
    x = P.initial_plant_state(p, 50.0)
    log = run(p, x, 0.5, MODE_SPEED, -0.05)
    assert log["xm"][-1] < log["xm"][0] - 0.01  # the motor unwound 1 cm or more
    assert log["t1"][-1] == 0.0
    # only what the sheath's static friction holds is left at the far end
    assert log["t2"][-1] <= p[P.PL_FS_MAX]
    # a slack cable cannot push: paying out further changes nothing at the far end
    held = log["t2"][-1]
    log = run(p, x, 0.2, MODE_SPEED, -0.05)
    assert np.all(log["t1"] == 0.0) and np.all(log["t2"] == held)


def test_untethered_arm_moves_the_same_whatever_the_motor_does():
    p = P.plant_params("suit", tethered=False, limb_inertia_kg_m2=0.35, limb_gravity_torque_nm=9.0)
    traces = []
    for mode, cmd in ((MODE_DISABLED, 0.0), (MODE_CURRENT, 100.0)):
        x = P.initial_plant_state(p, 0.0, math.radians(60.0))
        traces.append(run(p, x, 0.5, mode, cmd)["theta"])
    np.testing.assert_array_equal(traces[0], traces[1])
    assert traces[0][-1] < math.radians(30.0)  # it fell


def test_static_friction_holds_below_break_away_and_slips_above():
    p = P.plant_params("fixed")
    x = P.initial_plant_state(p, 20.0)
    x[P.X_FS] = p[P.PL_FS_MIN]
    e_s, f_s = p[P.PL_E_STATIC], p[P.PL_FS_MIN]
    breakaway_t1 = e_s * 20.0 + f_s
    eta, f0 = p[P.PL_ETA], p[P.PL_F0_N]

    # ramp the motor-side tension slowly to 90 % of break-away: the far end does not move
    target = 0.9 * breakaway_t1
    cmd_hi = (target + f0) / eta

    def ramp(t: float) -> float:
        return 25.0 + (cmd_hi - 25.0) * min(t / 1.5, 1.0)

    log = run(p, x, 2.0, MODE_CURRENT, ramp)
    assert log["t1"][-1] > 20.0 + 0.5 * (target - 20.0)
    assert np.max(np.abs(log["t2"] - 20.0)) < 1e-9
    assert x[P.X_STUCK] == 1.0
    # well past break-away the node slides and the far end follows
    log = run(p, x, 1.0, MODE_CURRENT, lambda t: cmd_hi + 40.0 * min(t / 0.5, 1.0))
    assert log["t2"][-1] > 30.0


def test_capstan_lifting_needs_more_than_the_weight_and_lowering_less():
    p = P.plant_params("friction_weight")
    weight_n = p[P.PL_W_MASS] * P.G_M_S2
    x = P.initial_plant_state(p, weight_n)
    lift = run(p, x, 1.0, MODE_SPEED, 0.05)
    assert x[P.X_XE] > 0.02  # the weight rose
    t1_lift, t2_lift = lift["t1"][-200:].mean(), lift["t2"][-200:].mean()
    lower = run(p, x, 0.6, MODE_SPEED, -0.05)
    t1_lower, t2_lower = lower["t1"][-200:].mean(), lower["t2"][-200:].mean()
    assert t1_lift > t2_lift > t2_lower > t1_lower
    # sliding in: T1 = E T2 + F_c + c v
    expected = p[P.PL_E_CAPSTAN] * t2_lift + p[P.PL_F_C] + p[P.PL_C_VISC] * 0.05
    assert t1_lift == pytest.approx(expected, rel=0.1)


def test_pendulum_with_the_motor_off_swings_and_decays():
    p = P.plant_params("pendulum", limb_inertia_kg_m2=0.55, limb_gravity_torque_nm=11.0)
    x = P.initial_plant_state(p, 0.0, math.radians(40.0))
    log = run(p, x, 8.0, MODE_DISABLED, 0.0, every=10)
    theta = log["theta"]
    crossings = np.count_nonzero(np.diff(np.sign(theta)) != 0)
    assert crossings >= 4  # it swings
    half = theta.size // 2
    assert np.max(np.abs(theta[half:])) < 0.9 * np.max(np.abs(theta[:half]))  # and decays


@pytest.mark.parametrize("end_effector,angle_deg,tension_n", [("pendulum", 60.0, 5.0), ("suit", 70.0, 5.0), ("fixed", 0.0, 80.0), ("friction_weight", 0.0, 4.0)])
def test_energy_of_the_passive_plant_never_grows(end_effector, angle_deg, tension_n):
    p = P.plant_params(end_effector, limb_inertia_kg_m2=0.4, limb_gravity_torque_nm=9.0)
    x = P.initial_plant_state(p, tension_n, math.radians(angle_deg))
    x[P.X_XE] = x[P.X_XE] + (0.05 if end_effector == "friction_weight" else 0.0)  # weight held 5 cm up, then let go
    x[P.X_XN] = max(x[P.X_XN], x[P.X_XE] + tension_n / p[P.PL_K2])
    e0 = energy_j(p, x)
    log = run(p, x, 3.0, MODE_DISABLED, 0.0, every=1)
    # symplectic Euler's energy error is bounded and tiny at this step; dissipation only takes away
    assert np.max(log["energy"]) <= e0 * (1.0 + 1e-3) + 1e-6
    assert log["energy"][-1] < e0


@settings(max_examples=200, deadline=None)
@given(
    x0=st.floats(-0.01, 0.01), xm=st.floats(-0.01, 0.01), xe=st.floats(-0.01, 0.01),
    suit=st.booleans(), s_old=st.floats(-0.01, 0.01), direction=st.sampled_from([1.0, -1.0]),
)
def test_node_solver_satisfies_its_force_balance(x0, xm, xe, suit, s_old, direction):
    p = P.plant_params("suit" if suit else "fixed")
    dt = p[P.PL_DT]
    k1, c_dt = p[P.PL_K1], p[P.PL_C_VISC] / dt
    c2_dt = p[P.PL_C2] / dt
    k_eff, kq, c0 = p[P.PL_K2] + c2_dt, p[P.PL_K2Q], c2_dt * max(s_old, 0.0)
    e, f_c = p[P.PL_E_CAPSTAN], p[P.PL_F_C]
    alpha, beta, c = (e, f_c, c_dt) if direction > 0 else (1.0 / e, -f_c / e, c_dt / e)
    x = P.solve_sliding_node(x0, xm, xe, k1, k_eff, kq, c0, alpha, beta, c)
    t1 = k1 * max(0.0, xm - x)
    t2 = P.end_segment_tension_n(x - xe, k_eff, kq, c0)
    residual = t1 - alpha * t2 - beta - c * (x - x0)
    assert abs(residual) < 1e-6 * (1.0 + abs(c * (x - x0)) + t1 + t2)
