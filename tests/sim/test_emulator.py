"""The emulated device, spoken to byte by byte over its pseudo-terminal, and
compared with the in-process SimRig it wraps."""
from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import time
import tty
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from rig import wire
from rig.config import RigConfig
from rig.interface import Fault, Sample, Setpoints, Status
from rig.serial_rig import SerialRig
from sim import SimRig
from sim.emulator import EmulatedDevice

pytestmark = pytest.mark.timeout(60)


class Host:
    """A bare host: raw pty, the wire codec, nothing else."""

    def __init__(self, path: str) -> None:
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(self.fd)
        self.decoder = wire.Decoder()
        self.seq = 0

    def send(self, msg: wire.Message) -> int:
        seq = self.seq
        os.write(self.fd, wire.encode(msg, seq))
        self.seq += 1
        return seq

    def read(self, seconds: float) -> list[wire.Frame]:
        out: list[wire.Frame] = []
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            if select.select([self.fd], [], [], left)[0]:
                out += self.decoder.feed(os.read(self.fd, 65536))
        return out

    def reply_to(self, seq: int, seconds: float = 2.0) -> wire.Ack | wire.Nack:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            for f in self.read(0.02):
                if isinstance(f.message, (wire.Ack, wire.Nack)) and f.message.acked_seq == seq:
                    return f.message
        raise AssertionError(f"no reply to frame {seq}")

    def hello(self, major: int = wire.PROTOCOL_VERSION[0]) -> wire.DeviceHello:
        self.send(wire.HostHello(major, 0))
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            for f in self.read(0.02):
                if isinstance(f.message, wire.DeviceHello):
                    return f.message
        raise AssertionError("no DEVICE_HELLO")

    def close(self) -> None:
        os.close(self.fd)


@pytest.fixture
def device() -> Iterator[EmulatedDevice]:
    with EmulatedDevice(seed=2) as dev:
        yield dev


@pytest.fixture
def host(device: EmulatedDevice) -> Iterator[Host]:
    h = Host(device.path)
    yield h
    h.close()


def test_path_is_a_link_to_the_pty(device: EmulatedDevice) -> None:
    assert os.path.realpath(device.path) == device.pty_path and device.pty_path.startswith("/dev/pts/")


def test_commands_before_hello_are_refused(host: Host) -> None:
    reply = host.reply_to(host.send(wire.Arm()))
    assert isinstance(reply, wire.Nack) and reply.reason_code == wire.NackReason.BAD_STATE
    assert "HELLO" in reply.reason


def test_a_host_of_another_major_version_is_refused(host: Host) -> None:
    seq = host.send(wire.HostHello(3, 0))
    reply = host.reply_to(seq)
    assert isinstance(reply, wire.Nack) and reply.reason_code == wire.NackReason.VERSION
    assert "2.0" in reply.reason and "3.0" in reply.reason


def test_hello_configure_and_telemetry_at_the_configured_rate(host: Host) -> None:
    hello = host.hello()
    assert (hello.major, hello.minor) == wire.PROTOCOL_VERSION and hello.flags == 0
    bad = host.reply_to(host.send(wire.Configure({**RigConfig().to_dict(), "assistance": 2.0})))
    assert isinstance(bad, wire.Nack) and bad.reason_code == wire.NackReason.BAD_CONFIG and "assistance" in bad.reason
    ack = host.reply_to(host.send(wire.Configure(RigConfig(telemetry_rate_hz=500).to_dict())))
    assert isinstance(ack, wire.Ack) and ack.acked_type == wire.MsgType.CONFIGURE
    frames = []
    for _ in range(20):  # keep the watchdog fed while counting
        host.send(wire.Heartbeat(0))
        frames += host.read(0.05)
    ts = np.array([f.message.t_us for f in frames if isinstance(f.message, Sample)])
    assert ts.size > 100
    assert np.all(np.diff(ts) == 2000)  # 500 Hz on the rig clock, none lost


