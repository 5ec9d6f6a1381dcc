"""The wire protocol between the console and the rig's microcontroller (spec: rig/PROTOCOL.md).

A frame on the wire is ``COBS(header + body + crc32) + b"\\x00"``:

- header ``<BHH``: message type, sequence number (per sender, +1 per frame,
  wrapping at 2**16), body length in bytes;
- body: the message's little-endian fixed layout (see PROTOCOL.md);
- crc32 ``<I``: `binascii.crc32` of header + body.

`encode(message, seq)` turns one message into wire bytes. `Decoder.feed(data)`
turns any stream of bytes into the frames it holds: it never raises on
garbage, resynchronises at the next 0x00 delimiter and counts what it threw
away (`DecoderStats`).
"""
from __future__ import annotations

import binascii
import enum
import json
import struct
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Union

import numpy as np
from cobs import cobs

from rig.interface import Sample

PROTOCOL_VERSION: tuple[int, int] = (2, 0)  # major.minor; a different major is incompatible

MAX_BODY_BYTES = 4096
MAX_SETPOINTS_PER_FRAME = 500
_HEADER = struct.Struct("<BHH")
_CRC = struct.Struct("<I")
_OVERHEAD = _HEADER.size + _CRC.size
# COBS adds one byte per 254 plus one; anything longer between delimiters is garbage.
MAX_ENCODED_BYTES = MAX_BODY_BYTES + _OVERHEAD + (MAX_BODY_BYTES + _OVERHEAD) // 254 + 2


class MsgType(enum.IntEnum):
    """Message types. Host -> device below 0x80, device -> host from 0x80."""

    HOST_HELLO = 0x01
    CONFIGURE = 0x02
    ARM = 0x03
    DISARM = 0x04
    SETPOINTS = 0x05
    ESTOP = 0x06
    HEARTBEAT = 0x07
    DEVICE_HELLO = 0x81
    ACK = 0x82
    NACK = 0x83
    TELEMETRY = 0x84
    FAULT = 0x85


class NackReason(enum.IntEnum):
    BAD_STATE = 1  # not allowed now (e.g. configure while armed, arm while unconfigured)
    BAD_CONFIG = 2  # configuration rejected; the text names the field
    BAD_SETPOINTS = 3  # unknown kind, stamps not increasing, in the past
    VERSION = 4  # protocol major version not supported
    UNSUPPORTED = 5  # a command this device does not implement
    OTHER = 255


SETPOINT_KINDS: tuple[str, ...] = ("force_n", "angle_deg", "cable_speed_m_s", "display_angle_deg")

HELLO_FLAG_WATCHDOG_FIRED = 1 << 0  # no heartbeat for 200 ms since the previous host session
HELLO_FLAG_WAS_ARMED = 1 << 1  # ... and the device was armed when it fired (it dropped to safe state)


@dataclass(frozen=True)
class HostHello:
    major: int = PROTOCOL_VERSION[0]
    minor: int = PROTOCOL_VERSION[1]


@dataclass(frozen=True)
class DeviceHello:
    major: int
    minor: int
    boot_id: int  # random per power-up: a new value means the device was reset
    t_us: int  # rig clock at sending
    flags: int  # HELLO_FLAG_* bits
    faults: int  # latched `Fault` bits
    name: str
    firmware: str
    capabilities: tuple[str, ...] = ()


@dataclass(frozen=True)
class Configure:
    config: dict[str, Any]  # `RigConfig.to_dict()`, sent as compact JSON


@dataclass(frozen=True)
class Arm:
    pass


@dataclass(frozen=True)
class Disarm:
    pass


@dataclass(frozen=True)
class Estop:
    pass


@dataclass(frozen=True)
class Heartbeat:
    host_t_us: int  # the host's monotonic clock, informative only


@dataclass(frozen=True)
class SetpointsMsg:
    """One frame's worth of setpoints; values travel as float32."""

    kind: str
    t_us: tuple[int, ...]
    values: tuple[float, ...]


@dataclass(frozen=True)
class Ack:
    acked_type: int
    acked_seq: int
    t_us: int  # rig clock when the command was applied


@dataclass(frozen=True)
class Nack:
    acked_type: int
    acked_seq: int
    reason_code: int
    reason: str


@dataclass(frozen=True)
class FaultReport:
    t_us: int
    faults: int  # `Fault` bits now latched
    status: int  # `Status` bits now
    text: str


Message = Union[HostHello, DeviceHello, Configure, Arm, Disarm, Estop, Heartbeat, SetpointsMsg, Ack, Nack, Sample, FaultReport]


class Frame(NamedTuple):
    seq: int
    message: Message


