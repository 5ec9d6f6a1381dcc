"""Reading session archives (MCAP, format in `console/ARCHIVE.md`), complete or salvaged.

One path reads both: records are walked in file order, as the mcap stream
reader does, which is the only way to recover a file that was killed before its
summary was written (the seeking reader returns nothing for such a file); the
library's record classes parse each record. Message indexes are skipped and
chunk contents parsed here, because a session holds about a million small
messages; the console's fixed-layout JSON telemetry is decoded with numpy.

    arc = read_archive("P03_suit-study_20260101-120000.mcap")
    arc.telemetry["force_n"], arc.events[0]["type"], arc.complete
"""
from __future__ import annotations

import json
import re
import struct
import zlib
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Chunk, Metadata, Schema
from mcap.opcode import Opcode

TELEMETRY_COLUMNS = (
    "t_us", "seq", "angle_deg", "angular_velocity_deg_s", "force_n", "force_ref_n", "command_force_n",
    "command_speed_m_s", "motor_speed_rpm", "cable_speed_m_s", "status", "faults", "trial_index",
)  # fmt: skip
REFERENCE_COLUMNS = ("t_us", "trial_index", "angle_deg", "force_n", "cable_speed_m_s")
_INTEGER_COLUMNS = {"t_us", "seq", "status", "faults", "trial_index"}
_MESSAGE_OPCODE = 0x05
_MAGIC = b"\x89MCAP0\r\n"


class ArchiveError(Exception):
    """The file is not a readable archive. The message says which file and why."""


@dataclass
class RawArchive:
    """Every record recovered from a file, undecoded, in file order."""

    path: Path
    complete: bool
    note: str
    channels: dict[int, tuple[str, str, bytes]] = field(default_factory=dict)  # id -> (topic, schema name, schema)
    metadata_records: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    attachment_records: list[tuple[str, str, bytes, int]] = field(default_factory=list)  # name, media type, data, log time
    messages: list[tuple[int, int, bytes]] = field(default_factory=list)  # channel id, log_time_ns, data
    chunks: int = 0
    schemas: dict[int, tuple[str, bytes]] = field(default_factory=dict)  # id -> (name, schema)

    def topic_messages(self, topic: str) -> list[tuple[int, bytes]]:
        ids = {cid for cid, (t, _, _) in self.channels.items() if t == topic}
        return [(t, d) for cid, t, d in self.messages if cid in ids]


@dataclass
class Archive:
    """A decoded session archive (see `read_archive`)."""

    path: Path
    complete: bool  # False: salvaged from a file without summary/footer
    note: str
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]
    telemetry: dict[str, np.ndarray]
    reference: dict[str, np.ndarray]
    events: list[dict[str, Any]]
    configs: list[dict[str, Any]]
    message_counts: dict[str, int] = field(default_factory=dict)
    start_ns: int = 0
    end_ns: int = 0

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9 if self.end_ns > self.start_ns else 0.0

    def trial_telemetry(self, trial_index: int) -> dict[str, np.ndarray]:
        """The telemetry columns of one trial's samples."""
        keep = self.telemetry["trial_index"] == trial_index
        return {k: v[keep] for k, v in self.telemetry.items()}


def _parse_chunk(chunk: Chunk, raw: RawArchive) -> None:
    if chunk.compression == "zstd":
        data = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "":
        data = chunk.data
    elif chunk.compression == "lz4":
        import lz4.frame  # type: ignore[import-not-found]

        data = lz4.frame.decompress(chunk.data)
    else:
        raise ArchiveError(f"{raw.path}: unsupported chunk compression {chunk.compression!r}")
    if len(data) != chunk.uncompressed_size or (chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc):
        raise ValueError("chunk CRC or size mismatch")
    pos, end = 0, len(data)
    unpack_head = struct.Struct("<BQ").unpack_from
    unpack_msg = struct.Struct("<HIQ").unpack_from
    out = raw.messages
    while pos < end:
        op, length = unpack_head(data, pos)
        body = pos + 9
        if op == _MESSAGE_OPCODE:
            cid, _seq, log_time = unpack_msg(data, body)
            out.append((cid, log_time, data[body + 22 : body + length]))
        elif op in (0x03, 0x04):
            rec = ReadDataStream(BytesIO(data[body : body + length]))
            _take(Schema.read(rec) if op == 0x03 else Channel.read(rec), raw)
        pos = body + length
    raw.chunks += 1