def test_the_watchdog_drops_to_safe_state_and_reports_it_on_reconnect(host: Host) -> None:
    host.hello()
    assert isinstance(host.reply_to(host.send(wire.Configure(RigConfig(telemetry_rate_hz=200).to_dict()))), wire.Ack)
    assert isinstance(host.reply_to(host.send(wire.Arm())), wire.Ack)
    frames = host.read(1.0)  # the host falls silent
    faults = [f.message for f in frames if isinstance(f.message, wire.FaultReport)]
    assert faults and faults[0].faults & Fault.HEARTBEAT_LOST and faults[0].status & Status.SAFE_STATE
    after = [f for f in frames[frames.index(next(f for f in frames if f.message is faults[0])):] if isinstance(f.message, Sample)]
    assert len(after) <= 2  # streaming stopped with the watchdog
    hello = host.hello()
    assert hello.flags & wire.HELLO_FLAG_WATCHDOG_FIRED and hello.flags & wire.HELLO_FLAG_WAS_ARMED
    assert hello.faults & Fault.HEARTBEAT_LOST
    samples = [f.message for f in host.read(0.1) if isinstance(f.message, Sample)]
    assert samples and not samples[-1].status & Status.ARMED and not samples[-1].faults & Fault.HEARTBEAT_LOST


def test_a_host_that_leaves_while_disarmed_leaves_no_fault(host: Host) -> None:
    host.hello()
    host.reply_to(host.send(wire.Configure(RigConfig().to_dict())))
    host.read(0.5)  # the host goes away while disarmed
    hello = host.hello()
    assert hello.flags & wire.HELLO_FLAG_WATCHDOG_FIRED and not hello.flags & wire.HELLO_FLAG_WAS_ARMED
    assert hello.faults == 0


def test_display_angle_setpoints_reach_the_plant(host: Host) -> None:
    host.hello()
    host.reply_to(host.send(wire.Configure(RigConfig(end_effector="suit", controller="unpowered").to_dict())))
    t0 = host.reply_to(host.send(wire.Heartbeat(0))).t_us
    reply = host.reply_to(host.send(wire.SetpointsMsg("display_angle_deg", (t0 + 10_000, t0 + 500_000), (30.0, 60.0))))
    assert isinstance(reply, wire.Ack)
    bad = host.reply_to(host.send(wire.SetpointsMsg("force_n", (t0, t0 + 1), (float("nan"), 1.0))))
    assert isinstance(bad, wire.Nack)


# --- the same run through the wire and in process --------------------------------------------------------------------
STEP_N = 40.0
CONFIG = RigConfig(controller="DF", telemetry_rate_hz=1000, end_effector="fixed")
# Over the link the plant is the same seeded SimRig; what differs is when (on the rig
# clock) configure and arm land, and float32 on the wire. Stated tolerance: after the
# step, the force traces agree to within 5 % of the step RMS and 2 % in the mean.
RMS_TOLERANCE_N = 0.05 * STEP_N
MEAN_TOLERANCE_N = 0.02 * STEP_N


def _step_setpoints(arm_t_us: int) -> Setpoints:
    t = arm_t_us + 200_000 + np.arange(1500, dtype=np.int64) * 1000
    return Setpoints("force_n", t, np.where(t < arm_t_us + 400_000, 5.0, STEP_N))


