"""SerialRig against the emulated device on a real pseudo-terminal: the
handshake, commands, telemetry, and every fault the link must survive.

Deadlines below are generous liveness bounds for a loaded machine, not timing
requirements (those are in tests/perf/bench_serial.py)."""
from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from rig.config import RigConfig
from rig.interface import Fault, LinkLost, RigError, Sample, Setpoints, Status
from rig.serial_rig import SerialRig
from sim.emulator import EmulatedDevice

pytestmark = pytest.mark.timeout(60)
CONFIG = RigConfig(controller="DF", telemetry_rate_hz=1000, end_effector="fixed")
# The device's watchdog is the protocol's 200 ms in the watchdog tests (tests/sim/test_emulator.py);
# here a host process descheduled that long on a loaded machine must not fail a test about something else.
RELAXED_WATCHDOG_S = 1.0


@pytest.fixture
def device() -> Iterator[EmulatedDevice]:
    with EmulatedDevice(seed=3, keep_sent=True, watchdog_s=RELAXED_WATCHDOG_S) as dev:
        yield dev


@pytest.fixture
def rig(device: EmulatedDevice) -> Iterator[SerialRig]:
    r = SerialRig(device.path)
    r.open()
    yield r
    r.close()


def _collect(rig: SerialRig, seconds: float) -> list[Sample]:
    out: list[Sample] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        out += rig.samples(0.05)
    return out


def _until(cond: Callable[[], bool], within_s: float = 5.0) -> bool:
    end = time.monotonic() + within_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def _until_link_lost(rig: SerialRig, within_s: float = 5.0) -> LinkLost:
    end = time.monotonic() + within_s
    while time.monotonic() < end:
        try:
            rig.samples(0.05)
        except LinkLost as exc:
            return exc
    raise AssertionError(f"no LinkLost within {within_s} s")


def _until_reconnected(rig: SerialRig, within_s: float = 5.0) -> list[Sample]:
    """Wait until the link is back, then return the next telemetry."""
    end = time.monotonic() + within_s
    while time.monotonic() < end:
        try:
            rig.samples(0.05)
        except LinkLost:
            continue
        if rig.link_stats().connected:
            break
    assert rig.link_stats().connected, f"not reconnected within {within_s} s"
    while not (s := rig.samples(0.05)):
        pass
    return s


def _arm_with_force(rig: SerialRig, force_n: float = 40.0) -> None:
    rig.configure(CONFIG)
    rig.arm()
    t0 = rig.now_us() + 50_000
    rig.set_setpoints(Setpoints("force_n", np.arange(4000, dtype=np.int64) * 1000 + t0, np.full(4000, force_n)))


def _device_safe(device: EmulatedDevice) -> bool:
    s = device.last_sample
    return s is not None and (not s.status & Status.ARMED or bool(s.status & (Status.ESTOP | Status.SAFE_STATE)))


def test_handshake_reports_the_device(rig: SerialRig) -> None:
    info = rig.open()  # idempotent
    assert info.name == "exo-emulator" and info.protocol_version == "2.0"
    assert "telemetry_1khz" in info.capabilities
    assert rig.link_stats().connected


def test_telemetry_flows_in_order_on_the_rig_clock(rig: SerialRig, device: EmulatedDevice) -> None:
    _arm_with_force(rig)
    samples = _collect(rig, 1.0)
    assert len(samples) > 300
    seqs = np.array([s.seq for s in samples])
    assert np.all(np.diff(seqs) == 1)
    assert all(device.sent_samples[s.seq] == s for s in samples)
    assert samples[-1].status & Status.ARMED
    # the host's estimate of the rig clock agrees with the telemetry stamps
    assert abs(rig.now_us() - samples[-1].t_us) < 200_000
    stats = rig.link_stats()
    assert stats.crc_errors == 0 and stats.frames_lost == 0 and stats.rtt_ms > 0


def test_a_refused_command_is_a_clear_error(rig: SerialRig) -> None:
    rig.configure(CONFIG)
    rig.arm()
    with pytest.raises(RigError, match="refused CONFIGURE"):
        rig.configure(RigConfig(controller="IF", telemetry_rate_hz=1000))
    rig.disarm()
    rig.configure(RigConfig(controller="IF", telemetry_rate_hz=1000))


def test_estop_from_another_thread_reaches_the_safe_state(rig: SerialRig) -> None:
    _arm_with_force(rig)
    _collect(rig, 0.2)
    threading.Thread(target=rig.estop).start()
    assert _until(lambda: any(s.status & Status.ESTOP for s in rig.samples(0.05)))


def test_wrong_protocol_version_is_refused_by_name() -> None:
    with EmulatedDevice(protocol_version=(3, 1)) as dev:
        with pytest.raises(RigError, match=r"mismatch.*speaks 3\.1.*console speaks 2\.x"):
            SerialRig(dev.path).open()
        # the port was released: a second attempt gets the same clear answer
        with pytest.raises(RigError, match="mismatch"):
            SerialRig(dev.path).open()


