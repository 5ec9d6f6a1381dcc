"""Every built-in protocol, headless on the simulated rig, checked through its archive."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from analysis.archive import read_archive
from console.session import ParticipantInfo, Session, SessionState
from protocols import list_protocols, load_protocol
from sim import SimRig

from session_fixtures import ARCHIVE_METADATA_KEYS, shortened, trial_statuses

RATE_HZ = 200
BUILTINS = sorted(e.name for e in list_protocols() if e.source in ("built-in", "builtin"))


def _run(name: str, out_dir: Path, max_s: float = 150.0) -> tuple[Session, object]:
    protocol = load_protocol(name)
    condition = [protocol.conditions[-1]] if protocol.conditions else None  # one condition keeps it short
    expanded = shortened(protocol.expand(participant_number=1, seed=7, conditions=condition), max_s)
    if name == "suit-study":
        expanded = protocol.expand(participant_number=1, seed=7, conditions=["DF"])  # the whole protocol, one condition
    session = Session(expanded, SimRig(seed=7, chunk_s=1.0), ParticipantInfo("P01", number=1), out_dir,
                      realtime=False, auto_accept_calibration=True)  # fmt: skip
    return session, expanded


def test_there_are_builtins() -> None:
    assert {"suit-study", "mjt", "bench-ramp", "ga-calibration"} <= set(BUILTINS)


@pytest.mark.parametrize("name", BUILTINS)
def test_builtin_protocol_runs_headless_and_archives_everything(name: str, out_dir: Path) -> None:
    session, expanded = _run(name, out_dir)
    state = session.run()
    assert state is SessionState.finished, session.error
    assert session.archive_path is not None and session.archive_path.parent == out_dir
    arc = read_archive(session.archive_path)
    assert arc.complete

    # Every trial present, with its final status; rests are skipped in a headless run.
    statuses = trial_statuses(arc)
    assert sorted(statuses) == [t.index for t in expanded.trials]
    for t in expanded.trials:
        assert statuses[t.index] == ("skipped" if t.kind == "rest" else "completed"), t

    # Sample counts: duration x rate, within one sample, per trial.
    counts = dict(zip(*np.unique(arc.telemetry["trial_index"], return_counts=True)))
    for t in expanded.trials:
        expected = 0 if t.kind == "rest" else t.duration_s * RATE_HZ
        assert abs(counts.get(t.index, 0) - expected) <= 1, (t.index, t.kind, counts.get(t.index, 0), expected)
    # Telemetry is continuous: no sample lost between or inside trials.
    assert np.all(np.diff(arc.telemetry["seq"]) == 1)
    assert np.all(np.diff(arc.telemetry["t_us"]) > 0)
    # The reference channel covers each trial that has one.
    ref_counts = dict(zip(*np.unique(arc.reference["trial_index"], return_counts=True)))
    for t in expanded.trials:
        if t.reference != "none":
            assert ref_counts.get(t.index, 0) == counts.get(t.index, 0)

    # Events in order: session start, each trial started then ended before the next, session end.
    types = [e["type"] for e in arc.events]
    assert types[0] == "session_start" and types[-1] == "session_end"
    assert arc.events[-1]["detail"]["status"] == "completed"
    starts = [e for e in arc.events if e["type"] == "trial_start"]
    assert [e["trial_index"] for e in starts] == [t.index for t in expanded.trials]
    open_trial = None
    for e in arc.events:
        if e["type"] == "trial_start":
            assert open_trial is None
            open_trial = e["trial_index"]
        elif e["type"] == "trial_end":
            assert e["trial_index"] == open_trial
            open_trial = None
    trial_times = [e["t_us"] for e in arc.events if e["type"] in ("trial_start", "trial_end")]
    assert trial_times == sorted(trial_times)
    assert json.loads(arc.attachments["expanded.json"])["trials"] == [t.to_json() for t in expanded.trials]

    # Metadata complete.
    for record, keys in ARCHIVE_METADATA_KEYS.items():
        assert keys <= set(arc.metadata[record]), (record, keys - set(arc.metadata[record]))
    assert arc.metadata["protocol"]["name"] == name and arc.metadata["protocol"]["source"] == "builtin"
    assert arc.attachments["protocol.toml"].decode() == load_protocol(name).source_text
    assert arc.configs and all("config" in c and c["reason"] for c in arc.configs)


def test_calibration_fit_is_archived_and_sent_to_the_rig(out_dir: Path) -> None:
    session, _ = _run("ga-calibration", out_dir)
    assert session.run() is SessionState.finished, session.error
    arc = read_archive(session.archive_path)
    fits = [e for e in arc.events if e["type"] == "calibration_fit"]
    assert len(fits) == 1
    fit = fits[0]["detail"]
    if fit["ok"]:
        assert fit["accepted"] is True
        attached = json.loads(arc.attachments["calibration-fit.json"])
        assert attached["ga_model"]["kind"] == "fitted"
        assert arc.configs[-1]["config"]["ga_model"]["kind"] == "fitted"
        assert arc.configs[-1]["reason"] == "calibration accepted"
    else:  # recorded, and the session carried on with the geometric model
        assert fit["accepted"] is False and fit["problems"]
        assert "calibration-fit.json" not in arc.attachments
