"""Reading session archives (MCAP, format in `console/ARCHIVE.md`), complete or salvaged.

One path reads both: records are walked in file order, as the mcap stream
reader does, which is the only way to recover a file that was killed before its
summary was written (the seeking reader returns nothing for such a file); the
library's record classes parse each record. Message indexes are skipped and
chunk contents parsed here, because a session holds about a million small
messages; the console's fixed-layout JSON telemetry is decoded with numpy.

    arc = read_archive("P03_suit-study_20260101-120000.mcap")
    arc.telemetry["force_n"], arc.events[0]["type"], arc.complete

An analysis that needs a few columns names them, `read_archive(path, columns=("t_us",
"force_n"))`: decoding is most of the reading time, so only those are decoded while reading
and any other column when it is first used.
"""
from __future__ import annotations

import json
import re
import struct
import zlib
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

import numba
import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Chunk, Metadata, Schema
from mcap.opcode import Opcode

TELEMETRY_COLUMNS = (
    "t_us", "seq", "angle_deg", "angular_velocity_deg_s", "force_n", "force_ref_n", "command_force_n",
    "command_speed_m_s", "motor_speed_rpm", "cable_speed_m_s", "motor_force_n", "status", "faults", "trial_index",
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
    segments: list[MessageSegment] = field(default_factory=list)  # messages, chunk by chunk, in file order
    chunks: int = 0
    schemas: dict[int, tuple[str, bytes]] = field(default_factory=dict)  # id -> (name, schema)

    @property
    def messages(self) -> list[tuple[int, int, bytes]]:
        """Every message as (channel id, log_time_ns, data), in file order (built on demand)."""
        return [(int(c), int(t), seg.buf[a:b].tobytes()) for seg in self.segments
                for c, t, a, b in zip(seg.channel_id, seg.log_time_ns, seg.start, seg.end)]  # fmt: skip

    @property
    def message_count(self) -> int:
        return sum(len(seg.channel_id) for seg in self.segments)

    def channel_ids(self, topic: str) -> list[int]:
        return [cid for cid, (t, _, _) in self.channels.items() if t == topic]

    def topic_messages(self, topic: str) -> list[tuple[int, bytes]]:
        """(log_time_ns, data) of one topic's messages, in file order."""
        times, parts = _topic_messages(self, topic)
        return list(zip(times.tolist(), _topic_bytes(parts)))


@dataclass
class MessageSegment:
    """The messages of one chunk: its decompressed bytes and, per message, the channel id,
    log time and where its data lies in `buf`."""

    buf: np.ndarray  # uint8
    channel_id: np.ndarray  # int64
    log_time_ns: np.ndarray  # int64
    start: np.ndarray  # int64, data start in buf
    end: np.ndarray  # int64, data end in buf


@dataclass
class Archive:
    """A decoded session archive (see `read_archive`)."""

    path: Path
    complete: bool  # False: salvaged from a file without summary/footer
    note: str
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]
    telemetry: Mapping[str, np.ndarray]  # a dict, or `Columns` when read with `columns=`
    reference: Mapping[str, np.ndarray]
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


class Columns(Mapping[str, np.ndarray]):
    """One topic's columns by name: those asked for at read time are decoded already; the first
    use of any other decodes all the rest (one pass), after which the chunks' bytes are let go."""

    def __init__(self, names: tuple[str, ...], decoded: dict[str, np.ndarray],
                 parts: list[tuple[MessageSegment, np.ndarray]]) -> None:  # fmt: skip
        self._names = names
        self._decoded = decoded
        self._parts: list[tuple[MessageSegment, np.ndarray]] | None = parts

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self._decoded and name in self._names and self._parts is not None:
            rest = tuple(k for k in self._names if k not in self._decoded)
            self._decoded.update(_topic_columns(self._parts, rest))
            self._parts = None
        return self._decoded[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)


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
    buf = np.frombuffer(data, dtype=np.uint8)
    ops, cids, times, starts, ends, clean = _scan_records(buf)
    if not clean:
        raise ValueError("a record runs past the end of its chunk")
    for k in np.nonzero((ops == 0x03) | (ops == 0x04))[0]:  # schemas and channels written inside chunks
        rec = ReadDataStream(BytesIO(data[starts[k] : ends[k]]))
        _take(Schema.read(rec) if ops[k] == 0x03 else Channel.read(rec), raw)
    m = ops == _MESSAGE_OPCODE
    raw.segments.append(MessageSegment(buf, cids[m], times[m], starts[m], ends[m]))
    raw.chunks += 1


