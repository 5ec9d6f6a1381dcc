"""SimRig as a `rig.Rig`: lifecycle, telemetry stream, setpoint queues,
status and fault bits, e-stop from another thread, reproducibility."""
from __future__ import annotations

import dataclasses
import threading

import numpy as np
import pytest

from rig import Fault, Rig, RigConfig, RigError, Setpoints, Status
from rig.config import Anthropometrics, CableGeometry, ControllerGains
from rig.ga_model import geometric_ga_model
from sim import SimRig


def run_for(rig: SimRig, seconds: float) -> list:
    out = []
    end = rig.now_us() + int(seconds * 1e6)
    while rig.now_us() < end:
        out += rig.samples()
    return out


def opened(config: RigConfig, **kw) -> SimRig:
    rig = SimRig(**kw)
    rig.open()
    rig.configure(config)
    return rig


@pytest.mark.parametrize("kw", [{"seed": -1}, {"seed": 1.5}, {"chunk_s": 0.0}])
def test_bad_construction_is_refused_with_the_value_named(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        SimRig(**kw)


def test_is_a_rig_and_needs_open_before_samples():
    rig = SimRig()
    assert isinstance(rig, Rig)
    with pytest.raises(RigError):
        rig.samples()
    with pytest.raises(RigError):
        rig.arm()
    info = rig.open()
    assert info.name == "sim"
    assert rig.samples() == []  # not configured: nothing to report yet
    rig.close()
    rig.close()  # idempotent


@pytest.mark.parametrize("rate_hz", [200, 1000, 300])
def test_telemetry_rate_sequence_and_clock(rate_hz):
    rig = opened(RigConfig(controller="DF", telemetry_rate_hz=rate_hz), chunk_s=0.05)
    s = run_for(rig, 1.0)
    assert len(s) == pytest.approx(rate_hz, abs=1)
    assert [x.seq for x in s] == list(range(len(s)))
    t = np.array([x.t_us for x in s])
    assert np.all(np.diff(t) > 0)
    assert abs(np.mean(np.diff(t)) - 1e6 / rate_hz) < 1e6 / rate_hz * 0.01
    assert rig.now_us() == 1_000_000


def test_status_bits_follow_arming_and_the_amplifier_mode():
    rig = opened(RigConfig(controller="IF"))
    s = rig.samples()[-1]
    assert s.status & Status.CONFIGURED and not s.status & Status.ARMED and s.status & Status.SAFE_STATE
    rig.arm()
    s = rig.samples()[-1]
    assert s.status & Status.ARMED and s.status & Status.SPEED_MODE and not s.status & Status.SAFE_STATE
    rig.disarm()
    s = rig.samples()[-1]
    assert not s.status & Status.ARMED and s.status & Status.SAFE_STATE
    rig.configure(RigConfig(controller="DF"))
    rig.arm()
    assert rig.samples()[-1].status & Status.FORCE_MODE


def test_configure_while_armed_allows_only_assistance_and_gains():
    rig = opened(RigConfig(controller="DF"))
    rig.arm()
    rig.configure(RigConfig(controller="DF", assistance=0.5, gains=ControllerGains(p=0.5, i=10.0)))
    with pytest.raises(RigError, match="disarm"):
        rig.configure(RigConfig(controller="IF"))


def test_setpoints_zero_order_hold_and_a_new_block_replaces_queued_ones():
    # open_force: the command is the setpoint, so telemetry shows what the rig plays back
    rig = opened(RigConfig(controller="open_force", telemetry_rate_hz=1000))
    rig.arm()
    rig.set_setpoints(Setpoints("force_n", np.array([0, 100_000, 200_000]), np.array([10.0, 20.0, 30.0])))
    # replaces the 30 N at 200 ms (at/after its first stamp 150 ms), keeps 10 and 20
    rig.set_setpoints(Setpoints("force_n", np.array([150_000, 250_000]), np.array([40.0, 50.0])))
    s = run_for(rig, 0.4)
    cmd = {x.t_us: x.command_force_n for x in s}
    assert cmd[50_000] == 10.0 and cmd[120_000] == 20.0 and cmd[180_000] == 40.0 and cmd[220_000] == 40.0
    assert cmd[300_000] == 50.0
    starved = [bool(x.status & Status.SETPOINT_STARVED) for x in s]
    assert not any(starved[:250]) and all(starved[260:])


def test_estop_from_another_thread_reaches_the_safe_state_at_once():
    rig = opened(RigConfig(controller="DF", telemetry_rate_hz=1000))
    rig.arm()
    rig.set_setpoints(Setpoints("force_n", np.array([0]), np.array([100.0])))
    run_for(rig, 1.0)
    t = threading.Thread(target=rig.estop)
    t.start()
    t.join()
    s = rig.samples()
    assert s[0].status & Status.ESTOP and s[0].status & Status.SAFE_STATE
    # motor disabled from the first control period on
    assert s[0].command_force_n == 0.0 and not s[0].status & (Status.FORCE_MODE | Status.SPEED_MODE)
    # latched through disarm; arm clears it
    rig.disarm()
    assert rig.samples()[-1].status & Status.ESTOP
    rig.arm()
    assert not rig.samples()[-1].status & Status.ESTOP


def test_force_limit_trip_is_flagged_and_drops_to_safe_state():
    # the speed controller reels in against the fixed point: nothing but the trip stops the force rising
    rig = opened(RigConfig(controller="speed", force_limit_n=60.0, telemetry_rate_hz=1000))
    rig.arm()
    rig.set_setpoints(Setpoints("cable_speed_m_s", np.array([0]), np.array([0.01])))
    s = run_for(rig, 2.0)
    tripped = [x for x in s if x.faults & Fault.FORCE_LIMIT]
    assert tripped, "the force limit never tripped"
    after = [x for x in s if x.t_us > tripped[0].t_us]
    assert all(x.status & Status.SAFE_STATE and x.command_speed_m_s == 0.0 for x in after)
    assert max(x.force_n for x in s) < 120.0


def _suit_run(seed: int, chunk_s: float) -> np.ndarray:
    ga = geometric_ga_model(Anthropometrics(), CableGeometry())
    rig = opened(RigConfig(controller="IF", reference_source="ga_model", ga_model=ga, end_effector="suit"), seed=seed, chunk_s=chunk_s)
    rig.arm()
    t = np.arange(0, 4_000_000, 10_000)
    rig.set_setpoints(Setpoints("display_angle_deg", t, 50.0 + 40.0 * np.sin(2 * np.pi * 0.3 * t * 1e-6)))
    s = run_for(rig, 3.0)
    return np.array([[x.t_us, x.angle_deg, x.force_n, x.force_ref_n, x.command_speed_m_s, x.faults] for x in s])


def test_same_seed_same_telemetry_bit_for_bit_whatever_the_chunking():
    a = _suit_run(7, 0.05)
    b = _suit_run(7, 0.05)
    c = _suit_run(7, 0.02)
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() == c.tobytes()
    d = _suit_run(8, 0.05)
    assert a.tobytes() != d.tobytes()


def test_paced_rig_never_runs_ahead_of_the_wall_clock():
    import time

    rig = SimRig(realtime=True)
    t0 = time.monotonic()
    rig.open()
    rig.configure(RigConfig(controller="DF"))
    rig.arm()
    got = []
    for _ in range(5):
        got += rig.samples(timeout_s=0.05)
        assert rig.now_us() <= (time.monotonic() - t0) * 1e6 + 1000
    assert got, "a paced rig delivered no samples in 5 calls"


def test_a_fitted_model_keeps_the_body_and_its_state():
    anthro = Anthropometrics(body_mass_kg=90.0, height_m=1.9)
    ga = geometric_ga_model(anthro, CableGeometry(a_m=0.1, b_m=0.22))
    rig = opened(RigConfig(controller="IF", reference_source="ga_model", ga_model=ga, end_effector="suit"))
    rig.arm()
    run_for(rig, 0.5)
    plant_before = rig._plant_p.copy()
    t_before = rig.now_us()
    fitted = dataclasses.replace(ga, kind="fitted", fitted_params=(60.0, 0.5, 0.3, 0.3, 1.0, 0.5), anthropometrics=None,
                                 geometry=CableGeometry())  # fmt: skip
    rig.disarm()
    rig.configure(RigConfig(controller="IF", reference_source="ga_model", ga_model=fitted, end_effector="suit"))
    np.testing.assert_array_equal(rig._plant_p, plant_before)
    assert rig.now_us() == t_before


def test_tying_the_cable_on_after_an_unpowered_condition_takes_up_slack_without_a_jump():
    ga = geometric_ga_model(Anthropometrics(), CableGeometry())
    rig = opened(RigConfig(controller="unpowered", reference_source="ga_model", ga_model=ga, end_effector="suit",
                           telemetry_rate_hz=1000), initial_angle_deg=40.0)  # fmt: skip
    rig.arm()
    t = np.arange(0, 3_000_000, 10_000)
    rig.set_setpoints(Setpoints("display_angle_deg", t, np.full(t.size, 40.0)))
    untethered = run_for(rig, 1.0)
    assert max(abs(x.force_n) for x in untethered) < 1.0  # nothing on the load cell
    rig.disarm()
    rig.configure(RigConfig(controller="DF", reference_source="ga_model", ga_model=ga, end_effector="suit", telemetry_rate_hz=1000))
    rig.arm()
    tied = run_for(rig, 1.0)
    assert not any(x.faults & (Fault.SPEED_LIMIT | Fault.FORCE_LIMIT) for x in tied)
    assert abs(tied[0].cable_speed_m_s) < 0.02 and abs(tied[1].cable_speed_m_s) < 0.05  # no encoder jump
    assert np.mean([x.force_n for x in tied[-200:]]) > 5.0  # now carrying the assistance


def test_motor_force_exceeds_the_load_cell_by_the_sheath_friction_while_pulling():
    # speed mode lifts the 500 g weight: the motor's force at the spool pays for the weight and the friction
    rig = opened(RigConfig(controller="speed", end_effector="friction_weight", telemetry_rate_hz=1000))
    rig.arm()
    rig.set_setpoints(Setpoints("cable_speed_m_s", np.array([0]), np.array([0.05])))
    s = run_for(rig, 0.6)
    steady = [x for x in s if x.t_us - s[0].t_us > 300_000]
    friction_n = np.mean([x.motor_force_n - x.force_n for x in steady])
    assert np.mean([x.cable_speed_m_s for x in steady]) == pytest.approx(0.05, rel=0.05)
    assert np.mean([x.force_n for x in steady]) == pytest.approx(0.5 * 9.81, abs=1.0)
    assert 2.0 < friction_n < 20.0  # a few N of capstan, Coulomb and viscous friction, not 0 and not the force limit
    assert all(x.command_force_n == 0.0 for x in steady)  # speed mode: the command says nothing about the force
