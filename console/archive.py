"""The session archive writer: one crash-safe MCAP file per session part.

The format (topics, fields, metadata, attachments) is in `console/ARCHIVE.md`.

Why not `mcap.writer.Writer`: its `add_message` costs several microseconds per
message, and a headless suit study writes about a million messages that must go
by in a few seconds. This writer appends whole batches of pre-encoded messages
to the open chunk at once, and uses the mcap library's record classes for every
other record, so the file is plain MCAP that any reader indexes.

Crash safety: the open chunk is closed and written to the operating system at
least every `flush_interval_s` (wall clock), so a killed process loses less than
that; `repair` rebuilds a complete, indexed copy from what a killed file holds.
"""
from __future__ import annotations

import json
import math
import struct
import time
import zlib
from collections import defaultdict
from collections.abc import Callable, Sequence
from itertools import chain, groupby
from pathlib import Path
from typing import IO, Any

import numba
import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import LIBRARY_IDENTIFIER, MCAP0_MAGIC

from rig.interface import Sample

TELEMETRY_TOPIC = "/telemetry"
REFERENCE_TOPIC = "/reference"
EVENTS_TOPIC = "/events"
CONFIG_TOPIC = "/config"
TOPICS = (TELEMETRY_TOPIC, REFERENCE_TOPIC, EVENTS_TOPIC, CONFIG_TOPIC)

TELEMETRY_FIELDS: tuple[str, ...] = (*Sample.FIELDS, "trial_index")
_INTEGER_FIELDS = {"t_us", "seq", "status", "faults", "trial_index"}

def _schema(title: str, properties: dict[str, str], required: Sequence[str] | None = None) -> bytes:
    return json.dumps({
        "$schema": "http://json-schema.org/draft-07/schema#",
        "title": title,
        "type": "object",
        "properties": {k: {"type": v} for k, v in properties.items()},
        "required": list(properties if required is None else required),
    }).encode()  # fmt: skip


SCHEMAS: dict[str, bytes] = {
    TELEMETRY_TOPIC: _schema(
        "exoconsole.Telemetry",
        {f: ("integer" if f in _INTEGER_FIELDS else "number") for f in TELEMETRY_FIELDS},
    ),
    REFERENCE_TOPIC: _schema(
        "exoconsole.Reference",
        {"t_us": "integer", "trial_index": "integer", "angle_deg": "number", "force_n": "number",
         "cable_speed_m_s": "number"},
        required=("t_us", "trial_index"),
    ),  # fmt: skip
    EVENTS_TOPIC: _schema(
        "exoconsole.Event",
        {"t_us": "integer", "type": "string", "trial_index": "integer", "source": "string", "detail": "object"},
    ),
    CONFIG_TOPIC: _schema("exoconsole.Config", {"t_us": "integer", "config": "object", "reason": "string"}),
}

# Message record header inside a chunk: opcode, record length, channel id, sequence, log time, publish time.
_MESSAGE_HEADER = np.dtype([("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"), ("log", "<u8"), ("pub", "<u8")])
_MESSAGE_HEADER_SIZE = _MESSAGE_HEADER.itemsize  # 31 bytes, packed
_MESSAGE_FIXED_LEN = _MESSAGE_HEADER_SIZE - 9  # record length excludes opcode and length fields


class ArchiveWriteError(OSError):
    """Writing the archive failed (disk full, device gone). What was flushed before stays readable."""


@numba.njit(cache=True)
def _render_digits(q: np.ndarray, slot_end: np.ndarray, out: np.ndarray) -> None:
    """Write each q[i, j] as decimal digits ending at column slot_end[j] of row i (the slot is
    pre-filled with spaces and wide enough, see FixedJsonFormat)."""
    n, k = q.shape
    for i in range(n):
        for j in range(k):
            v = q[i, j]
            neg = v < 0
            if neg:
                v = -v
            c = slot_end[j]
            while True:
                out[i, c] = 48 + v % 10
                v //= 10
                c -= 1
                if v == 0:
                    break
            if neg:
                out[i, c] = 45


