"""The wire protocol: round trips, the shared test vectors, and a decoder that
survives any garbage without ever accepting a corrupted frame."""
from __future__ import annotations

import dataclasses
import json
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from cobs import cobs
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rig import wire
from rig.config import RigConfig
from rig.interface import Sample
from rig.wire import (
    Ack, Arm, Configure, Decoder, DeviceHello, Disarm, Estop, FaultReport, Frame, Heartbeat, HostHello, MsgType, Nack,
    SetpointsMsg, decode_all, encode, encode_payload, setpoint_frames,
)  # fmt: skip

VECTORS = json.loads((Path(wire.__file__).parent / "wire_vectors.json").read_text())
_CLASSES = {
    "HOST_HELLO": HostHello, "DEVICE_HELLO": DeviceHello, "CONFIGURE": Configure, "ARM": Arm, "DISARM": Disarm,
    "SETPOINTS": SetpointsMsg, "ESTOP": Estop, "HEARTBEAT": Heartbeat, "ACK": Ack, "NACK": Nack,
    "TELEMETRY": Sample, "FAULT": FaultReport,
}  # fmt: skip


def _from_fields(type_name: str, fields: dict) -> wire.Message:
    cls = _CLASSES[type_name]
    if cls is Configure:
        return Configure(fields["config"])
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()})


# --- strategies ---------------------------------------------------------------------------------------------------
f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
u8, u16, u32 = st.integers(0, 255), st.integers(0, 0xFFFF), st.integers(0, 0xFFFFFFFF)
u63 = st.integers(0, 2**63 - 1)
text = st.text(max_size=60)
short_text = st.text(max_size=40).filter(lambda s: len(s.encode()) <= 255)
cap = st.text(st.characters(blacklist_characters=",", blacklist_categories=("Cs",)), min_size=1, max_size=12)


@st.composite
def setpoints_msgs(draw: st.DrawFn) -> SetpointsMsg:
    n = draw(st.integers(1, 40))
    steps = draw(st.lists(st.integers(1, 100_000), min_size=n - 1, max_size=n - 1))
    t0 = draw(st.integers(0, 2**40))
    t = tuple(int(x) for x in np.cumsum([t0, *steps]))
    return SetpointsMsg(draw(st.sampled_from(wire.SETPOINT_KINDS)), t, tuple(draw(st.lists(f32, min_size=n, max_size=n))))


configs = st.builds(
    lambda c, a, r: Configure(RigConfig(controller=c, assistance=a, telemetry_rate_hz=r).to_dict()),
    st.sampled_from(["unpowered", "DF", "DFF", "IF", "position", "speed", "open_force"]),
    st.floats(0, 1), st.integers(50, 1000),
)  # fmt: skip
samples = st.builds(Sample, u63, u32, f32, f32, f32, f32, f32, f32, f32, f32, f32, u16, u16)
messages = st.one_of(
    st.builds(HostHello, u8, u8),
    st.builds(DeviceHello, u8, u8, u32, u63, u16, u16, short_text, short_text, st.lists(cap, max_size=4).map(tuple)),
    configs, st.just(Arm()), st.just(Disarm()), st.just(Estop()), st.builds(Heartbeat, u63), setpoints_msgs(),
    st.builds(Ack, u8, u16, u63), st.builds(Nack, u8, u16, u8, text), samples, st.builds(FaultReport, u63, u16, u16, text),
)  # fmt: skip


def _stream(msgs: list[wire.Message], seq0: int = 0) -> tuple[bytes, list[Frame]]:
    frames = [Frame((seq0 + i) & 0xFFFF, m) for i, m in enumerate(msgs)]
    return b"".join(encode(f.message, f.seq) for f in frames), frames


# --- round trips and vectors --------------------------------------------------------------------------------------
@settings(deadline=None)  # timing is not what these tests check
@given(messages, u16)
def test_every_message_round_trips(msg: wire.Message, seq: int) -> None:
    d = Decoder()
    assert d.feed(encode(msg, seq)) == [Frame(seq, msg)]
    assert d.stats.frames_bad == 0


def test_vectors_cover_every_message_type() -> None:
    assert {v["type"] for v in VECTORS["vectors"]} == {t.name for t in MsgType}
    assert VECTORS["protocol_version"] == "%d.%d" % wire.PROTOCOL_VERSION


@pytest.mark.parametrize("vector", VECTORS["vectors"], ids=lambda v: v["name"])
def test_vector_encodes_and_decodes(vector: dict) -> None:
    msg = _from_fields(vector["type"], vector["fields"])
    payload = bytes.fromhex(vector["payload_hex"])
    assert encode_payload(msg, vector["seq"]) == payload
    assert encode(msg, vector["seq"]).hex() == vector["wire_hex"]
    # the CRC, checked with a second implementation of CRC-32 (zlib's)
    assert struct.unpack("<I", payload[-4:])[0] == zlib.crc32(payload[:-4])
    assert payload[0] == vector["type_code"] and struct.unpack_from("<H", payload, 3)[0] == len(payload) - 9
    assert Decoder().feed(bytes.fromhex(vector["wire_hex"])) == [Frame(vector["seq"], msg)]


@pytest.mark.parametrize("vector", VECTORS["invalid"], ids=lambda v: v["name"])
def test_invalid_vector_is_discarded_and_counted(vector: dict) -> None:
    d = Decoder()
    good = encode(Arm(), 9)
    assert d.feed(bytes.fromhex(vector["wire_hex"]) + good) == [Frame(9, Arm())]
    assert getattr(d.stats, vector["counted_as"]) == 1 and d.stats.frames_bad == 1


