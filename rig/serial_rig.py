"""`SerialRig`: the real rig (or `exoconsole emulate`) over a serial link, speaking
the wire protocol of rig/PROTOCOL.md.

Threads: the caller's (the session's) sends commands and waits for their ACK;
a reader thread decodes every byte that arrives and never blocks anyone; a
supervisor thread sends the heartbeat, notices a silent device and, when the
link is down, reopens the port and repeats the handshake.

When the link goes (cable pulled, device silent, device reset), the device
drops to its safe state by itself (its 200 ms heartbeat watchdog). Here:
`samples()` first returns whatever arrived before the loss, then raises
`LinkLost` once for each loss (and on every call while the link is still
down), and commands raise `LinkLost` while it is down. When the device is back
the handshake is repeated and the last configuration is sent again, but the
rig is **not** re-armed: the caller decides (`arm()`). What the device says
about the time it was alone (its watchdog fired while armed, it restarted) is
in `reconnect_report`; its telemetry after the reconnect carries no stale
`HEARTBEAT_LOST`.
"""
from __future__ import annotations

import collections
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import serial

from rig import wire
from rig.config import RigConfig
from rig.interface import LinkLost, LinkStats, Rig, RigError, RigInfo, Sample, Setpoints

DEFAULT_BAUDRATE = 1_000_000  # USB CDC ignores it; a UART bridge must run at least ~700 kbit/s for 1 kHz telemetry
_MAX_IN_FLIGHT = 8  # unacknowledged command frames (up to 32 kB of setpoints)
_MAX_QUEUED_SAMPLES = 120_000  # two minutes at 1 kHz if the caller stops reading; older ones are dropped, counted


@dataclass
class _Pending:
    mtype: int
    sent_s: float
    done: threading.Event = field(default_factory=threading.Event)
    reply: wire.Ack | wire.Nack | None = None


def _now_s() -> float:
    return time.monotonic()