def _take(record: Any, raw: RawArchive) -> None:
    if isinstance(record, Schema):
        raw.schemas[record.id] = (record.name, bytes(record.data))
    elif isinstance(record, Channel):
        name, schema = raw.schemas.get(record.schema_id, ("", b""))
        raw.channels[record.id] = (record.topic, name, schema)
    elif isinstance(record, Metadata):
        raw.metadata_records.append((record.name, dict(record.metadata)))
    elif isinstance(record, Attachment):
        raw.attachment_records.append((record.name, record.media_type, bytes(record.data), record.log_time))


def _walk_records(f: Any, raw: RawArchive) -> None:
    """Read records in file order (what the mcap stream reader does), skipping the message
    indexes, which a reader in file order does not need. Raises at a torn end."""
    unpack_head = struct.Struct("<BQ").unpack
    seen_data_end = False
    while True:
        head = f.read(9)
        if len(head) < 9:
            raise EOFError("file ends inside a record header")
        op, length = unpack_head(head)
        if op == Opcode.MESSAGE_INDEX:
            f.seek(length, 1)
            continue
        if length > 1 << 32:
            raise ValueError(f"record length {length} is implausible")
        body = f.read(length)
        if len(body) < length:
            raise EOFError("file ends inside a record")
        if op == Opcode.FOOTER:
            if f.read(8) != _MAGIC:
                raise EOFError("file ends inside its closing magic")
            raw.complete = True
            return
        if op == Opcode.DATA_END:
            seen_data_end = True
            continue
        if seen_data_end:
            continue  # the summary repeats what the data section held
        if op == Opcode.MESSAGE:  # outside chunks (files written without chunking)
            cid, _seq, log_time = struct.unpack_from("<HIQ", body)
            raw.messages.append((cid, log_time, body[22:]))
            continue
        reader = _RECORD_READERS.get(op)
        if reader is None:
            continue
        record = reader(ReadDataStream(BytesIO(body)))
        if isinstance(record, Chunk):
            _parse_chunk(record, raw)
        else:
            _take(record, raw)


_RECORD_READERS = {
    Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read, Opcode.CHUNK: Chunk.read,
    Opcode.METADATA: Metadata.read, Opcode.ATTACHMENT: Attachment.read,
}  # fmt: skip


def read_raw(path: Path | str) -> RawArchive:
    """Recover every record of an archive in file order, stopping cleanly at a torn end.

    Raises ArchiveError if the file is missing or not MCAP at all."""
    path = Path(path)
    try:
        f = open(path, "rb")
    except OSError as e:
        raise ArchiveError(f"cannot open archive {path}: {e.strerror or e}") from e
    raw = RawArchive(path=path, complete=False, note="")
    with f:
        head = f.read(8)
        if head == b"":
            raise ArchiveError(f"{path} is empty: the session was stopped before anything was written")
        if head != _MAGIC:
            raise ArchiveError(f"{path} is not an MCAP archive (its first bytes are {head[:8]!r})")
        try:
            _walk_records(f, raw)
        except ArchiveError:
            raise
        except (McapError, EOFError, ValueError, struct.error, zstandard.ZstdError, MemoryError) as e:
            raw.note = (
                f"salvaged: the file ends without a summary (killed or disk full); "
                f"kept {raw.chunks} complete chunks, {len(raw.messages)} messages, and dropped the torn end ({e})"
            )
    if raw.complete:
        raw.note = "complete"
    return raw


_SLOT = re.compile(rb'"([A-Za-z0-9_]+)":( *-?[0-9]+)(?:e-([0-9]+))?(?=[,}])')


