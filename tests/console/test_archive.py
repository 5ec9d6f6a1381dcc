"""The archive writer and reader on real MCAP files: format, crash safety, salvage, repair."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from analysis.archive import ArchiveError, read_archive, read_raw
from console.archive import (
    EVENTS_TOPIC,
    REFERENCE_FORMATS,
    REFERENCE_TOPIC,
    TELEMETRY_FORMAT,
    TELEMETRY_TOPIC,
    ArchiveWriteError,
    ArchiveWriter,
    FixedJsonFormat,
    archive_file_name,
    new_archive_path,
    repair,
)
from session_fixtures import full_disk_opener

T0_NS = 1_700_000_000 * 10**9
_N_FLOAT_FIELDS = len(TELEMETRY_FORMAT.names) - 5  # all but t_us, seq, status, faults, trial_index
_TRIAL = TELEMETRY_FORMAT.names.index("trial_index")


def _telemetry_rows(n: int, start: int = 0, trial_index: int = 0, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t_us = (start + np.arange(n)) * 5000
    cols = [t_us, start + np.arange(n)] + [rng.uniform(-200, 200, n) for _ in range(_N_FLOAT_FIELDS)] + [np.full(n, 19), np.zeros(n), np.full(n, trial_index)]
    return np.column_stack(cols).astype(np.float64)


def _write_session(path: Path, n_batches: int = 20, batch: int = 500, flush_each: bool = False) -> np.ndarray:
    w = ArchiveWriter(path)
    ids = w.add_standard_channels()
    w.add_metadata("session", {"session_id": "abc", "part": "1"})
    w.add_attachment("protocol.toml", "application/toml", b'name = "x"\n', T0_NS)
    rows = []
    for b in range(n_batches):
        r = _telemetry_rows(batch, start=b * batch, trial_index=b % 3, seed=b)
        rows.append(r)
        w.add_fixed_messages(ids[TELEMETRY_TOPIC], T0_NS + r[:, 0].astype(np.int64) * 1000, TELEMETRY_FORMAT.encode(r))
        ref = np.column_stack((r[:, 0], r[:, _TRIAL], r[:, 2]))
        w.add_fixed_messages(ids[REFERENCE_TOPIC], T0_NS + r[:, 0].astype(np.int64) * 1000, REFERENCE_FORMATS["angle_deg"].encode(ref))
        ev = {"t_us": int(r[0, 0]), "type": "trial_start", "trial_index": b, "source": "session", "detail": {}}
        w.add_message(ids[EVENTS_TOPIC], T0_NS + int(r[0, 0]) * 1000, json.dumps(ev).encode())
        if flush_each:
            w.flush()
    w.close()
    return np.concatenate(rows)


def test_round_trip_keeps_every_value_at_its_resolution(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    rows = _write_session(path)
    arc = read_archive(path)
    assert arc.complete and arc.note == "complete"
    assert arc.message_counts == {TELEMETRY_TOPIC: len(rows), REFERENCE_TOPIC: len(rows), EVENTS_TOPIC: 20}
    for j, name in enumerate(TELEMETRY_FORMAT.names):
        resolution = 1 / TELEMETRY_FORMAT.scale[j]
        assert np.max(np.abs(arc.telemetry[name] - rows[:, j])) <= resolution / 2 + 1e-12, name
    assert np.array_equal(arc.reference["trial_index"], rows[:, _TRIAL].astype(int))
    assert np.all(np.isnan(arc.reference["force_n"]))
    assert arc.metadata["session"]["session_id"] == "abc"
    assert arc.attachments["protocol.toml"] == b'name = "x"\n'
    assert [e["trial_index"] for e in arc.events] == list(range(20))


def test_the_mcap_library_indexes_the_file_and_reads_json(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    rows = _write_session(path)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        by_topic = {c.topic: c for c in summary.channels.values()}
        assert {c.message_encoding for c in by_topic.values()} == {"json"}
        assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}
        assert summary.statistics.channel_message_counts[by_topic[TELEMETRY_TOPIC].id] == len(rows)
        # Indexed, time-ordered reading through the summary works and the payload is JSON.
        n = 0
        for schema, channel, message in reader.iter_messages(topics=[TELEMETRY_TOPIC], log_time_order=True):
            d = json.loads(message.data)
            assert message.log_time == T0_NS + d["t_us"] * 1000 == message.publish_time
            n += 1
        assert n == len(rows)
        assert {a.name for a in reader.iter_attachments()} == {"protocol.toml"}
        assert [m.name for m in reader.iter_metadata()] == ["session"]


def test_schemas_are_json_schema_of_the_fields(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    _write_session(path, n_batches=1)
    raw = read_raw(path)
    schemas = {topic: json.loads(schema) for topic, _, schema in raw.channels.values()}
    assert set(schemas[TELEMETRY_TOPIC]["properties"]) == set(TELEMETRY_FORMAT.names)
    assert schemas[TELEMETRY_TOPIC]["properties"]["t_us"]["type"] == "integer"
    assert schemas[TELEMETRY_TOPIC]["properties"]["force_n"]["type"] == "number"
    assert set(schemas[EVENTS_TOPIC]["required"]) == {"t_us", "type", "trial_index", "source", "detail"}


def test_an_existing_file_is_never_overwritten(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(ArchiveWriteError, match="never overwritten"):
        ArchiveWriter(path)
    assert path.read_bytes() == b"precious"
    # The name helper steps around existing files instead.
    name = archive_file_name("P03", "mjt", 1_700_000_000.0)
    assert name == "P03_mjt_20231114-221320.mcap"
    (tmp_path / name).write_bytes(b"x")
    assert new_archive_path(tmp_path, "P03", "mjt", 1_700_000_000.0).name == "P03_mjt_20231114-221320-2.mcap"
    assert archive_file_name("P03", "mjt", 1_700_000_000.0, part=2) == "P03_mjt_20231114-221320_part2.mcap"


def test_flushed_data_is_readable_while_the_writer_is_still_open(tmp_path: Path) -> None:
    path = tmp_path / "open.mcap"
    w = ArchiveWriter(path, flush_interval_s=0.0)
    ids = w.add_standard_channels()
    r = _telemetry_rows(100)
    w.add_fixed_messages(ids[TELEMETRY_TOPIC], T0_NS + r[:, 0].astype(np.int64) * 1000, TELEMETRY_FORMAT.encode(r))
    w.maybe_flush()  # interval 0: flushes now, as the session does at least every second
    arc = read_archive(path)  # what a SIGKILL at this moment would leave
    assert not arc.complete and "salvaged" in arc.note
    assert len(arc.telemetry["t_us"]) == 100
    w.close()
    assert read_archive(path).complete


@settings(max_examples=25, deadline=None)
@given(cut=st.floats(min_value=0.0, max_value=1.0))
def test_a_file_cut_anywhere_salvages_a_prefix_of_whole_chunks(tmp_path_factory: pytest.TempPathFactory, cut: float) -> None:
    d = tmp_path_factory.mktemp("cut")
    full = d / "full.mcap"
    rows = _write_session(full, n_batches=12, batch=200, flush_each=True)
    data = full.read_bytes()
    cut_at = max(8, int(len(data) * cut))
    killed = d / "killed.mcap"
    killed.write_bytes(data[:cut_at])
    arc = read_archive(killed)
    got = arc.telemetry["t_us"]
    assert np.array_equal(got, rows[: len(got), 0].astype(np.int64))  # a prefix, nothing invented
    assert arc.complete == (cut_at == len(data))
    if cut_at < len(data):
        assert "salvaged" in arc.note


def test_repair_writes_a_complete_indexed_copy_beside_a_killed_file(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    _write_session(full, n_batches=10, batch=300, flush_each=True)
    data = full.read_bytes()
    killed = tmp_path / "killed.mcap"
    killed.write_bytes(data[: int(len(data) * 0.6)])
    before = read_archive(killed)
    out, raw = repair(killed)
    assert out == tmp_path / "killed_repaired.mcap" and killed.read_bytes() == data[: int(len(data) * 0.6)]
    after = read_archive(out)
    assert after.complete
    assert np.array_equal(after.telemetry["t_us"], before.telemetry["t_us"])
    assert after.metadata == before.metadata and after.attachments == before.attachments
    with open(out, "rb") as f:
        reader = make_reader(f)
        assert sum(1 for _ in reader.iter_messages(topics=[TELEMETRY_TOPIC])) == len(before.telemetry["t_us"])
    out2, _ = repair(killed)  # a second repair never overwrites the first
    assert out2.name == "killed_repaired2.mcap"


def test_not_an_archive_is_a_clear_error(tmp_path: Path) -> None:
    p = tmp_path / "notes.mcap"
    p.write_text("hello")
    with pytest.raises(ArchiveError, match="not an MCAP archive"):
        read_archive(p)
    with pytest.raises(ArchiveError, match="cannot open"):
        read_archive(tmp_path / "missing.mcap")


def test_a_write_failure_keeps_what_was_flushed(tmp_path: Path) -> None:
    path = tmp_path / "full-disk.mcap"
    w = ArchiveWriter(path, opener=full_disk_opener(60_000))
    ids = w.add_standard_channels()
    written = 0
    with pytest.raises(ArchiveWriteError, match="No space left"):
        for b in range(100):
            r = _telemetry_rows(100, start=b * 100)
            w.add_fixed_messages(ids[TELEMETRY_TOPIC], T0_NS + r[:, 0].astype(np.int64) * 1000, TELEMETRY_FORMAT.encode(r))
            w.flush()
            written += 100
    w.close()  # only closes the file now
    arc = read_archive(path)
    assert not arc.complete
    assert len(arc.telemetry["t_us"]) == written > 0


@settings(max_examples=60, deadline=None)
@given(values=st.lists(st.floats(min_value=-9.9e4, max_value=9.9e4, allow_nan=False), min_size=1, max_size=30))
def test_fixed_json_is_valid_json_for_any_value_in_range(values: list[float]) -> None:
    fmt = FixedJsonFormat([("t_us", 0, 14), ("x_n", 4, 12)])
    rows = np.column_stack((np.arange(len(values)) * 5000.0, values))
    out = fmt.encode(rows)
    assert out is not None and out.shape == (len(values), fmt.length)
    for row, v in zip(out, values):
        d = json.loads(bytes(row))
        assert d["x_n"] == pytest.approx(round(v * 1e4) / 1e4, abs=1e-9)


def test_fixed_json_refuses_what_it_cannot_hold_and_the_general_path_writes_null() -> None:
    fmt = FixedJsonFormat([("t_us", 0, 14), ("x_n", 4, 8)])
    assert fmt.encode(np.array([[0.0, math.nan]])) is None
    assert fmt.encode(np.array([[0.0, 1e6]])) is None  # wider than its slot
    msgs = fmt.encode_json(np.array([[5000.0, math.nan], [10000.0, 1e6]]))
    assert [json.loads(m) for m in msgs] == [{"t_us": 5000, "x_n": None}, {"t_us": 10000, "x_n": 1e6}]