def test_setpoint_block_is_split_and_keeps_its_stamps() -> None:
    t = np.arange(1234, dtype=np.int64) * 1000 + 5_000_000
    v = np.linspace(0, 150, t.size)
    frames = setpoint_frames("force_n", t, v)
    assert len(frames) == 3
    out = Decoder().feed(b"".join(encode(f, i) for i, f in enumerate(frames)))
    assert np.array_equal(np.concatenate([f.message.t_us for f in out]), t)
    assert np.allclose(np.concatenate([f.message.values for f in out]), v, rtol=1e-6)


def test_encoder_rejects_what_the_wire_cannot_carry() -> None:
    with pytest.raises(wire.WireError, match="kind"):
        encode(SetpointsMsg("torque", (1,), (1.0,)), 0)
    with pytest.raises(wire.WireError, match="increase"):
        encode(SetpointsMsg("force_n", (5, 5), (1.0, 2.0)), 0)
    with pytest.raises(wire.WireError, match="at most"):
        encode(Configure({"x": "y" * 5000}), 0)


# --- the decoder under abuse --------------------------------------------------------------------------------------
def _accepted_are_originals(data: bytes, frames: list[Frame]) -> list[Frame]:
    d = Decoder()
    out = d.feed(data)
    assert all(f in frames for f in out), "a corrupted frame was accepted"
    assert d.stats.frames_ok == len(out)
    return out


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=3000))
def test_random_bytes_never_crash(data: bytes) -> None:
    d = Decoder()
    out = d.feed(data)
    assert d.stats.frames_ok == len(out) and d.stats.bytes_in == len(data)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(messages, min_size=1, max_size=12), st.data())
def test_bit_flips_never_pass(msgs: list[wire.Message], data: st.DataObject) -> None:
    stream, frames = _stream(msgs)
    buf = bytearray(stream)
    for pos in data.draw(st.lists(st.integers(0, len(buf) - 1), min_size=1, max_size=8)):
        buf[pos] ^= 1 << data.draw(st.integers(0, 7))
    out = _accepted_are_originals(bytes(buf), frames)
    assert len(out) <= len(frames)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(messages, min_size=1, max_size=12), st.data())
def test_dropped_and_duplicated_bytes_never_pass(msgs: list[wire.Message], data: st.DataObject) -> None:
    stream, frames = _stream(msgs)
    buf = bytearray(stream)
    for _ in range(data.draw(st.integers(1, 6))):
        pos = data.draw(st.integers(0, len(buf) - 1))
        if data.draw(st.booleans()):
            del buf[pos]
        else:
            buf.insert(pos, buf[pos])
        if not buf:
            break
    _accepted_are_originals(bytes(buf), frames)


@settings(max_examples=100, deadline=None)
@given(st.lists(messages, min_size=1, max_size=10), st.data())
def test_truncation_yields_a_prefix_and_the_next_frame_resynchronises(msgs: list[wire.Message], data: st.DataObject) -> None:
    stream, frames = _stream(msgs)
    cut = data.draw(st.integers(0, len(stream)))
    d = Decoder()
    out = d.feed(stream[:cut])
    assert out == frames[: len(out)]
    # the rest of the line is noise; the next delimiter resynchronises
    tail = encode(Heartbeat(1), 500)
    assert d.feed(b"\x00" + tail)[-1] == Frame(500, Heartbeat(1))


@settings(max_examples=60, deadline=None)
@given(st.lists(messages, min_size=1, max_size=10), st.lists(st.integers(1, 50), min_size=1, max_size=30))
def test_chunking_does_not_change_the_result(msgs: list[wire.Message], sizes: list[int]) -> None:
    stream, frames = _stream(msgs)
    d = Decoder()
    out: list[Frame] = []
    pos = 0
    for size in sizes * (len(stream) // sum(sizes) + 1):
        out += d.feed(stream[pos:pos + size])
        pos += size
    assert out == frames


def test_sequence_gaps_and_duplicates_are_counted() -> None:
    s = [encode(Heartbeat(i), i) for i in range(10)]
    d = Decoder()
    out = d.feed(b"".join([s[0], s[1], s[1], s[4], s[5], s[9]]))
    assert [f.seq for f in out] == [0, 1, 4, 5, 9]
    assert d.stats.duplicates == 1 and d.stats.seq_gaps == 2 + 3


def test_sequence_wraps_and_hello_restarts_it() -> None:
    d = Decoder()
    d.feed(encode(Heartbeat(0), 0xFFFE) + encode(Heartbeat(0), 0xFFFF) + encode(Heartbeat(0), 0))
    assert d.stats.seq_gaps == 0
    d.feed(encode(DeviceHello(1, 0, 7, 0, 0, 0, "d", "f"), 0) + encode(Heartbeat(0), 1))
    assert d.stats.seq_gaps == 0


def test_overlong_garbage_is_skipped_to_the_next_delimiter() -> None:
    d = Decoder()
    garbage = bytes(range(1, 256)) * 40  # no delimiter for 10 kB
    out = d.feed(garbage[:5000]) + d.feed(garbage[5000:] + b"\x00" + encode(Arm(), 3))
    assert out == [Frame(3, Arm())]
    assert d.stats.framing_errors >= 1


def test_decode_all_is_feed_on_a_fresh_decoder() -> None:
    stream, frames = _stream([Arm(), Disarm(), Heartbeat(5)])
    assert decode_all(stream) == frames
    assert cobs.decode(stream.split(b"\x00")[0])[0] == MsgType.ARM
    assert dataclasses.is_dataclass(frames[2].message)