class FixedJsonFormat:
    """Encodes rows of numbers as fixed-length JSON objects, vectorised with numpy.

    Each field is written as a right-aligned integer in a fixed-width slot with a
    decimal exponent, e.g. ``"angle_deg":   123456e-4`` (= 12.3456): valid JSON (a
    number may carry an exponent, white space may precede a value) that any JSON
    parser reads as the float. Fixed widths give every message the same length, so
    a whole batch becomes one byte array without a Python step per message; this is
    what lets a headless session archive a million messages in a few seconds.

    fields: (name, decimals, width) per column; width counts a sign.
    """

    def __init__(self, fields: Sequence[tuple[str, int, int]]):
        self.names = tuple(f[0] for f in fields)
        self.scale = np.array([10.0 ** f[1] for f in fields])
        self.limit = np.array([10.0 ** (f[2] - 1) - 1 for f in fields])  # room for a minus sign
        text = bytearray(b"{")
        slots: list[int] = []
        for i, (name, decimals, width) in enumerate(fields):
            text += (("," if i else "") + f'"{name}":').encode()
            slots.append(len(text))
            text += b" " * width
            if decimals:
                text += f"e-{decimals}".encode()
        text += b"}"
        self.template = np.frombuffer(bytes(text), dtype=np.uint8)
        self.length = len(text)
        self._slot_end = np.array([slots[j] + f[2] - 1 for j, f in enumerate(fields)], dtype=np.int64)

    def encode(self, values: np.ndarray) -> np.ndarray | None:
        """`values` (n, fields) -> (n, length) uint8 of JSON text; None if a value does not fit
        (non-finite or too large), for the caller's slower general path."""
        scaled = np.rint(values * self.scale)
        with np.errstate(invalid="ignore"):
            if not np.all(np.abs(scaled) <= self.limit):
                return None
        out = np.empty((values.shape[0], self.length), dtype=np.uint8)
        out[:] = self.template
        _render_digits(scaled.astype(np.int64), self._slot_end, out)
        return out

    def encode_json(self, values: np.ndarray) -> list[bytes]:
        """The general path: json.dumps per row, non-finite values as null."""
        out = []
        for row in values.tolist():
            d = {k: (None if not math.isfinite(v) else (int(v) if s == 1.0 else v)) for k, v, s in zip(self.names, row, self.scale)}
            out.append(json.dumps(d, separators=(",", ":")).encode())
        return out


# Decimals keep every value below its sensor's resolution; widths hold the rig's physical range.
TELEMETRY_FORMAT = FixedJsonFormat([
    ("t_us", 0, 14), ("seq", 0, 11), ("angle_deg", 4, 10), ("angular_velocity_deg_s", 3, 10), ("force_n", 4, 10),
    ("force_ref_n", 4, 10), ("command_force_n", 4, 10), ("command_speed_m_s", 6, 10), ("motor_speed_rpm", 2, 10),
    ("cable_speed_m_s", 6, 10), ("motor_force_n", 4, 10), ("status", 0, 7), ("faults", 0, 7), ("trial_index", 0, 6),
])  # fmt: skip
REFERENCE_FORMATS = {
    name: FixedJsonFormat([("t_us", 0, 14), ("trial_index", 0, 6), (name, decimals, 12)])
    for name, decimals in (("angle_deg", 4), ("force_n", 4), ("cable_speed_m_s", 6))
}