def test_a_run_over_the_wire_matches_the_in_process_sim() -> None:
    seed = 11
    with EmulatedDevice(seed=seed, watchdog_s=1.0) as dev, SerialRig(dev.path) as rig:
        rig.configure(CONFIG)
        rig.arm()
        serial: list[Sample] = []
        while not any(s.status & Status.ARMED for s in serial):
            serial += rig.samples(0.05)
        arm_t_us = next(s.t_us for s in serial if s.status & Status.ARMED)
        block = _step_setpoints(arm_t_us)
        rig.set_setpoints(block)
        while serial[-1].t_us < block.t_us[-1]:
            serial += rig.samples(0.05)
        stats = rig.link_stats()
    assert stats.frames_lost == 0

    sim = SimRig(seed=seed, realtime=False)
    sim.open()
    sim.configure(CONFIG)  # the emulated plant's clock also starts running at its configure
    local = sim.advance(arm_t_us // 1000 - 1)
    sim.arm()
    sim.set_setpoints(block)
    local += sim.advance(int(block.t_us[-1] - arm_t_us) // 1000 + 2)

    def trace(samples: list[Sample]) -> dict[int, float]:
        return {s.t_us: s.force_n for s in samples if block.t_us[0] <= s.t_us <= block.t_us[-1]}

    a, b = trace(serial), trace(local)
    common = sorted(set(a) & set(b))
    assert len(common) > 1000
    fa, fb = np.array([a[t] for t in common]), np.array([b[t] for t in common])
    after_step = np.array(common) >= arm_t_us + 600_000
    rms = float(np.sqrt(np.mean((fa[after_step] - fb[after_step]) ** 2)))
    assert rms < RMS_TOLERANCE_N, f"force RMS difference {rms:.2f} N"
    assert abs(fa[after_step].mean() - fb[after_step].mean()) < MEAN_TOLERANCE_N
    assert abs(fa[after_step].mean() - STEP_N) < 0.25 * STEP_N  # and it is a step response at all


def test_a_plant_fault_is_announced_with_a_fault_frame(host: Host) -> None:
    host.hello()
    cfg = RigConfig(controller="DF", force_limit_n=15.0, telemetry_rate_hz=200)
    assert isinstance(host.reply_to(host.send(wire.Configure(cfg.to_dict()))), wire.Ack)
    t0 = host.reply_to(host.send(wire.Arm())).t_us
    host.send(wire.SetpointsMsg("force_n", (t0 + 20_000,), (60.0,)))
    reports: list[wire.FaultReport] = []
    for _ in range(20):
        host.send(wire.Heartbeat(0))
        reports += [f.message for f in host.read(0.05) if isinstance(f.message, wire.FaultReport)]
    assert reports and reports[0].faults & Fault.FORCE_LIMIT and "FORCE_LIMIT" in reports[0].text
    assert sum("FORCE_LIMIT" in r.text for r in reports) == 1  # announced once, not per sample


# --- a headless protocol run through `exoconsole run --rig serial` -------------------------------------------------
SHORT_RAMP = """
description = "one short bench ramp (test)"
kind = "bench"
end_effector = "fixed"
[conditions]
names = ["DF"]
order = "fixed"
[[blocks]]
name = "ramp"
trial = "ramp"
repetitions = 1
[blocks.reference]
peak_n = 90
rate_n_s = 45
lead_s = 0.5
hold_s = 0.5
rest_s = 0.5
pretension_n = 5
"""
# Sheath stick-slip is chaotic (DESIGN.md): single traces diverge, statistics agree.
# Stated tolerance for one ramp: RMSE within 20 % of the in-process run's.
RAMP_RMSE_TOLERANCE = 0.20


def _run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "console.cli", *args], capture_output=True, text=True, timeout=120)


def _ramp_rmse_n(*outs: Path) -> list[float]:
    """The ramp RMSE of the one trial archived in each folder (one `analyze` call for all)."""
    files = [next(out.glob("*.mcap")) for out in outs]
    r = _run_cli("analyze", "--json", *map(str, files))
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    session_of = {Path(s["path"]).resolve(): s["session"] for s in report["sessions"]}
    rmse = []
    for f in files:
        (trial,) = [t for t in report["trials"] if t["session"] == session_of[f.resolve()]]
        assert trial["status"] == "completed"
        rmse.append(float(trial["metrics"]["ramp_rmse_n"]))
    return rmse


def test_a_protocol_run_over_the_serial_link_matches_the_sim(tmp_path: Path) -> None:
    protocol = tmp_path / "short-ramp.toml"
    protocol.write_text(SHORT_RAMP)
    common = ("--protocol", str(protocol), "--participant", "T01", "--seed", "4")
    r = _run_cli("run", "--rig", "sim", *common, "--out", str(tmp_path / "sim"))
    assert r.returncode == 0, r.stderr
    with EmulatedDevice(seed=4, watchdog_s=1.0) as dev:  # relaxed: a loaded machine may stall the CLI 200 ms
        r = _run_cli("run", "--rig", "serial", "--port", dev.path, *common, "--out", str(tmp_path / "serial"))
    assert r.returncode == 0, r.stderr
    in_process, over_wire = _ramp_rmse_n(tmp_path / "sim", tmp_path / "serial")
    assert abs(over_wire - in_process) <= RAMP_RMSE_TOLERANCE * in_process, (over_wire, in_process)