def test_a_missing_port_and_a_mute_port_are_clear_errors(tmp_path) -> None:
    with pytest.raises(RigError, match="cannot open serial port"):
        SerialRig(str(tmp_path / "ttyNONE")).open()
    master, slave = os.openpty()  # a pty nobody answers on
    try:
        with pytest.raises(RigError, match="no HELLO"):
            SerialRig(os.ttyname(slave), handshake_timeout_s=0.3).open()
    finally:
        os.close(master)
        os.close(slave)


def test_unplug_mid_trial_is_safe_told_and_recovers(rig: SerialRig, device: EmulatedDevice) -> None:
    _arm_with_force(rig)
    before = _collect(rig, 0.3)
    assert before[-1].status & Status.ARMED and not _device_safe(device)
    device.unplug()
    lost = _until_link_lost(rig)
    assert "lost" in str(lost) and not rig.link_stats().connected
    assert _until(lambda: _device_safe(device))  # the device's watchdog disabled the motor
    with pytest.raises(LinkLost):
        rig.arm()
    device.replug()
    after = _until_reconnected(rig)
    assert rig.link_stats().reconnects == 1
    assert "watchdog fired while armed" in rig.reconnect_report
    assert not after[-1].status & Status.ARMED  # not re-armed behind the caller's back
    assert not after[-1].faults & Fault.HEARTBEAT_LOST  # told once, in the HELLO; the telemetry is clean again
    assert after[-1].status & Status.CONFIGURED  # the configuration was sent again
    rig.arm()
    assert _until(lambda: any(s.status & Status.ARMED for s in rig.samples(0.05)))


def test_a_silent_device_is_detected_and_stopped(rig: SerialRig, device: EmulatedDevice) -> None:
    _arm_with_force(rig)
    _collect(rig, 0.2)
    assert not _device_safe(device)
    device.set_silent(True)
    lost = _until_link_lost(rig)
    assert "silent" in str(lost)
    assert _until(lambda: _device_safe(device))  # the host's e-stop (or the watchdog) stopped it
    device.set_silent(False)
    _until_reconnected(rig)
    assert rig.link_stats().connected and rig.link_stats().reconnects == 1


def test_a_device_reset_is_reported_and_the_rig_reconfigured(rig: SerialRig, device: EmulatedDevice) -> None:
    _arm_with_force(rig)
    _collect(rig, 0.2)
    device.reset()
    lost = _until_link_lost(rig)
    assert "restarted" in str(lost)
    after = _until_reconnected(rig)
    assert "restarted" in rig.reconnect_report
    assert after[-1].status & Status.CONFIGURED and not after[-1].status & Status.ARMED
    assert after[-1].t_us < 2_000_000  # the rig clock restarted with the device
    rig.arm()
    rig.disarm()


def test_one_percent_corrupted_bytes_lose_frames_but_accept_no_bad_one() -> None:
    with EmulatedDevice(seed=5, corrupt_fraction=0.01, keep_sent=True, watchdog_s=RELAXED_WATCHDOG_S) as dev, SerialRig(dev.path) as rig:
        _arm_with_force(rig)
        samples = _collect(rig, 2.0)
        stats = rig.link_stats()
        assert samples and all(dev.sent_samples[s.seq] == s for s in samples)
        assert stats.crc_errors + stats.extra["framing_errors"] + stats.extra["bad_lengths"] > 0
        assert stats.frames_lost > 0 and stats.connected


def test_small_commands_get_through_one_percent_corruption_towards_the_device() -> None:
    with EmulatedDevice(seed=6, corrupt_host_fraction=0.01, watchdog_s=RELAXED_WATCHDOG_S) as dev, SerialRig(dev.path) as rig:
        try:
            rig.configure(CONFIG)  # 400 bytes of JSON: may well not get through
        except LinkLost:
            dev.corrupt_host_fraction = 0.0  # ... and then the caller is told; configure on a clean line
            assert _until(lambda: rig.link_stats().connected)
            rig.configure(CONFIG)
            dev.corrupt_host_fraction = 0.01
        for _ in range(10):
            rig.arm()
            rig.disarm()
        assert _until(lambda: any(not s.status & Status.ARMED for s in rig.samples(0.05)))
        assert rig.link_stats().connected and dev.counters["watchdog_trips"] == 0


def test_close_is_clean_and_idempotent(device: EmulatedDevice) -> None:
    rig = SerialRig(device.path)
    rig.open()
    rig.configure(CONFIG)
    rig.arm()
    n_threads = threading.active_count()
    rig.close()
    rig.close()
    assert threading.active_count() <= n_threads - 2
    assert _until(lambda: _device_safe(device))
    with pytest.raises(RigError, match="not open"):
        rig.samples(0.01)