def _fixed_columns(datas: list[bytes], names: tuple[str, ...]) -> dict[str, np.ndarray] | None:
    """Decode equally long messages whose numbers sit in the same columns (as the console's
    writer makes them) with numpy; None when they are not like that (then json decodes them)."""
    first = datas[0]
    n, length = len(datas), len(first)
    slots = [(m.group(1).decode(), m.start(2), m.end(2), int(m.group(3) or 0)) for m in _SLOT.finditer(first)]
    if not slots or any(len(d) != length for d in datas):
        return None
    block = np.frombuffer(b"".join(datas), dtype=np.uint8).reshape(n, length)
    fixed = np.ones(length, dtype=bool)
    for _, a, b, _ in slots:
        fixed[a:b] = False
    if not np.all(block[:, fixed] == block[0, fixed]):
        return None
    cols: dict[str, np.ndarray] = {}
    for name, a, b, exp in slots:
        chars = block[:, a:b]
        is_digit = (chars >= 48) & (chars <= 57)
        if not np.all(is_digit | (chars == 32) | (chars == 45)):
            return None
        digits = np.where(is_digit, chars - 48, 0).astype(np.int64)
        weights = 10 ** np.arange(b - a - 1, -1, -1, dtype=np.int64)
        value = digits @ weights * np.where((chars == 45).any(axis=1), -1, 1)
        cols[name] = value if exp == 0 else value / 10.0**exp
    out: dict[str, np.ndarray] = {}
    for k in names:
        if k in _INTEGER_COLUMNS:
            out[k] = cols[k].astype(np.int64) if k in cols else np.full(n, -1, dtype=np.int64)
        else:
            out[k] = cols[k].astype(np.float64) if k in cols else np.full(n, np.nan)
    return out


def _columns(datas: list[bytes], names: tuple[str, ...]) -> dict[str, np.ndarray]:
    if not datas:
        return {k: np.zeros(0, dtype=np.int64 if k in _INTEGER_COLUMNS else np.float64) for k in names}
    # Group messages by length: the console writes fixed-layout JSON, decoded with numpy.
    by_len: dict[int, list[int]] = {}
    for i, d in enumerate(datas):
        by_len.setdefault(len(d), []).append(i)
    if len(by_len) <= 8:
        parts = []
        for idx in by_len.values():
            cols = _fixed_columns([datas[i] for i in idx], names)
            if cols is None:
                break
            parts.append((np.array(idx), cols))
        else:
            order = np.argsort(np.concatenate([p[0] for p in parts]), kind="stable")
            return {k: np.concatenate([p[1][k] for p in parts])[order] for k in names}
    # One json.loads over the whole array is much faster than one per message.
    rows = json.loads(b"[" + b",".join(datas) + b"]")
    nan = float("nan")
    cols: dict[str, np.ndarray] = {}
    for k in names:
        if k in _INTEGER_COLUMNS:
            cols[k] = np.array([r.get(k, -1) for r in rows], dtype=np.int64)
        else:
            cols[k] = np.array([r.get(k, nan) for r in rows], dtype=np.float64)
    return cols


def read_archive(path: Path | str) -> Archive:
    """Read a session archive, salvaging a file that has no summary (`complete` False then).

    Raises ArchiveError with a clear message for a file that is missing or not an archive."""
    raw = read_raw(path)
    by_topic: dict[str, list[tuple[int, bytes]]] = {}
    topic_of = {cid: t for cid, (t, _, _) in raw.channels.items()}
    for cid, t, d in raw.messages:
        by_topic.setdefault(topic_of.get(cid, f"#{cid}"), []).append((t, d))
    metadata: dict[str, dict[str, str]] = {}
    for name, data in raw.metadata_records:
        metadata.setdefault(name, {}).update(data)
    attachments = {name: data for name, _, data, _ in raw.attachment_records}
    tel = by_topic.get("/telemetry", [])
    ref = by_topic.get("/reference", [])
    try:
        telemetry = _columns([d for _, d in tel], TELEMETRY_COLUMNS)
        reference = _columns([d for _, d in ref], REFERENCE_COLUMNS)
        events = [json.loads(d) for _, d in by_topic.get("/events", [])]
        configs = [json.loads(d) for _, d in by_topic.get("/config", [])]
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ArchiveError(f"{raw.path}: a message is not valid JSON ({e})") from e
    times = [t for _, t, _ in raw.messages]
    return Archive(
        path=raw.path,
        complete=raw.complete,
        note=raw.note,
        metadata=metadata,
        attachments=attachments,
        telemetry=telemetry,
        reference=reference,
        events=events,
        configs=configs,
        message_counts={topic: len(v) for topic, v in by_topic.items()},
        start_ns=min(times) if times else 0,
        end_ns=max(times) if times else 0,
    )