_TELEMETRY = struct.Struct("<QI9fHH")
_DEVICE_HELLO = struct.Struct("<BBIQHH")
_HOST_HELLO = struct.Struct("<BB")
_SETPOINTS_HEAD = struct.Struct("<BHq")
_SETPOINT_DTYPE = np.dtype([("offset_us", "<u4"), ("value", "<f4")])
_HEARTBEAT = struct.Struct("<Q")
_ACK = struct.Struct("<BHQ")
_NACK = struct.Struct("<BHB")
_FAULT = struct.Struct("<QHH")


class WireError(ValueError):
    """A message that cannot be encoded (our own code asked for something out of range)."""


def _short_str(s: str) -> bytes:
    b = s.encode("utf-8")[:255]
    return bytes([len(b)]) + b


_TYPE_OF: dict[type, MsgType] = {
    HostHello: MsgType.HOST_HELLO, Configure: MsgType.CONFIGURE, Arm: MsgType.ARM, Disarm: MsgType.DISARM,
    SetpointsMsg: MsgType.SETPOINTS, Estop: MsgType.ESTOP, Heartbeat: MsgType.HEARTBEAT,
    DeviceHello: MsgType.DEVICE_HELLO, Ack: MsgType.ACK, Nack: MsgType.NACK, Sample: MsgType.TELEMETRY,
    FaultReport: MsgType.FAULT,
}  # fmt: skip


def message_type(msg: Message) -> MsgType:
    """The wire type of a message object."""
    try:
        return _TYPE_OF[type(msg)]
    except KeyError:
        raise WireError(f"not a wire message: {type(msg).__name__}") from None


def _encode_body(msg: Message) -> tuple[MsgType, bytes]:
    if isinstance(msg, Sample):
        return MsgType.TELEMETRY, _TELEMETRY.pack(
            msg.t_us, msg.seq & 0xFFFFFFFF, msg.angle_deg, msg.angular_velocity_deg_s, msg.force_n, msg.force_ref_n,
            msg.command_force_n, msg.command_speed_m_s, msg.motor_speed_rpm, msg.cable_speed_m_s,
            msg.motor_force_n, msg.status & 0xFFFF, msg.faults & 0xFFFF)  # fmt: skip
    if isinstance(msg, Heartbeat):
        return MsgType.HEARTBEAT, _HEARTBEAT.pack(msg.host_t_us & 0xFFFFFFFFFFFFFFFF)
    if isinstance(msg, Ack):
        return MsgType.ACK, _ACK.pack(msg.acked_type, msg.acked_seq, msg.t_us)
    if isinstance(msg, (Arm, Disarm, Estop)):
        return {Arm: MsgType.ARM, Disarm: MsgType.DISARM, Estop: MsgType.ESTOP}[type(msg)], b""
    if isinstance(msg, SetpointsMsg):
        if msg.kind not in SETPOINT_KINDS:
            raise WireError(f"setpoints kind {msg.kind!r}: accepted one of {', '.join(SETPOINT_KINDS)}")
        n = len(msg.t_us)
        if not 1 <= n <= MAX_SETPOINTS_PER_FRAME or len(msg.values) != n:
            raise WireError(f"setpoints: 1 to {MAX_SETPOINTS_PER_FRAME} stamps with one value each per frame, got {n}/{len(msg.values)}")
        t = np.asarray(msg.t_us, dtype=np.int64)
        offsets = t - t[0]
        if np.any(np.diff(offsets) <= 0) or offsets[-1] > 0xFFFFFFFF:
            raise WireError("setpoints: stamps must increase strictly and span under 2**32 us in one frame")
        points = np.empty(n, dtype=_SETPOINT_DTYPE)
        points["offset_us"] = offsets
        points["value"] = msg.values
        return MsgType.SETPOINTS, _SETPOINTS_HEAD.pack(SETPOINT_KINDS.index(msg.kind), n, int(t[0])) + points.tobytes()
    if isinstance(msg, Configure):
        return MsgType.CONFIGURE, json.dumps(msg.config, separators=(",", ":"), sort_keys=True).encode("utf-8")
    if isinstance(msg, HostHello):
        return MsgType.HOST_HELLO, _HOST_HELLO.pack(msg.major, msg.minor)
    if isinstance(msg, DeviceHello):
        head = _DEVICE_HELLO.pack(msg.major, msg.minor, msg.boot_id, msg.t_us, msg.flags, msg.faults)
        return MsgType.DEVICE_HELLO, head + _short_str(msg.name) + _short_str(msg.firmware) + _short_str(",".join(msg.capabilities))
    if isinstance(msg, Nack):
        return MsgType.NACK, _NACK.pack(msg.acked_type, msg.acked_seq, msg.reason_code) + msg.reason.encode("utf-8")[:1000]
    if isinstance(msg, FaultReport):
        return MsgType.FAULT, _FAULT.pack(msg.t_us, msg.faults & 0xFFFF, msg.status & 0xFFFF) + msg.text.encode("utf-8")[:1000]
    raise WireError(f"not a wire message: {type(msg).__name__}")


