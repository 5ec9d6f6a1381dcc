"""An emulated rig microcontroller: speaks the wire protocol (rig/PROTOCOL.md)
on a pseudo-terminal, with a paced `SimRig` behind it as the plant.

The host opens `EmulatedDevice.path`, a stable symlink to the current pty
slave, as it would open /dev/ttyACM0. `unplug()` closes the pty master and
removes the symlink (the host's reads fail, as after pulling a USB cable);
`replug()` makes a new pty behind the same path. `reset()` restarts the
"firmware" (new plant, new boot id, unsolicited HELLO), `set_silent(True)`
kills the transmitter, `corrupt_fraction` flips that fraction of the bytes the
device sends and `corrupt_host_fraction` of those it receives, so every fault
the host must survive can be produced. (At 1 % byte errors a 400-byte
CONFIGURE survives one try in 55, so the host-to-device direction has its own
knob.)

One thread owns the plant and the pty: it wakes on host bytes (so commands are
answered at once) and every `poll_s` to forward the plant's telemetry.
"""
from __future__ import annotations

import dataclasses
import errno
import os
import select
import shutil
import tempfile
import threading
import time
import tty
from collections.abc import Callable
from pathlib import Path

import numpy as np

from rig import wire
from rig.config import ConfigError, RigConfig
from rig.interface import Fault, Rig, RigError, Sample, Setpoints, Status

WATCHDOG_S = 0.2  # no host frame for this long: drop to the safe state (PROTOCOL.md)
FIRMWARE = "exoconsole-emulator 1.0"
CAPABILITIES = ("telemetry_1khz", "setpoints", "display_angle_deg", "emulated")
_OUTBUF_LIMIT_BYTES = 64 * 1024  # beyond this telemetry is dropped, never a command reply


def _default_plant_factory(seed: int) -> Rig:
    from sim import SimRig  # the sim package is written alongside; import late

    return SimRig(seed=seed, realtime=True)