@numba.njit(cache=True)
def _scan_records(buf: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
    """Walk the records of a chunk: opcode, channel id, log time (messages) and the data span of each;
    `clean` is False when the last record runs past the end."""
    n = buf.size
    cap = n // 9 + 1
    ops = np.empty(cap, np.uint8)
    cids = np.zeros(cap, np.int64)
    times = np.zeros(cap, np.int64)
    starts = np.empty(cap, np.int64)
    ends = np.empty(cap, np.int64)
    k = 0
    pos = 0
    while pos + 9 <= n:
        length = np.int64(0)
        for b in range(8):
            length |= np.int64(buf[pos + 1 + b]) << (8 * b)
        body = pos + 9
        if length < 0 or body + length > n:
            return ops[:k], cids[:k], times[:k], starts[:k], ends[:k], False
        op = buf[pos]
        ops[k] = op
        starts[k] = body
        ends[k] = body + length
        if op == 0x05 and length >= 22:
            cids[k] = np.int64(buf[body]) | (np.int64(buf[body + 1]) << 8)
            t = np.int64(0)
            for b in range(8):
                t |= np.int64(buf[body + 6 + b]) << (8 * b)
            times[k] = t
            starts[k] = body + 22
        k += 1
        pos = body + length
    return ops[:k], cids[:k], times[:k], starts[:k], ends[:k], pos == n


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
            one = np.array([0], dtype=np.int64)
            raw.segments.append(MessageSegment(np.frombuffer(body, dtype=np.uint8), one + cid, one + log_time,
                                               one + 22, one + len(body)))  # fmt: skip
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
                f"kept {raw.chunks} complete chunks, {raw.message_count} messages, and dropped the torn end ({e})"
            )
    if raw.complete:
        raw.note = "complete"
    return raw


_SLOT = re.compile(rb'"([A-Za-z0-9_]+)":( *-?[0-9]+)(?:e-([0-9]+))?(?=[,}])')


def _fixed_columns(sources: list[tuple[np.ndarray, np.ndarray]], length: int, names: tuple[str, ...]) -> dict[str, np.ndarray] | None:
    """Decode the columns `names` of messages of `length` bytes whose numbers sit in the same
    columns (as the console's writer makes them), in place in their chunks' bytes: `sources` =
    (chunk buffer, message data starts). None when they are not like that (then json decodes them).
    Every message's text outside the number slots is checked against the first's; only the
    asked-for numbers are parsed."""
    buf0, starts0 = sources[0]
    first = buf0[starts0[0] : starts0[0] + length].tobytes()
    slots = [(m.group(1).decode(), m.start(2), m.end(2), int(m.group(3) or 0)) for m in _SLOT.finditer(first)]
    if not slots:
        return None
    fixed = np.ones(length, dtype=np.bool_)
    for _, a, b, _ in slots:
        fixed[a:b] = False
    fixed_mask = np.where(fixed, 0xFF, 0).astype(np.uint8)
    template = np.frombuffer(first, dtype=np.uint8)
    wanted = [s for s in slots if s[0] in names]
    spans = np.array([(a, b) for _, a, b, _ in wanted], dtype=np.int64).reshape(-1, 2)
    n = sum(len(st) for _, st in sources)
    values = np.empty((len(wanted), n), dtype=np.int64)
    row = 0
    for buf, starts in sources:
        if not _decode_slots(buf, starts, template, fixed_mask, spans, values, row):
            return None
        row += len(starts)
    cols: dict[str, np.ndarray] = {}
    for j, (name, _, _, exp) in enumerate(wanted):
        cols[name] = values[j] if exp == 0 else values[j] / 10.0**exp
    return _named(cols, names, n)


@numba.njit(cache=True)
def _decode_slots(buf: np.ndarray, starts: np.ndarray, template: np.ndarray, fixed_mask: np.ndarray,
                  spans: np.ndarray, out: np.ndarray, row0: int) -> bool:  # fmt: skip
    """Integers of the space-padded slots [a, b) of each message (data at buf[starts[i]:]) into
    out[slot, row0 + i]; False when a message's text outside the slots (where `fixed_mask` is
    0xFF) differs from `template`, or a slot holds anything but digits, spaces and a leading
    minus (then the caller decodes the JSON in general)."""
    length = template.size
    for i in range(starts.size):
        s0 = starts[i]
        differ = np.uint8(0)
        for c in range(length):  # the whole message, masked, without an early exit: it vectorises
            differ |= (buf[s0 + c] ^ template[c]) & fixed_mask[c]
        if differ != 0:
            return False
        for j in range(spans.shape[0]):
            v = np.int64(0)
            neg = False
            seen = False
            for c in range(spans[j, 0], spans[j, 1]):
                ch = buf[s0 + c]
                if 48 <= ch <= 57:
                    v = v * 10 + (ch - 48)
                    seen = True
                elif ch == 45 and not seen and not neg:
                    neg = True
                elif ch != 32 or seen or neg:
                    return False
            if not seen:
                return False
            out[j, row0 + i] = -v if neg else v
    return True


def _named(cols: dict[str, Any], names: tuple[str, ...], n: int) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for k in names:
        if k in _INTEGER_COLUMNS:
            out[k] = np.asarray(cols[k], dtype=np.int64) if k in cols else np.full(n, -1, dtype=np.int64)
        else:
            out[k] = np.asarray(cols[k], dtype=np.float64) if k in cols else np.full(n, np.nan)
    return out