class SerialRig(Rig):
    def __init__(
        self,
        port: str,
        baudrate: int = DEFAULT_BAUDRATE,
        *,
        heartbeat_hz: float = 50.0,
        command_timeout_s: float = 0.25,
        command_tries: int = 4,
        handshake_timeout_s: float = 1.0,
        silence_timeout_s: float = 0.5,
    ) -> None:
        if heartbeat_hz < 10.0:
            raise ValueError(f"heartbeat_hz = {heartbeat_hz!r}: the protocol needs 10 Hz or faster")
        self.port = port
        self.baudrate = baudrate
        self._heartbeat_s = 1.0 / heartbeat_hz
        self._command_timeout_s = command_timeout_s
        self._command_tries = command_tries
        self._handshake_timeout_s = handshake_timeout_s
        self._silence_timeout_s = silence_timeout_s

        self._serial: serial.Serial | None = None
        self._write_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._tx_seq = 0
        self._decoder = wire.Decoder()
        self._pending: dict[int, _Pending] = {}
        self._samples: collections.deque[Sample] = collections.deque()
        self._samples_cv = threading.Condition()
        self._hello_event = threading.Event()
        self._hello: wire.DeviceHello | None = None

        self._opened = False
        self._closing = False
        self._connected = False
        self._lost_reason: str | None = None  # latched until samples() has raised it once
        self._down_reason = ""
        self._config: RigConfig | None = None
        self._info: RigInfo | None = None
        self._boot_id: int | None = None
        self._last_rx_s = 0.0
        self._threads: list[threading.Thread] = []

        # statistics
        self._clock_offsets: collections.deque[tuple[float, float]] = collections.deque(maxlen=32)  # (rtt_s, offset_us)
        self._rtts_ms: collections.deque[float] = collections.deque(maxlen=500)
        self._rx_frames = 0
        self._rate = (0.0, 0, 0.0)  # (time, frames, frames_per_s) at the last link_stats()
        self._last_telemetry_seq: int | None = None
        self._telemetry_lost = 0
        self._queue_dropped = 0
        self._reconnects = 0
        self._commands_retried = 0
        self._last_beat_s = 0.0
        self._beat_gap_max_s = 0.0  # longest time between two heartbeats: near 200 ms means this process stalls
        self.fault_reports: collections.deque[wire.FaultReport] = collections.deque(maxlen=100)
        self.reconnect_report = ""  # what the device said about the time the link was down

    # --- Rig ----------------------------------------------------------------------------------------------------------
    def open(self) -> RigInfo:
        if self._opened and self._info is not None:
            return self._info
        self._closing = False
        self._lost_reason = None
        self._open_port()
        self._start_threads()
        try:
            self._handshake(first=True)
        except RigError:
            self.close()
            raise
        self._opened = True
        assert self._info is not None
        return self._info

    def configure(self, config: RigConfig) -> None:
        self._command(wire.Configure(config.to_dict()))
        self._config = config

    def arm(self) -> None:
        self._command(wire.Arm())

    def disarm(self) -> None:
        self._command(wire.Disarm())

    def set_setpoints(self, setpoints: Setpoints) -> None:
        self._command_sequence(wire.setpoint_frames(setpoints.kind, setpoints.t_us, setpoints.values))

    def samples(self, timeout_s: float = 0.05) -> list[Sample]:
        if not self._opened:
            raise RigError(f"serial rig on {self.port} is not open")
        with self._samples_cv:
            if not self._samples and self._lost_reason is None and self._connected:
                self._samples_cv.wait(timeout_s)
            if self._samples:
                out = list(self._samples)
                self._samples.clear()
                return out
            reason = self._lost_reason
            self._lost_reason = None
        if reason is not None:
            raise LinkLost(reason)
        if not self._connected:
            time.sleep(timeout_s)  # do not let a caller spin while the link is down
            raise LinkLost(f"serial link to {self.port} is down ({self._down_reason}); reconnecting")
        return []

    def now_us(self) -> int:
        with self._state_lock:
            if not self._clock_offsets:
                return 0
            _, offset_us = min(self._clock_offsets)
        return int(_now_s() * 1e6 + offset_us)

    def estop(self) -> None:
        """Send e-stop at once, several times, without waiting. Never raises: when
        the link is down the device's watchdog has already disabled the motor."""
        for _ in range(3):
            try:
                self._send(wire.Estop())
            except RigError:
                return

    def close(self) -> None:
        if self._closing:
            return
        if self._connected:
            try:
                self._command(wire.Disarm(), tries=1)
            except RigError:
                pass  # the device's watchdog disarms it when the heartbeat stops
        self._closing = True
        self._connected = False
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads = []
        self._close_port()
        self._opened = False
        with self._samples_cv:
            self._samples_cv.notify_all()

    def link_stats(self) -> LinkStats:
        now = _now_s()
        t_prev, n_prev, rate = self._rate
        if now - t_prev >= 0.5:
            rate = (self._rx_frames - n_prev) / (now - t_prev) if t_prev else 0.0
            self._rate = (now, self._rx_frames, rate)
        rtts = list(self._rtts_ms)
        st = self._decoder.stats
        return LinkStats(
            connected=self._connected,
            frames_per_s=rate,
            frames_lost=st.seq_gaps,
            crc_errors=st.crc_errors,
            rtt_ms=float(np.median(rtts[-20:])) if rtts else 0.0,
            reconnects=self._reconnects,
            extra={
                "rtt_p99_ms": float(np.percentile(rtts, 99)) if rtts else 0.0,
                "telemetry_samples_lost": float(self._telemetry_lost),
                "frames_bad": float(st.frames_bad),
                "framing_errors": float(st.framing_errors),
                "bad_lengths": float(st.bad_lengths),
                "unknown_types": float(st.unknown_types),
                "duplicates": float(st.duplicates),
                "commands_retried": float(self._commands_retried),
                "heartbeat_gap_max_ms": self._beat_gap_max_s * 1e3,
                "host_queue_dropped": float(self._queue_dropped),
            },
        )

    @property
    def info(self) -> RigInfo | None:
        return self._info

    # --- the link -----------------------------------------------------------------------------------------------------
    def _open_port(self) -> None:
        try:
            ser = serial.Serial(self.port, self.baudrate, timeout=0.05, write_timeout=1.0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise RigError(f"cannot open serial port {self.port}: {exc} (`exoconsole ports` lists the ports)") from None
        ser.reset_input_buffer()
        self._serial = ser

    def _close_port(self) -> None:
        ser, self._serial = self._serial, None
        if ser is not None:
            try:
                ser.close()
            except (serial.SerialException, OSError):
                pass

    def _start_threads(self) -> None:
        self._threads = [
            threading.Thread(target=self._read_loop, name=f"serial-reader {self.port}", daemon=True),
            threading.Thread(target=self._supervise, name=f"serial-heartbeat {self.port}", daemon=True),
        ]
        for t in self._threads:
            t.start()

    def _send(self, msg: wire.Message, pending: _Pending | None = None) -> int:
        """Write one frame (registering `pending` for its reply); returns its sequence number."""
        with self._write_lock:
            ser = self._serial
            if ser is None:
                raise LinkLost(f"serial link to {self.port} is down ({self._down_reason})")
            seq = self._tx_seq
            self._tx_seq = (seq + 1) & 0xFFFF
            if pending is not None:
                pending.sent_s = _now_s()
                self._pending[seq] = pending
            try:
                ser.write(wire.encode(msg, seq))
            except (serial.SerialException, OSError) as exc:
                self._pending.pop(seq, None)
                self._lose_link(f"write failed: {exc}")
                raise LinkLost(f"serial link to {self.port} lost: {exc}") from None
        return seq

    def _lose_link(self, reason: str) -> None:
        with self._state_lock:
            if not self._connected:
                return
            self._connected = False
            self._down_reason = reason
        with self._samples_cv:
            self._lost_reason = f"serial link to {self.port} lost: {reason}; the device drops to its safe state"
            self._samples_cv.notify_all()
        for p in list(self._pending.values()):
            p.done.set()

    def _read_loop(self) -> None:
        while not self._closing:
            ser = self._serial
            if ser is None:
                time.sleep(0.1)
                if not self._closing:
                    try:
                        self._open_port()
                    except RigError:
                        pass
                continue
            try:
                data = ser.read(ser.in_waiting or 1)
            except (serial.SerialException, OSError, TypeError) as exc:
                self._lose_link(f"read failed ({exc}); was the cable pulled?")
                with self._write_lock:
                    self._close_port()
                continue
            if data:
                self._on_bytes(data)

    def _on_bytes(self, data: bytes) -> None:
        frames = self._decoder.feed(data)
        if not frames:
            return
        now = _now_s()
        self._last_rx_s = now
        self._rx_frames += len(frames)
        batch: list[Sample] = []
        for frame in frames:
            msg = frame.message
            if isinstance(msg, Sample):
                if self._last_telemetry_seq is not None:
                    self._telemetry_lost += max(0, msg.seq - self._last_telemetry_seq - 1)
                self._last_telemetry_seq = msg.seq
                batch.append(msg)
            elif isinstance(msg, (wire.Ack, wire.Nack)):
                self._on_reply(frame.message, now)  # type: ignore[arg-type]
            elif isinstance(msg, wire.DeviceHello):
                self._on_hello(msg)
            elif isinstance(msg, wire.FaultReport):
                self.fault_reports.append(msg)
        if batch:
            with self._samples_cv:
                self._samples.extend(batch)
                excess = len(self._samples) - _MAX_QUEUED_SAMPLES
                for _ in range(max(0, excess)):
                    self._samples.popleft()
                    self._queue_dropped += 1
                self._samples_cv.notify_all()

    def _on_reply(self, reply: wire.Ack | wire.Nack, now: float) -> None:
        pending = self._pending.pop(reply.acked_seq, None)
        if pending is None or pending.mtype != reply.acked_type:
            if isinstance(reply, wire.Nack) and reply.reason_code == wire.NackReason.BAD_STATE and self._connected:
                # a command the device no longer knows the session for: it rebooted or its watchdog fired
                self._lose_link(f"device forgot the session: {reply.reason}")
            return
        pending.reply = reply
        pending.done.set()
        rtt_s = now - pending.sent_s
        self._rtts_ms.append(rtt_s * 1e3)
        if isinstance(reply, wire.Ack):
            with self._state_lock:
                self._clock_offsets.append((rtt_s, reply.t_us - (pending.sent_s + rtt_s / 2) * 1e6))
        if (isinstance(reply, wire.Nack) and reply.acked_type == wire.MsgType.HEARTBEAT
                and reply.reason_code == wire.NackReason.BAD_STATE):  # fmt: skip
            self._lose_link(f"device forgot the session: {reply.reason}")

    def _on_hello(self, hello: wire.DeviceHello) -> None:
        if self._connected and self._boot_id is not None and hello.boot_id != self._boot_id:
            self._lose_link(f"the device restarted (boot id {self._boot_id:08x} -> {hello.boot_id:08x})")
        self._hello = hello
        self._hello_event.set()

    def _handshake(self, first: bool) -> None:
        deadline = _now_s() + (self._handshake_timeout_s if first else 0.3)
        while True:  # HELLO again every 100 ms: one may be lost to noise
            self._hello_event.clear()
            sent_s = _now_s()
            self._send(wire.HostHello(*wire.PROTOCOL_VERSION))
            if self._hello_event.wait(min(0.1, max(0.0, deadline - sent_s))) or _now_s() >= deadline:
                break
        if not self._hello_event.is_set():
            raise RigError(f"no HELLO from {self.port} within {self._handshake_timeout_s:g} s: "
                           "is this an exoconsole rig, and is its firmware running?")  # fmt: skip
        hello = self._hello
        assert hello is not None
        rtt_s = _now_s() - sent_s
        if hello.major != wire.PROTOCOL_VERSION[0]:
            raise RigError(
                f"protocol version mismatch on {self.port}: the device '{hello.name}' (firmware {hello.firmware}) "
                f"speaks {hello.major}.{hello.minor}, this console speaks {wire.PROTOCOL_VERSION[0]}.x; "
                "update the firmware or the console so the major versions agree")  # fmt: skip
        with self._state_lock:
            self._clock_offsets.clear()
            self._clock_offsets.append((rtt_s, hello.t_us - (sent_s + rtt_s / 2) * 1e6))
            reset = self._boot_id is not None and hello.boot_id != self._boot_id
            self._boot_id = hello.boot_id
        self._decoder.reset_sequence()
        self._last_telemetry_seq = None
        self._info = RigInfo(hello.name, hello.firmware, f"{hello.major}.{hello.minor}", hello.capabilities)
        if not first:
            self.reconnect_report = _describe_hello(hello, reset)
        self._last_rx_s = _now_s()
        if not first and self._config is not None:
            # configured again before the caller hears the link is back, so its arm() finds a configured rig
            self._command_sequence([wire.Configure(self._config.to_dict())], while_down=True)
        self._connected = True
        if not first:
            self._reconnects += 1

    def _supervise(self) -> None:
        next_beat = _now_s()
        while not self._closing:
            next_beat += self._heartbeat_s
            if self._connected:
                if _now_s() - self._last_rx_s > self._silence_timeout_s and not self._bytes_waiting():
                    self._lose_link(f"device silent for {self._silence_timeout_s * 1e3:.0f} ms")
                    self.estop()  # it may still hear us
                else:
                    try:
                        self._send_tracked(wire.Heartbeat(int(_now_s() * 1e6)))
                    except RigError:
                        pass
                    now = _now_s()
                    if self._last_beat_s:
                        self._beat_gap_max_s = max(self._beat_gap_max_s, now - self._last_beat_s)
                    self._last_beat_s = now
            elif self._opened and self._serial is not None:
                try:
                    self._handshake(first=False)
                except RigError as exc:
                    self._down_reason = str(exc) if "mismatch" in str(exc) else self._down_reason
                    time.sleep(0.2)
                    next_beat = _now_s()
            time.sleep(max(0.0, next_beat - _now_s()))

    def _bytes_waiting(self) -> bool:
        """Bytes the reader has not taken yet: then this process stalled, not the device."""
        ser = self._serial
        try:
            return ser is not None and ser.in_waiting > 0
        except (serial.SerialException, OSError, TypeError):
            return False

    # --- commands -----------------------------------------------------------------------------------------------------
    def _send_tracked(self, msg: wire.Message) -> _Pending:
        pending = _Pending(int(wire.message_type(msg)), 0.0)
        self._send(msg, pending)
        return pending

    def _command(self, msg: wire.Message, tries: int | None = None) -> None:
        self._command_sequence([msg], tries)

    def _command_sequence(self, msgs: list, tries: int | None = None, *, while_down: bool = False) -> None:
        """Send frames in order and wait for every ACK, with at most
        `_MAX_IN_FLIGHT` unacknowledged (a device has small buffers, and the
        heartbeat must get a turn on the line). A frame without a reply is sent
        again together with every frame after it, keeping their order; the link
        counts as lost after `tries` rounds in a row without progress."""
        tries = self._command_tries if tries is None else tries
        start, rounds_without_progress = 0, 0  # start: the first frame not yet acknowledged
        while True:
            if not self._connected and not while_down:
                raise LinkLost(f"serial link to {self.port} is down ({self._down_reason}); reconnecting")
            in_flight: collections.deque[_Pending] = collections.deque()
            next_i, progress = start, False
            while start < len(msgs):
                while next_i < len(msgs) and len(in_flight) < _MAX_IN_FLIGHT:
                    in_flight.append(self._send_tracked(msgs[next_i]))
                    next_i += 1
                pending = in_flight.popleft()
                pending.done.wait(self._command_timeout_s)
                if isinstance(pending.reply, wire.Nack):
                    name = wire.MsgType(pending.mtype).name
                    raise RigError(f"the rig refused {name}: {pending.reply.reason}")
                if pending.reply is None:
                    break
                start += 1
                progress = True
            else:
                return
            rounds_without_progress = 0 if progress else rounds_without_progress + 1
            self._commands_retried += 1
            if rounds_without_progress >= tries:
                break
        name = wire.MsgType(wire.message_type(msgs[start])).name
        self._lose_link(f"no reply to {name} after {tries} tries")
        raise LinkLost(f"serial link to {self.port} lost: no reply to {name} after {tries} tries")


def _describe_hello(hello: wire.DeviceHello, reset: bool) -> str:
    parts = []
    if reset:
        parts.append("the device restarted: configuration re-sent, not armed")
    if hello.flags & wire.HELLO_FLAG_WATCHDOG_FIRED:
        armed = " while armed" if hello.flags & wire.HELLO_FLAG_WAS_ARMED else ""
        parts.append(f"its heartbeat watchdog fired{armed}: the motor was disabled")
    return "; ".join(parts) or "reconnected"
