"""read_archive(columns=...): the columns asked for are decoded while reading, every other on first use,
and all equal what a full read gives, for the console's fixed-layout JSON and for general JSON."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from synthetic_sessions import SyntheticSession, mjt_trial, write_session

from analysis.archive import REFERENCE_COLUMNS, TELEMETRY_COLUMNS, read_archive
from console.archive import REFERENCE_FORMATS, REFERENCE_TOPIC, TELEMETRY_FORMAT, TELEMETRY_TOPIC, ArchiveWriter

T0_NS = 1_700_000_000 * 10**9


def _fixed_layout_session(path: Path, n: int = 3000) -> Path:
    rng = np.random.default_rng(7)
    names = TELEMETRY_FORMAT.names
    rows = np.column_stack([np.arange(n) * 5000.0 if k == "t_us" else np.arange(n) % 3 if k == "trial_index"
                            else np.full(n, 19.0) if k == "status" else rng.uniform(-200, 200, n) for k in names])  # fmt: skip
    w = ArchiveWriter(path)
    ids = w.add_standard_channels()
    log_ns = T0_NS + rows[:, 0].astype(np.int64) * 1000
    w.add_fixed_messages(ids[TELEMETRY_TOPIC], log_ns, TELEMETRY_FORMAT.encode(rows))
    ref = np.column_stack((rows[:, 0], rows[:, names.index("trial_index")], rows[:, names.index("angle_deg")]))
    w.add_fixed_messages(ids[REFERENCE_TOPIC], log_ns, REFERENCE_FORMATS["angle_deg"].encode(ref))
    w.close()
    return path


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True)


def _check(path: Path) -> None:
    full = read_archive(path)
    some = read_archive(path, columns=("t_us", "angle_deg"))
    for name in ("t_us", "angle_deg"):
        assert _same(some.telemetry[name], full.telemetry[name]), name
        assert _same(some.reference[name], full.reference[name]), name
    # the others are decoded when first used, to the same values
    assert list(some.telemetry) == list(TELEMETRY_COLUMNS) and list(some.reference) == list(REFERENCE_COLUMNS)
    for name in TELEMETRY_COLUMNS:
        assert _same(some.telemetry[name], full.telemetry[name]), name
    for name in REFERENCE_COLUMNS:
        assert _same(some.reference[name], full.reference[name]), name
    assert some.events == full.events and some.message_counts == full.message_counts


def test_columns_of_the_consoles_fixed_layout(tmp_path: Path) -> None:
    _check(_fixed_layout_session(tmp_path / "fixed.mcap"))


def test_columns_of_general_json(tmp_path: Path) -> None:
    session = SyntheticSession("mjt", "suit", "P", [mjt_trial("DF", 60.0, 1.0), mjt_trial("IF", 40.0, 2.0)])
    _check(write_session(tmp_path / "general.mcap", session))
