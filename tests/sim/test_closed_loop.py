"""Closed-loop behaviour on the simulated rig, described rather than tuned:
assistance holds a relaxed arm, every controller tracks a slow bench ramp,
the e-stop drops the force to pretension, the calibration sweep moves the arm."""
from __future__ import annotations

import numpy as np
import pytest

from rig import RigConfig, Setpoints, Status
from rig.config import Anthropometrics, CableGeometry
from rig.ga_model import geometric_ga_model
from sim import SimRig
from sim import plant as P

GA = geometric_ga_model(Anthropometrics(), CableGeometry())


def run_rows(rig: SimRig, seconds: float) -> np.ndarray:
    rows = []
    end = rig.now_us() + int(seconds * 1e6)
    while rig.now_us() < end:
        rig.samples()
        rows.append(rig.last_rows)
    return np.concatenate(rows)


def suit_rig(controller: str, angle_deg: float, assistance: float = 1.0, participant: bool = False, seed: int = 0) -> SimRig:
    rig = SimRig(seed=seed, initial_angle_deg=angle_deg, participant=participant)
    rig.open()
    ref = "ga_model" if controller in ("DF", "DFF", "IF") else "setpoint"
    rig.configure(RigConfig(controller=controller, reference_source=ref, ga_model=GA, assistance=assistance, end_effector="suit"))
    rig.arm()
    return rig


def test_if_at_full_assistance_keeps_a_relaxed_arm_near_where_it_was_put():
    held = run_rows(suit_rig("IF", 60.0), 2.0)[:, P.R_TRUE_ANGLE_DEG]
    assert np.max(np.abs(held - 60.0)) < 10.0
    # without the rig the same arm falls
    fallen = run_rows(suit_rig("unpowered", 60.0), 2.0)[:, P.R_TRUE_ANGLE_DEG]
    assert np.min(fallen) < 20.0


@pytest.mark.parametrize("controller", ["DF", "DFF", "IF"])
def test_every_controller_tracks_a_slow_bench_ramp(controller):
    rig = SimRig(seed=3)
    rig.open()
    rig.configure(RigConfig(controller=controller, telemetry_rate_hz=200))
    rig.arm()
    t_us = np.arange(0, 12_000_000, 10_000)
    ramp = np.clip(5.0 + 10.0 * (t_us * 1e-6 - 1.0), 5.0, 105.0)  # 10 N/s from 5 to 105 N
    rig.set_setpoints(Setpoints("force_n", t_us, ramp))
    rows = run_rows(rig, 12.0)
    t = rows[:, P.R_T_US] * 1e-6
    force, ref = rows[:, P.R_FORCE_N], rows[:, P.R_FORCE_REF_N]
    on_ramp = (t > 2.0) & (t < 11.0)
    rmse = np.sqrt(np.mean((force[on_ramp] - ref[on_ramp]) ** 2))
    assert rmse < 8.0, f"{controller}: ramp RMSE {rmse:.1f} N"
    assert np.corrcoef(force[on_ramp], ref[on_ramp])[0, 1] > 0.98
    assert np.all(force < 150.0)


def test_admittance_tracks_the_ramp_better_than_direct_force():
    """The prototype's finding, from physics: the amplifier's speed loop damps the
    motor-mass/cable mode and rejects sheath friction; current mode does neither."""
    rmse = {}
    for controller in ("DF", "IF"):
        rig = SimRig(seed=5)
        rig.open()
        rig.configure(RigConfig(controller=controller))
        rig.arm()
        t_us = np.arange(0, 8_000_000, 10_000)
        rig.set_setpoints(Setpoints("force_n", t_us, np.clip(5.0 + 50.0 * (t_us * 1e-6 - 1.0), 5.0, 155.0)))
        rows = run_rows(rig, 5.0)
        on = (rows[:, P.R_T_US] > 1.2e6) & (rows[:, P.R_T_US] < 4.0e6)
        rmse[controller] = np.sqrt(np.mean((rows[on, P.R_FORCE_N] - rows[on, P.R_FORCE_REF_N]) ** 2))
    assert rmse["IF"] < rmse["DF"] / 2.0, rmse


@pytest.mark.parametrize("controller", ["DF", "IF"])
def test_estop_drops_the_force_to_pretension(controller):
    rig = SimRig(seed=1)
    rig.open()
    rig.configure(RigConfig(controller=controller, telemetry_rate_hz=1000))
    rig.arm()
    rig.set_setpoints(Setpoints("force_n", np.array([0]), np.array([100.0])))
    before = run_rows(rig, 2.0)
    assert before[-1, P.R_FORCE_N] > 80.0
    rig.estop()
    after = run_rows(rig, 1.0)
    status = int(after[0, P.R_STATUS])
    assert status & Status.ESTOP and status & Status.SAFE_STATE and after[0, P.R_CMD_FORCE_N] == 0.0
    # within half a second the force is down at pretension level: what the sheath's friction holds
    late = after[500:, P.R_FORCE_N]
    assert np.all(late < 15.0)


def test_calibration_sweep_lifts_the_relaxed_arm_and_lowers_it():
    rig = suit_rig("position", 10.0, participant=True)
    t_us = np.arange(0, 21_000_000, 10_000)
    phase = (t_us * 1e-6) % 10.0
    sweep = np.where(phase < 5.0, 10.0 + 16.0 * phase, 90.0 - 16.0 * (phase - 5.0))
    rig.set_setpoints(Setpoints("angle_deg", t_us, sweep))
    rows = run_rows(rig, 20.0)
    t = rows[:, P.R_T_US] * 1e-6
    angle = rows[:, P.R_TRUE_ANGLE_DEG]
    ref = np.interp(t, t_us * 1e-6, sweep)
    assert np.max(angle) > 75.0 and np.min(angle[t > 10.0]) < 25.0
    assert np.sqrt(np.mean((angle[t > 10.0] - ref[t > 10.0]) ** 2)) < 10.0
    lifting = (t > 10.0) & (t % 10.0 < 5.0) & (angle > 40.0) & (angle < 60.0)
    lowering = (t > 10.0) & (t % 10.0 > 5.0) & (angle > 40.0) & (angle < 60.0)
    # hysteresis of the sheath: more force to lift the arm than to let it down
    assert rows[lifting, P.R_FORCE_N].mean() > rows[lowering, P.R_FORCE_N].mean()