class EmulatedDevice:
    def __init__(
        self,
        seed: int = 0,
        *,
        corrupt_fraction: float = 0.0,
        corrupt_host_fraction: float = 0.0,
        protocol_version: tuple[int, int] = wire.PROTOCOL_VERSION,
        name: str = "exo-emulator",
        plant_factory: Callable[[int], Rig] | None = None,
        poll_s: float = 0.002,
        watchdog_s: float = WATCHDOG_S,
        keep_sent: bool = False,
    ) -> None:
        for label, f in (("corrupt_fraction", corrupt_fraction), ("corrupt_host_fraction", corrupt_host_fraction)):
            if not 0.0 <= f < 1.0:
                raise ValueError(f"{label} = {f!r}: accepted 0 to below 1")
        self.seed = seed
        self.corrupt_fraction = corrupt_fraction
        self.corrupt_host_fraction = corrupt_host_fraction
        self.protocol_version = protocol_version
        self.name = name
        self._plant_factory = plant_factory or _default_plant_factory
        self._poll_s = poll_s
        # The protocol's 200 ms by default. Tests that are not about the watchdog may
        # relax it: on a loaded machine a host process can be descheduled that long.
        self._watchdog_s = watchdog_s
        self._rng = np.random.default_rng([seed, 0x5EED])
        self._dir = Path(tempfile.mkdtemp(prefix="exoconsole-emu-"))
        self.path = str(self._dir / "ttyEMU0")
        self.pty_path = ""
        self._outbuf = bytearray()
        self._master: int | None = None
        self._slave: int | None = None
        self._lock = threading.Lock()  # guards the pty fds and the fault switches against the control methods
        self._thread: threading.Thread | None = None
        self._running = False
        self._silent = False
        self._reset_requested = False
        self._unplug_request: threading.Event | None = None
        # what a test or the CLI may read
        self.sent_samples: dict[int, Sample] | None = {} if keep_sent else None
        self.last_sample: Sample | None = None
        self.counters = {"frames_in": 0, "frames_out": 0, "telemetry_dropped": 0, "watchdog_trips": 0, "resets": 0,
                         "host_gap_max_ms": 0}
        self._warm_up()
        self._boot()

    # --- control, from any thread -----------------------------------------------------------------------------------
    def start(self) -> str:
        """Open the pty and serve in a background thread; returns the path to open."""
        self._plug()
        self._running = True
        self._thread = threading.Thread(target=self._serve, name="emulated-device", daemon=True)
        self._thread.start()
        return self.path

    def stop(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=5)
        self._unplug_fds()
        try:
            self._plant.close()
        finally:
            shutil.rmtree(self._dir, ignore_errors=True)

    def unplug(self) -> None:
        """Pull the cable: the host's next read fails; the device's watchdog trips."""
        if self._thread is None or not self._thread.is_alive():
            self._unplug_fds()
            return
        # The serving thread closes the fds itself: closed under its select(), a
        # reused fd number could be read as if it were still the pty.
        done = threading.Event()
        self._unplug_request = done
        done.wait(2.0)

    def replug(self) -> str:
        """Plug back in behind the same path."""
        self._plug()
        return self.path

    def reset(self) -> None:
        """Restart the firmware: plant, clock, configuration and arming are lost."""
        self._reset_requested = True

    def set_silent(self, silent: bool) -> None:
        """Kill (or revive) the transmitter; the device keeps receiving."""
        self._silent = silent

    @property
    def plugged(self) -> bool:
        return self._master is not None

    def __enter__(self) -> EmulatedDevice:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _warm_up(self) -> None:
        """Compile the plant's kernels now: a first configure takes about a second of
        JIT work, which would stall the device loop and look like a silent device."""
        spare = self._plant_factory(self.seed)
        spare.open()
        spare.configure(RigConfig())
        spare.samples(timeout_s=0.0)
        spare.close()

    # --- the pty ------------------------------------------------------------------------------------------------------
    def _plug(self) -> None:
        with self._lock:
            if self._master is not None:
                return
            master, slave = os.openpty()
            # Raw both ends: no echo, no line editing, no CR/LF translation, no ^C.
            tty.setraw(master)
            tty.setraw(slave)
            os.set_blocking(master, False)
            self.pty_path = os.ttyname(slave)
            link = Path(self.path)
            link.unlink(missing_ok=True)
            link.symlink_to(self.pty_path)
            self._master, self._slave = master, slave
            self._outbuf = bytearray()

    def _unplug_fds(self) -> None:
        with self._lock:
            Path(self.path).unlink(missing_ok=True)
            for fd in (self._master, self._slave):
                if fd is not None:
                    os.close(fd)
            self._master = self._slave = None
            self._outbuf = bytearray()

    # --- the firmware -------------------------------------------------------------------------------------------------
    def _boot(self) -> None:
        self._plant = self._plant_factory(self.seed)  # the same seed after a reset: the same "hardware"
        self._plant.open()
        # The plant runs from power-up, so its clock keeps pace with the wall clock
        # (a plant left unconfigured would catch up on the whole idle time at the
        # host's first configure, in one long stall). CONFIGURED is reported only
        # once the host has configured it.
        self._plant.configure(RigConfig())
        self._host_configured = False
        self.boot_id = int(self._rng.integers(0, 2**32))
        self._tx_seq = 0
        self._decoder = wire.Decoder()
        self._host_connected = False  # a HELLO came and the watchdog has not fired since
        self._last_host_frame_s = 0.0
        self._latched = Fault(0)  # faults the device adds on top of the plant's
        self._watchdog_fired = False  # since the last host session: reported in the next HELLO
        self._was_armed_when_fired = False
        self._armed = False
        self._reported_faults = 0  # fault bits already announced with a FAULT frame

    def _reboot(self) -> None:
        self._reset_requested = False
        try:
            self._plant.close()
        except RigError:
            pass
        self.counters["resets"] += 1
        self._boot()
        self._latched |= Fault.DEVICE_RESET
        self._send(self._hello())  # a real device announces itself at power-up

    def _hello(self) -> wire.DeviceHello:
        flags = (wire.HELLO_FLAG_WATCHDOG_FIRED if self._watchdog_fired else 0) | (
            wire.HELLO_FLAG_WAS_ARMED if self._was_armed_when_fired else 0)  # fmt: skip
        return wire.DeviceHello(self.protocol_version[0], self.protocol_version[1], self.boot_id, self._plant.now_us(),
                                flags, int(self._latched), self.name, FIRMWARE, CAPABILITIES)  # fmt: skip

    def _serve(self) -> None:
        next_poll = time.monotonic()
        while self._running:
            if self._reset_requested:
                self._reboot()
            if self._unplug_request is not None:
                self._unplug_fds()
                self._unplug_request.set()
                self._unplug_request = None
            master = self._master
            now = time.monotonic()
            wait_s = max(0.0, next_poll - now)
            if master is None:
                time.sleep(wait_s)
            else:
                try:
                    wlist = [master] if self._outbuf else []
                    readable, writable, _ = select.select([master], wlist, [], wait_s)
                    if readable:
                        self._receive(os.read(master, 65536))
                    if self._outbuf:
                        self._flush(master)
                except OSError as exc:  # unplugged under our feet (EBADF/EIO)
                    if exc.errno not in (errno.EBADF, errno.EIO, errno.EAGAIN):
                        raise
                    continue
            now = time.monotonic()
            if now >= next_poll:
                next_poll = now + self._poll_s
                self._step_plant()

    def _step_plant(self) -> None:
        samples = self._plant.samples(timeout_s=0.0)
        if self._host_connected and time.monotonic() - self._last_host_frame_s > self._watchdog_s:
            self._drain_input()  # judge by what is on the wire, not by when this thread got to read it
            if self._host_connected and time.monotonic() - self._last_host_frame_s > self._watchdog_s:
                self._trip_watchdog()
        for s in samples:
            faults = s.faults | int(self._latched)
            status = s.status if self._host_configured else s.status & ~Status.CONFIGURED
            if faults != s.faults or status != s.status:
                s = dataclasses.replace(s, status=int(status), faults=faults)
            self.last_sample = s
            if not self._host_connected:
                continue
            raised = faults & ~self._reported_faults
            self._reported_faults = faults
            if raised:
                self._send(wire.FaultReport(s.t_us, faults, s.status, f"fault raised: {Fault(raised).name}"))
            if len(self._outbuf) > _OUTBUF_LIMIT_BYTES:
                self.counters["telemetry_dropped"] += 1
                continue
            if self.sent_samples is not None:
                self.sent_samples[s.seq] = _as_float32(s)
            self._send(s)
        if samples:
            self._armed = bool(samples[-1].status & Status.ARMED)

    def _drain_input(self) -> None:
        master = self._master
        if master is None:
            return
        try:
            self._receive(os.read(master, 65536))
        except OSError:  # nothing waiting (EAGAIN), or unplugged
            pass

    def _trip_watchdog(self) -> None:
        self._host_connected = False
        self._watchdog_fired = True
        self._was_armed_when_fired = self._armed
        self.counters["watchdog_trips"] += 1
        self._plant.disarm()
        if self._armed:  # losing a host while disarmed is no fault: nothing had to be made safe
            self._latched |= Fault.HEARTBEAT_LOST
            self._send(wire.FaultReport(self._plant.now_us(), int(self._latched), int(Status.SAFE_STATE),
                                        "no host heartbeat for 200 ms: motor disabled"))  # fmt: skip

    def _receive(self, data: bytes) -> None:
        if not data:
            return
        for frame in self._decoder.feed(self._corrupt(data, self.corrupt_host_fraction)):
            self.counters["frames_in"] += 1
            self._handle(frame)

    def _handle(self, frame: wire.Frame) -> None:
        msg, seq = frame.message, frame.seq
        mtype = wire.message_type(msg)
        if mtype >= 0x80:
            return  # a device message from the host: ignore
        if isinstance(msg, wire.HostHello):
            self._send(self._hello())
            if msg.major != self.protocol_version[0]:
                self._nack(mtype, seq, wire.NackReason.VERSION,
                           f"device speaks protocol {self.protocol_version[0]}.{self.protocol_version[1]}, "
                           f"host asked for {msg.major}.{msg.minor}")  # fmt: skip
                return
            # Reported in this HELLO; from now on a host is listening again.
            self._host_connected = True
            self._last_host_frame_s = time.monotonic()
            self._watchdog_fired = self._was_armed_when_fired = False
            self._latched &= ~Fault.HEARTBEAT_LOST
            return
        if not self._host_connected:
            self._nack(mtype, seq, wire.NackReason.BAD_STATE, "no HELLO since power-up or since the watchdog fired")
            return
        now = time.monotonic()
        self.counters["host_gap_max_ms"] = max(self.counters["host_gap_max_ms"], int((now - self._last_host_frame_s) * 1e3))
        self._last_host_frame_s = now
        try:
            if isinstance(msg, wire.Configure):
                try:
                    config = RigConfig.from_dict(msg.config)
                except (ConfigError, TypeError, KeyError) as exc:
                    self._nack(mtype, seq, wire.NackReason.BAD_CONFIG, str(exc))
                    return
                self._plant.configure(config)
                self._host_configured = True
                self._latched &= ~Fault.DEVICE_RESET
            elif isinstance(msg, wire.Arm):
                if not self._host_configured:
                    self._nack(mtype, seq, wire.NackReason.BAD_STATE, "arm: configure the rig first")
                    return
                self._plant.arm()
                self._latched = Fault(0)
            elif isinstance(msg, wire.Disarm):
                self._plant.disarm()
            elif isinstance(msg, wire.Estop):
                self._plant.estop()
            elif isinstance(msg, wire.SetpointsMsg):
                try:
                    block = Setpoints(msg.kind, list(msg.t_us), list(msg.values))  # type: ignore[arg-type]
                except ValueError as exc:
                    self._nack(mtype, seq, wire.NackReason.BAD_SETPOINTS, str(exc))
                    return
                self._plant.set_setpoints(block)
        except RigError as exc:
            self._nack(mtype, seq, wire.NackReason.BAD_STATE, str(exc))
            return
        self._send(wire.Ack(int(mtype), seq, self._plant.now_us()))

    def _nack(self, mtype: int, seq: int, reason: wire.NackReason, text: str) -> None:
        self._send(wire.Nack(int(mtype), seq, int(reason), text))

    def _send(self, msg: wire.Message) -> None:
        if self._silent or self._master is None:
            return
        self._outbuf += self._corrupt(wire.encode(msg, self._tx_seq), self.corrupt_fraction)
        self._tx_seq = (self._tx_seq + 1) & 0xFFFF
        self.counters["frames_out"] += 1

    def _flush(self, master: int) -> None:
        try:
            n = os.write(master, self._outbuf)
        except BlockingIOError:
            return
        del self._outbuf[:n]

    def _corrupt(self, data: bytes, fraction: float) -> bytes:
        if fraction <= 0.0:
            return data
        buf = np.frombuffer(data, dtype=np.uint8).copy()
        hit = self._rng.random(buf.size) < fraction
        buf[hit] ^= self._rng.integers(1, 256, size=int(hit.sum()), dtype=np.uint8)
        return buf.tobytes()


def _as_float32(s: Sample) -> Sample:
    """The sample as the host will decode it (floats travel as float32)."""
    return wire.decode_all(wire.encode(s, 0))[0].message  # type: ignore[return-value]