def encode_payload(msg: Message, seq: int) -> bytes:
    """The frame before COBS: header + body + CRC-32."""
    mtype, body = _encode_body(msg)
    if len(body) > MAX_BODY_BYTES:
        raise WireError(f"{mtype.name} body of {len(body)} bytes: accepted at most {MAX_BODY_BYTES}")
    raw = _HEADER.pack(mtype, seq & 0xFFFF, len(body)) + body
    return raw + _CRC.pack(binascii.crc32(raw))


def encode(msg: Message, seq: int) -> bytes:
    """One message as wire bytes: COBS-stuffed frame plus the 0x00 delimiter."""
    return cobs.encode(encode_payload(msg, seq)) + b"\x00"


def setpoint_frames(kind: str, t_us: np.ndarray, values: np.ndarray) -> list[SetpointsMsg]:
    """Split one block of setpoints into frames of at most MAX_SETPOINTS_PER_FRAME.

    Splitting keeps the block's meaning: each frame replaces what is queued at or
    after its first stamp, and every later frame starts after the earlier ones."""
    t = np.asarray(t_us, dtype=np.int64).tolist()
    v = np.asarray(values, dtype=np.float64).tolist()
    step = MAX_SETPOINTS_PER_FRAME
    return [SetpointsMsg(kind, tuple(t[i:i + step]), tuple(v[i:i + step])) for i in range(0, len(t), step)]


def decode_all(data: bytes) -> list[Frame]:
    """Every frame in `data`, with a fresh decoder (for tests and tools)."""
    return Decoder().feed(data)


class _Malformed(Exception):
    """A body that passed the CRC but does not parse (never leaves this module)."""


def _read_short_str(body: bytes, pos: int) -> tuple[str, int]:
    if pos >= len(body):
        raise _Malformed
    n = body[pos]
    end = pos + 1 + n
    if end > len(body):
        raise _Malformed
    try:
        return body[pos + 1:end].decode("utf-8"), end
    except UnicodeDecodeError:
        raise _Malformed from None


def _text(body: bytes) -> str:
    return body.decode("utf-8", errors="replace")


# Bodies of a fixed size; the others have a fixed head and a variable tail.
_FIXED_SIZE = {
    MsgType.TELEMETRY: _TELEMETRY.size, MsgType.HEARTBEAT: _HEARTBEAT.size, MsgType.ACK: _ACK.size,
    MsgType.ARM: 0, MsgType.DISARM: 0, MsgType.ESTOP: 0, MsgType.HOST_HELLO: _HOST_HELLO.size,
}  # fmt: skip
_MIN_SIZE = {
    MsgType.DEVICE_HELLO: _DEVICE_HELLO.size + 3, MsgType.NACK: _NACK.size, MsgType.FAULT: _FAULT.size,
    MsgType.SETPOINTS: _SETPOINTS_HEAD.size + _SETPOINT_DTYPE.itemsize, MsgType.CONFIGURE: 2,
}  # fmt: skip