def archive_file_name(participant_id: str, protocol_name: str, start_unix_s: float, part: int = 1) -> str:
    """`{participant}_{protocol}_{YYYYmmdd-HHMMSS}[_partN].mcap` (UTC)."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(start_unix_s))
    suffix = f"_part{part}" if part > 1 else ""
    return f"{participant_id}_{protocol_name}_{stamp}{suffix}.mcap"


def new_archive_path(out_dir: Path, participant_id: str, protocol_name: str, start_unix_s: float, part: int = 1) -> Path:
    """A path in out_dir that does not exist yet: the standard name, then `-2`, `-3`, ... on a clash."""
    name = archive_file_name(participant_id, protocol_name, start_unix_s, part)
    path = out_dir / name
    n = 2
    while path.exists():
        path = out_dir / f"{Path(name).stem}-{n}.mcap"
        n += 1
    return path



def _message_headers(channel_id: int, log_time_ns: np.ndarray, payload_lengths: np.ndarray | int) -> np.ndarray:
    """MCAP Message record headers (opcode, record length, channel, sequence, log and publish
    time = log time) for a batch of messages, as one structured array."""
    hdr = np.empty(log_time_ns.shape[0], dtype=_MESSAGE_HEADER)
    hdr["op"] = Opcode.MESSAGE
    hdr["len"] = np.asarray(payload_lengths) + _MESSAGE_FIXED_LEN
    hdr["ch"] = channel_id
    hdr["seq"] = 0
    hdr["log"] = log_time_ns
    hdr["pub"] = log_time_ns
    return hdr

class ArchiveWriter:
    """Appends records to one new MCAP file; `close()` writes the summary and footer.

    Not thread-safe: the session serialises access. Every OSError from the file is
    raised as `ArchiveWriteError`, after which the writer only closes the file handle.
    """

    def __init__(
        self,
        path: Path,
        *,
        chunk_size: int = 1 << 20,
        flush_interval_s: float = 0.1,
        opener: Callable[[Path], IO[bytes]] | None = None,
        zstd_level: int = 1,
    ):
        self.path = Path(path)
        self.chunk_size = chunk_size
        self.flush_interval_s = flush_interval_s
        try:
            # "xb": never overwrite an existing archive, even if two sessions race for a name.
            self._file: IO[bytes] = opener(self.path) if opener else open(self.path, "xb")
        except FileExistsError as e:
            raise ArchiveWriteError(e.errno, f"archive {self.path} exists already; archives are never overwritten") from e
        except OSError as e:
            raise ArchiveWriteError(e.errno, f"cannot create archive {self.path}: {e.strerror or e}") from e
        self._compressor = zstandard.ZstdCompressor(level=zstd_level)
        self._offset = 0
        self._failed: ArchiveWriteError | None = None
        self._closed = False
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._topic_ids: dict[str, int] = {}
        self._chunk_parts: list[bytes] = []
        self._chunk_len = 0
        self._chunk_start_ns = 0
        self._chunk_end_ns = 0
        self._chunk_index_parts: dict[int, list[np.ndarray]] = defaultdict(list)
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = defaultdict(int)
        self._start_ns: int | None = None
        self._end_ns = 0
        self._chunk_count = 0
        self._last_flush = time.monotonic()
        self._write_raw(MCAP0_MAGIC)
        rb = RecordBuilder()
        Header(profile="", library=f"exoconsole; {LIBRARY_IDENTIFIER}").write(rb)
        self._write_raw(rb.end())

    # -- low level -------------------------------------------------------------------------------
    def _write_raw(self, data: bytes) -> None:
        if self._failed:
            raise self._failed
        try:
            self._file.write(data)
        except OSError as e:
            self._failed = ArchiveWriteError(e.errno, f"writing archive {self.path} failed: {e.strerror or e}")
            raise self._failed from e
        self._offset += len(data)

    def _write_records(self, *records: Any) -> int:
        """Write records outside chunks; returns the offset of the first."""
        rb = RecordBuilder()
        for r in records:
            r.write(rb)
        start = self._offset
        self._write_raw(rb.end())
        return start

    @property
    def failed(self) -> bool:
        return self._failed is not None

    @property
    def closed(self) -> bool:
        return self._closed

    # -- channels ----------------------------------------------------------------------------------
    def add_channel(self, topic: str, schema_name: str, schema: bytes) -> int:
        """Register a JSON channel with its JSON schema; returns the channel id."""
        schema_id = len(self._schemas) + 1
        s = Schema(id=schema_id, name=schema_name, encoding="jsonschema", data=schema)
        channel_id = len(self._channels) + 1
        c = Channel(id=channel_id, topic=topic, message_encoding="json", schema_id=schema_id, metadata={})
        self._write_records(s, c)
        self._schemas[schema_id] = s
        self._channels[channel_id] = c
        self._topic_ids[topic] = channel_id
        return channel_id

    def add_standard_channels(self) -> dict[str, int]:
        """The four channels of ARCHIVE.md, in its order."""
        for topic in TOPICS:
            self.add_channel(topic, json.loads(SCHEMAS[topic])["title"], SCHEMAS[topic])
        return dict(self._topic_ids)

    def channel_id(self, topic: str) -> int:
        return self._topic_ids[topic]

    # -- messages ---------------------------------------------------------------------------------
    def add_messages(self, channel_id: int, log_time_ns: np.ndarray | Sequence[int], data: Sequence[bytes]) -> None:
        """Append messages of one channel (log_time = publish_time, nanoseconds)."""
        n = len(data)
        if n == 0:
            return
        if self._failed:
            raise self._failed
        t = np.asarray(log_time_ns, dtype=np.uint64)
        lengths = np.fromiter(map(len, data), dtype=np.int64, count=n)
        hb = _message_headers(channel_id, t, lengths).tobytes()
        k = _MESSAGE_HEADER_SIZE
        heads = [hb[i : i + k] for i in range(0, n * k, k)]
        record_len = lengths + k
        offsets = (np.cumsum(record_len) - record_len).astype(np.uint64)
        self._append(channel_id, t, b"".join(chain.from_iterable(zip(heads, data))), offsets, int(record_len.sum()), n)

    def add_fixed_messages(self, channel_id: int, log_time_ns: np.ndarray, payload: np.ndarray) -> None:
        """Append messages of equal length: `payload` (n, length) uint8, one row per message
        (from `FixedJsonFormat.encode`). No Python step per message."""
        n, length = payload.shape
        if n == 0:
            return
        if self._failed:
            raise self._failed
        t = np.asarray(log_time_ns, dtype=np.uint64)
        k = _MESSAGE_HEADER_SIZE
        hdr = _message_headers(channel_id, t, length)
        records = np.empty((n, k + length), dtype=np.uint8)
        records[:, :k] = hdr.view(np.uint8).reshape(n, k)
        records[:, k:] = payload
        self._append(channel_id, t, records.tobytes(), np.arange(n, dtype=np.uint64) * (k + length), n * (k + length), n)

    def _append(self, channel_id: int, t: np.ndarray, data: bytes, rel_offsets: np.ndarray, size: int, n: int) -> None:
        self._chunk_parts.append(data)
        self._chunk_index_parts[channel_id].append(np.column_stack((t, rel_offsets + np.uint64(self._chunk_len))))
        t_min, t_max = int(t.min()), int(t.max())
        if self._chunk_len == 0:
            self._chunk_start_ns, self._chunk_end_ns = t_min, t_max
        else:
            self._chunk_start_ns = min(self._chunk_start_ns, t_min)
            self._chunk_end_ns = max(self._chunk_end_ns, t_max)
        self._chunk_len += size
        self._counts[channel_id] += n
        self._start_ns = t_min if self._start_ns is None else min(self._start_ns, t_min)
        self._end_ns = max(self._end_ns, t_max)
        if self._chunk_len >= self.chunk_size:
            self._finish_chunk()

    def add_message(self, channel_id: int, log_time_ns: int, data: bytes) -> None:
        self.add_messages(channel_id, [log_time_ns], [data])

    def _finish_chunk(self) -> None:
        if self._chunk_len == 0:
            return
        raw = b"".join(self._chunk_parts)
        chunk = Chunk(
            compression="zstd",
            data=self._compressor.compress(raw),
            message_start_time=self._chunk_start_ns,
            message_end_time=self._chunk_end_ns,
            uncompressed_crc=zlib.crc32(raw),
            uncompressed_size=len(raw),
        )
        rb = RecordBuilder()
        chunk.write(rb)
        chunk_bytes = rb.end()
        # Message indexes, one per channel, sorted by log time as the spec asks.
        index_parts = []
        index_offsets: dict[int, int] = {}
        pos = self._offset + len(chunk_bytes)
        for channel_id, parts in sorted(self._chunk_index_parts.items()):
            entries = np.concatenate(parts)
            entries = entries[np.argsort(entries[:, 0], kind="stable")]
            body = entries.astype("<u8").tobytes()
            rec = struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 2 + 4 + len(body), channel_id, len(body)) + body
            index_offsets[channel_id] = pos
            pos += len(rec)
            index_parts.append(rec)
        index_bytes = b"".join(index_parts)
        chunk_start = self._offset
        self._write_raw(chunk_bytes + index_bytes)
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=chunk.message_start_time,
                message_end_time=chunk.message_end_time,
                chunk_start_offset=chunk_start,
                chunk_length=len(chunk_bytes),
                message_index_offsets=index_offsets,
                message_index_length=len(index_bytes),
                compression=chunk.compression,
                compressed_size=len(chunk.data),
                uncompressed_size=chunk.uncompressed_size,
            )
        )
        self._chunk_count += 1
        self._chunk_parts = []
        self._chunk_len = 0
        self._chunk_index_parts = defaultdict(list)

    # -- metadata and attachments -----------------------------------------------------------------------
    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._finish_chunk()
        m = Metadata(name=name, metadata={str(k): str(v) for k, v in data.items()})
        start = self._offset
        rb = RecordBuilder()
        m.write(rb)
        b = rb.end()
        self._write_raw(b)
        self._metadata_indexes.append(MetadataIndex(offset=start, length=len(b), name=name))

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time_ns: int) -> None:
        self._finish_chunk()
        a = Attachment(create_time=log_time_ns, log_time=log_time_ns, name=name, media_type=media_type, data=data)
        rb = RecordBuilder()
        a.write(rb)
        b = rb.end()
        start = self._offset
        self._write_raw(b)
        self._attachment_indexes.append(
            AttachmentIndex(offset=start, length=len(b), create_time=log_time_ns, log_time=log_time_ns,
                            data_size=len(data), name=name, media_type=media_type)  # fmt: skip
        )

    # -- durability --------------------------------------------------------------------------------
    def flush(self) -> None:
        """Close the open chunk and hand everything to the operating system."""
        self._finish_chunk()
        try:
            self._file.flush()
        except OSError as e:
            self._failed = ArchiveWriteError(e.errno, f"writing archive {self.path} failed: {e.strerror or e}")
            raise self._failed from e
        self._last_flush = time.monotonic()

    def maybe_flush(self) -> None:
        """Flush when `flush_interval_s` of wall time went by since the last flush."""
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def close(self) -> None:
        """Write the summary and footer and close the file. Idempotent.

        After a write failure the file is only closed: it stays readable up to its last
        complete chunk (see `analysis.archive.read_archive`)."""
        if self._closed:
            return
        self._closed = True
        try:
            if not self._failed:
                self._finish_chunk()
                self._write_summary()
                self._file.flush()
        finally:
            try:
                self._file.close()
            except OSError as e:
                if not self._failed:
                    self._failed = ArchiveWriteError(e.errno, f"closing archive {self.path} failed: {e.strerror or e}")
                    raise self._failed from e

    def _write_summary(self) -> None:
        self._write_records(DataEnd(data_section_crc=0))
        summary_start = self._offset
        rb = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records: Sequence[Any]) -> None:
            start = rb.count
            for r in records:
                r.write(rb)
            if records:
                offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                             group_length=rb.count - start))  # fmt: skip

        stats = Statistics(
            message_count=sum(self._counts.values()),
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=len(self._attachment_indexes),
            metadata_count=len(self._metadata_indexes),
            chunk_count=self._chunk_count,
            message_start_time=self._start_ns or 0,
            message_end_time=self._end_ns,
            channel_message_counts=dict(self._counts),
        )
        group(Opcode.SCHEMA, list(self._schemas.values()))
        group(Opcode.CHANNEL, list(self._channels.values()))
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + rb.count
        for o in offsets:
            o.write(rb)
        summary = rb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start), crc)
        fb = RecordBuilder()
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc).write(fb)
        self._write_raw(summary + fb.end() + MCAP0_MAGIC)


def repair(path: Path, out_path: Path | None = None, raw: Any = None) -> tuple[Path, Any]:
    """Write a complete, indexed copy of a (possibly killed) archive beside it.

    Everything the salvage reader recovers is copied: metadata, attachments, every
    message of every complete chunk, byte for byte. The original is left untouched.
    Returns the new path and the recovered `analysis.archive.RawArchive`."""
    from analysis.archive import read_raw

    if raw is None:
        raw = read_raw(Path(path))
    if out_path is None:
        stem = Path(path).stem
        out_path = Path(path).with_name(f"{stem}_repaired.mcap")
        n = 2
        while out_path.exists():
            out_path = Path(path).with_name(f"{stem}_repaired{n}.mcap")
            n += 1
    w = ArchiveWriter(out_path)
    try:
        ids: dict[int, int] = {}
        for cid, (topic, schema_name, schema) in raw.channels.items():
            ids[cid] = w.add_channel(topic, schema_name, schema)
        for name, data in raw.metadata_records:
            w.add_metadata(name, data)
        for name, media_type, data, log_time in raw.attachment_records:
            w.add_attachment(name, media_type, data, log_time)
        # Runs of one channel keep the file's message order and cost one batch each.
        for cid, run in groupby(raw.messages, key=lambda m: m[0]):
            if cid in ids:
                msgs = list(run)
                w.add_messages(ids[cid], [m[1] for m in msgs], [m[2] for m in msgs])
    finally:
        w.close()
    return out_path, raw