def _topic_messages(raw: RawArchive, topic: str) -> tuple[np.ndarray, list[tuple[MessageSegment, np.ndarray]]]:
    """Log times and (segment, message indexes) of one topic, in file order."""
    ids = raw.channel_ids(topic)
    parts = []
    for seg in raw.segments:
        mine = seg.channel_id == ids[0] if len(ids) == 1 else np.isin(seg.channel_id, ids)
        idx = np.flatnonzero(mine)
        if idx.size:
            parts.append((seg, idx))
    times = np.concatenate([seg.log_time_ns[idx] for seg, idx in parts]) if parts else np.zeros(0, np.int64)
    return times, parts


def _topic_bytes(parts: list[tuple[MessageSegment, np.ndarray]]) -> list[bytes]:
    return [seg.buf[seg.start[i] : seg.end[i]].tobytes() for seg, idx in parts for i in idx]


def _topic_columns(parts: list[tuple[MessageSegment, np.ndarray]], names: tuple[str, ...]) -> dict[str, np.ndarray]:
    n = sum(idx.size for _, idx in parts)
    if n == 0 or not names:
        return _named({}, names, n)
    lengths = [seg.end[idx] - seg.start[idx] for seg, idx in parts]
    all_lengths = np.concatenate(lengths)
    lo, hi = int(all_lengths.min()), int(all_lengths.max())
    groups = np.array([lo]) if lo == hi else np.unique(all_lengths)
    if groups.size == 1:
        # The usual case: every message of the topic has the same layout.
        cols = _fixed_columns([(seg.buf, seg.start[idx]) for seg, idx in parts], int(groups[0]), names)
        if cols is not None:
            return cols
    elif groups.size <= 8:
        # The console writes fixed-layout JSON: decode each length group in place (numba).
        out = {k: np.empty(n, dtype=np.int64 if k in _INTEGER_COLUMNS else np.float64) for k in names}
        for length in groups:
            sources = []
            for (seg, idx), seg_lengths in zip(parts, lengths):
                sel = idx[seg_lengths == length]
                if sel.size:
                    sources.append((seg.buf, seg.start[sel]))
            cols = _fixed_columns(sources, int(length), names)
            if cols is None:
                break
            where = all_lengths == length
            for k in names:
                out[k][where] = cols[k]
        else:
            return out
    # One json.loads over the whole array is much faster than one per message.
    rows = json.loads(b"[" + b",".join(_topic_bytes(parts)) + b"]")
    nan = float("nan")
    return _named({k: [r.get(k, -1 if k in _INTEGER_COLUMNS else nan) for r in rows] for k in names}, names, n)


def read_archive(path: Path | str, columns: Iterable[str] | None = None) -> Archive:
    """Read a session archive, salvaging a file that has no summary (`complete` False then).

    `columns`: the /telemetry and /reference columns to decode while reading (what an analysis
    uses: decoding is most of the reading time); any other column is decoded when first used
    (`Columns`). None decodes every column now.

    Raises ArchiveError with a clear message for a file that is missing or not an archive."""
    raw = read_raw(path)
    wanted = None if columns is None else set(columns)
    metadata: dict[str, dict[str, str]] = {}
    for name, data in raw.metadata_records:
        metadata.setdefault(name, {}).update(data)
    attachments = {name: data for name, _, data, _ in raw.attachment_records}
    counts: dict[str, int] = {}
    decoded: dict[str, Any] = {}
    start_ns, end_ns = None, 0
    try:
        for topic in sorted({t for t, _, _ in raw.channels.values()}):
            times, parts = _topic_messages(raw, topic)
            counts[topic] = int(times.size)
            if times.size:
                start_ns = int(times.min()) if start_ns is None else min(start_ns, int(times.min()))
                end_ns = max(end_ns, int(times.max()))
            names = {"/telemetry": TELEMETRY_COLUMNS, "/reference": REFERENCE_COLUMNS}.get(topic)
            if names is not None:
                if wanted is None:
                    decoded[topic] = _topic_columns(parts, names)
                else:
                    now = _topic_columns(parts, tuple(k for k in names if k in wanted))
                    decoded[topic] = Columns(names, now, parts) if times.size else _named({}, names, 0)
            elif topic in ("/events", "/config"):
                decoded[topic] = [json.loads(d) for d in _topic_bytes(parts)]
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ArchiveError(f"{raw.path}: a message is not valid JSON ({e})") from e
    telemetry = decoded.get("/telemetry") or _named({}, TELEMETRY_COLUMNS, 0)
    reference = decoded.get("/reference") or _named({}, REFERENCE_COLUMNS, 0)
    events = decoded.get("/events", [])
    configs = decoded.get("/config", [])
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
        message_counts={t: n for t, n in counts.items() if n},
        start_ns=start_ns or 0,
        end_ns=end_ns,
    )


def warm_up() -> None:
    """Load the compiled decoders (numba's cache) now, e.g. in a parent process before it forks
    workers, so that each worker does not pay the load again."""
    chunk = np.frombuffer(bytes(9), dtype=np.uint8)  # read-only, as chunk bytes are (numba types it so)
    empty = np.zeros(0, dtype=np.int64)
    _scan_records(chunk)
    mask = np.zeros(9, dtype=np.uint8)
    _decode_slots(chunk, empty, chunk, mask, np.zeros((0, 2), dtype=np.int64), np.zeros((0, 0), dtype=np.int64), 0)