def _decode_body(mtype: int, body: bytes) -> Message:
    if mtype == MsgType.TELEMETRY:
        return Sample(*_TELEMETRY.unpack(body))
    if mtype == MsgType.HEARTBEAT:
        return Heartbeat(*_HEARTBEAT.unpack(body))
    if mtype == MsgType.ACK:
        return Ack(*_ACK.unpack(body))
    if mtype == MsgType.ARM:
        return Arm()
    if mtype == MsgType.DISARM:
        return Disarm()
    if mtype == MsgType.ESTOP:
        return Estop()
    if mtype == MsgType.HOST_HELLO:
        return HostHello(*_HOST_HELLO.unpack(body))
    if mtype == MsgType.SETPOINTS:
        kind, n, t0 = _SETPOINTS_HEAD.unpack_from(body)
        if kind >= len(SETPOINT_KINDS) or n == 0 or len(body) != _SETPOINTS_HEAD.size + n * _SETPOINT_DTYPE.itemsize:
            raise _Malformed
        points = np.frombuffer(body, dtype=_SETPOINT_DTYPE, offset=_SETPOINTS_HEAD.size)
        offsets = points["offset_us"].astype(np.int64)
        if offsets[0] != 0 or np.any(np.diff(offsets) <= 0):
            raise _Malformed
        return SetpointsMsg(SETPOINT_KINDS[kind], tuple((offsets + t0).tolist()), tuple(points["value"].astype(np.float64).tolist()))
    if mtype == MsgType.CONFIGURE:
        try:
            config = json.loads(body.decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            raise _Malformed from None
        if not isinstance(config, dict):
            raise _Malformed
        return Configure(config)
    if mtype == MsgType.DEVICE_HELLO:
        head = _DEVICE_HELLO.unpack_from(body)
        pos = _DEVICE_HELLO.size
        name, pos = _read_short_str(body, pos)
        firmware, pos = _read_short_str(body, pos)
        caps, pos = _read_short_str(body, pos)
        if pos != len(body):
            raise _Malformed
        return DeviceHello(*head, name=name, firmware=firmware, capabilities=tuple(c for c in caps.split(",") if c))
    if mtype == MsgType.NACK:
        t, s, code = _NACK.unpack_from(body)
        return Nack(t, s, code, _text(body[_NACK.size:]))
    if mtype == MsgType.FAULT:
        t, faults, status = _FAULT.unpack_from(body)
        return FaultReport(t, faults, status, _text(body[_FAULT.size:]))
    raise _Malformed  # unreachable: types are checked before


@dataclass
class DecoderStats:
    """What a `Decoder` has seen. Every discarded frame is counted exactly once,
    under the first check it failed (in this order)."""

    bytes_in: int = 0
    frames_ok: int = 0
    framing_errors: int = 0  # not valid COBS, or longer than any frame can be
    bad_lengths: int = 0  # too short for header + CRC, or body length disagrees with the header or the type
    crc_errors: int = 0
    unknown_types: int = 0
    malformed: int = 0  # CRC good but the body does not parse (e.g. bad UTF-8, unordered stamps)
    duplicates: int = 0  # same sequence number as the frame before: dropped
    seq_gaps: int = 0  # frames missing, from jumps in the sequence number
    by_type: dict[int, int] = field(default_factory=dict)

    @property
    def frames_bad(self) -> int:
        return self.framing_errors + self.bad_lengths + self.crc_errors + self.unknown_types + self.malformed


_KNOWN_TYPES = frozenset(int(t) for t in MsgType)
_HELLOS = (MsgType.HOST_HELLO, MsgType.DEVICE_HELLO)


class Decoder:
    """Turns a byte stream into frames. One decoder per direction of one link.

    Never raises on its input. A sender's HELLO restarts the sequence check, so
    a reconnect or device reset is not counted as a gap."""

    def __init__(self) -> None:
        self.stats = DecoderStats()
        self._pending = b""
        self._skipping = False  # inside an over-long run: discard until the next delimiter
        self._last_seq: int | None = None

    def reset_sequence(self) -> None:
        self._last_seq = None

    def feed(self, data: bytes) -> list[Frame]:
        self.stats.bytes_in += len(data)
        parts = (self._pending + data).split(b"\x00") if self._pending else bytes(data).split(b"\x00")
        self._pending = parts.pop()
        frames: list[Frame] = []
        for chunk in parts:
            if self._skipping:
                self._skipping = False
                continue
            if chunk:
                frame = self._decode_frame(chunk)
                if frame is not None:
                    frames.append(frame)
        if len(self._pending) > MAX_ENCODED_BYTES:
            self.stats.framing_errors += 1
            self._pending = b""
            self._skipping = True
        return frames

    def _decode_frame(self, chunk: bytes) -> Frame | None:
        st = self.stats
        if len(chunk) > MAX_ENCODED_BYTES:
            st.framing_errors += 1
            return None
        try:
            raw = cobs.decode(chunk)
        except cobs.DecodeError:
            st.framing_errors += 1
            return None
        if len(raw) < _OVERHEAD:
            st.bad_lengths += 1
            return None
        mtype, seq, body_len = _HEADER.unpack_from(raw)
        if body_len != len(raw) - _OVERHEAD:
            st.bad_lengths += 1
            return None
        (crc,) = _CRC.unpack_from(raw, len(raw) - _CRC.size)
        if binascii.crc32(memoryview(raw)[:-_CRC.size]) != crc:
            st.crc_errors += 1
            return None
        if mtype not in _KNOWN_TYPES:
            st.unknown_types += 1
            return None
        fixed = _FIXED_SIZE.get(mtype)
        if (fixed is not None and body_len != fixed) or (fixed is None and body_len < _MIN_SIZE[mtype]):
            st.bad_lengths += 1
            return None
        try:
            msg = _decode_body(mtype, raw[_HEADER.size:-_CRC.size])
        except (_Malformed, struct.error, ValueError):
            st.malformed += 1
            return None
        if mtype in _HELLOS or self._last_seq is None:
            pass
        elif seq == self._last_seq:
            st.duplicates += 1
            return None
        else:
            gap = (seq - self._last_seq - 1) & 0xFFFF
            if gap < 0x8000:  # a jump backwards (reordering) is not a loss
                st.seq_gaps += gap
        self._last_seq = seq
        st.frames_ok += 1
        st.by_type[mtype] = st.by_type.get(mtype, 0) + 1
        return Frame(seq, msg)
