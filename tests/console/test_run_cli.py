"""`exoconsole run`, `archive` and `export` as a user runs them: exit codes, messages, files."""
from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from analysis.archive import read_archive
from console.session import ParticipantInfo, Session, SessionState
from protocols import load_protocol
from sim import SimRig

from session_fixtures import EXOCONSOLE, ROOT, cli, full_disk_opener, main, trial_statuses


def _only_archive(out: Path) -> Path:
    files = sorted(out.glob("*.mcap"))
    assert len(files) == 1, files
    return files[0]


def test_headless_run_prints_the_archive_and_a_summary(out_dir: Path) -> None:
    r = cli("run", "--rig", "sim", "--protocol", "mjt", "--condition", "DF", "--participant", "P07",
            "--participant-number", "7", "--seed", "3", "--out", str(out_dir))  # fmt: skip
    assert r.returncode == 0, r.stderr
    path = _only_archive(out_dir)
    lines = r.stdout.strip().splitlines()
    assert lines[0] == str(path)
    assert "P07 mjt" in lines[1] and "finished" in lines[1] and "12 completed" in lines[1]
    assert path.name.startswith("P07_mjt_") and path.suffix == ".mcap"
    assert "\r[" not in r.stderr  # no progress bar when stderr is not a terminal
    arc = read_archive(path)
    assert arc.metadata["participant"]["number"] == "7"
    assert arc.metadata["protocol"]["seed"] == "3"
    assert json.loads(arc.metadata["protocol"]["condition_order"]) == ["DF"]


@pytest.mark.parametrize(
    "args, message",
    [
        (["--protocol", "no-such-protocol"], "no-such-protocol"),
        (["--protocol", "mjt", "--condition", "XYZ"], "XYZ"),
        (["--protocol", "mjt", "--assistance", "1.5"], "--assistance 1.5"),
        (["--protocol", "mjt", "--height-m", "3.1"], "height_m"),
        (["--protocol", "mjt", "--participant", "Jane Doe"], "pseudonymous"),
        (["--protocol", "mjt", "--rig", "serial"], "--port"),
        (["--protocol", "mjt", "--resume", "/nonexistent/x.mcap"], "no such archive"),
    ],
)
def test_bad_input_exits_2_with_a_message_before_anything_runs(tmp_path: Path, args: list[str], message: str) -> None:
    out = tmp_path / "out"
    base = {"--participant": "P01", "--out": str(out)}
    for i in range(0, len(args), 2):
        base[args[i]] = args[i + 1]
    flat = [x for kv in base.items() for x in kv]
    r = main("run", *flat)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert message in r.stderr
    assert "Traceback" not in r.stderr
    assert not list(tmp_path.rglob("*.mcap"))


def test_an_unwritable_output_folder_is_bad_input(tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    r = main("run", "--protocol", "mjt", "--participant", "P01", "--out", str(blocker / "sessions"))
    assert r.returncode == 2 and "--out" in r.stderr and "Traceback" not in r.stderr


def test_a_full_disk_ends_the_session_safely_with_a_readable_archive(out_dir: Path) -> None:
    rig = SimRig(seed=1, chunk_s=0.25)
    expanded = load_protocol("mjt").expand(participant_number=1, seed=1, conditions=["DF"])
    session = Session(expanded, rig, ParticipantInfo("P01"), out_dir, realtime=False,
                      auto_accept_calibration=True, archive_opener=full_disk_opener(400_000))  # fmt: skip
    assert session.run() is SessionState.faulted
    assert "No space left" in (session.error or "")
    arc = read_archive(session.archive_path)
    assert not arc.complete  # no room for the summary: salvaged, readable up to the last chunk
    assert len(arc.telemetry["t_us"]) > 0
    assert np.all(np.diff(arc.telemetry["seq"]) == 1)
    assert arc.events[0]["type"] == "session_start"


def test_archive_info_describes_a_file(out_dir: Path) -> None:
    r = main("run", "--protocol", "bench-ramp", "--condition", "DF", "--participant", "B01", "--seed", "3", "--out", str(out_dir))
    assert r.returncode == 0, r.stderr
    path = _only_archive(out_dir)
    r = main("archive", "info", str(path))
    assert r.returncode == 0, r.stderr
    for text in ("complete", "/telemetry", "/reference", "/events", "/config", "participant", "protocol.toml", "bench-ramp"):
        assert text in r.stdout
    d = json.loads(main("archive", "info", str(path), "--json").stdout)
    arc = read_archive(path)
    counts = {c["topic"]: c["messages"] for c in d["channels"]}
    assert counts == arc.message_counts
    assert d["complete"] and d["trials"] == {"completed": 4}
    assert abs(d["duration_s"] - arc.duration_s) < 1e-6
    r = main("archive", "info", str(out_dir / "missing.mcap"))
    assert r.returncode == 2 and "cannot open" in r.stderr and "Traceback" not in r.stderr


def test_export_csv_and_mat_load_back(out_dir: Path, tmp_path: Path) -> None:
    r = main("run", "--protocol", "bench-ramp", "--condition", "DF", "--participant", "B01", "--seed", "3", "--out", str(out_dir))
    assert r.returncode == 0, r.stderr
    path = _only_archive(out_dir)
    arc = read_archive(path)

    csv_dir = tmp_path / "csv"
    r = main("export", str(path), "--format", "csv", "--out", str(csv_dir))
    assert r.returncode == 0, r.stderr
    assert {p.name for p in csv_dir.iterdir()} == {"telemetry.csv", "reference.csv", "events.csv", "config.csv", "metadata.json"}
    with open(csv_dir / "telemetry.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["t_s", *arc.telemetry]
    assert len(rows) == len(arc.telemetry["t_us"])
    assert np.allclose([float(r["force_n"]) for r in rows], arc.telemetry["force_n"], atol=1e-9)
    assert [int(r["t_us"]) for r in rows] == arc.telemetry["t_us"].tolist()
    with open(csv_dir / "events.csv", newline="") as f:
        events = list(csv.DictReader(f))
    assert [e["type"] for e in events] == [e["type"] for e in arc.events]
    assert json.loads(events[-1]["detail_json"]) == arc.events[-1]["detail"]
    r = main("export", str(path), "--format", "csv", "--out", str(csv_dir))
    assert r.returncode == 2 and "--force" in r.stderr  # an earlier export is not overwritten silently

    mat_dir = tmp_path / "mat"
    r = main("export", str(path), "--format", "mat", "--out", str(mat_dir))
    assert r.returncode == 0, r.stderr
    mat = scipy.io.loadmat(mat_dir / f"{path.stem}.mat", squeeze_me=True, struct_as_record=False)
    assert np.allclose(mat["telemetry"].force_n, arc.telemetry["force_n"])
    assert np.array_equal(mat["telemetry"].trial_index, arc.telemetry["trial_index"])
    assert list(mat["events"].type) == [e["type"] for e in arc.events]
    assert mat["metadata"].participant.id == "B01"


def test_sigkill_loses_under_a_second_then_repair_and_resume_complete_the_session(out_dir: Path) -> None:
    proc = subprocess.Popen([*EXOCONSOLE, "run", "--rig", "sim", "--protocol", "mjt", "--condition", "DF",
                             "--participant", "P09", "--participant-number", "1", "--seed", "1", "--realtime",
                             "--out", str(out_dir)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip
    try:
        # Wait until telemetry reaches the file (start-up and compilation are not what is tested).
        deadline = time.monotonic() + 120
        warm_rig_s = None
        while warm_rig_s is None and time.monotonic() < deadline:
            time.sleep(0.1)
            files = list(out_dir.glob("*.mcap"))
            if files and files[0].stat().st_size > 8:
                t = read_archive(files[0]).telemetry["t_us"]
                if len(t) > 0:
                    warm_rig_s, warm_at = t[-1] / 1e6, time.monotonic()
        assert warm_rig_s is not None, "no telemetry reached the archive"
        time.sleep(4.0)
        proc.send_signal(signal.SIGKILL)
        killed_at = time.monotonic()
    finally:
        proc.kill()
        proc.wait()
    path = _only_archive(out_dir)
    arc = read_archive(path)
    assert not arc.complete and "salvaged" in arc.note
    # The paced rig makes telemetry at the wall clock's pace: at the kill it had reached about
    # warm_rig_s + (killed_at - warm_at); everything older than 1 s must be in the file.
    last_rig_s = arc.telemetry["t_us"][-1] / 1e6
    assert last_rig_s >= warm_rig_s + (killed_at - warm_at) - 1.0, (last_rig_s, warm_rig_s, killed_at - warm_at)
    assert np.all(np.diff(arc.telemetry["seq"]) == 1)
    done_before = {i for i, s in trial_statuses(arc).items() if s == "completed"}

    r = main("archive", "repair", str(path))
    assert r.returncode == 0, r.stderr
    repaired = Path(r.stdout.splitlines()[0])
    assert repaired.exists() and read_archive(repaired).complete
    assert np.array_equal(read_archive(repaired).telemetry["t_us"], arc.telemetry["t_us"])

    r = main("run", "--rig", "sim", "--protocol", "mjt", "--condition", "DF", "--participant", "P09",
            "--participant-number", "1", "--seed", "1", "--resume", str(path), "--out", str(out_dir))  # fmt: skip
    assert r.returncode == 0, r.stderr
    part2 = Path(r.stdout.splitlines()[0])
    assert part2.name.endswith("_part2.mcap")
    arc2 = read_archive(part2)
    assert arc2.complete
    s1, s2 = arc.metadata["session"], arc2.metadata["session"]
    assert s2["session_id"] == s1["session_id"] and s2["part"] == "2" and s2["resumed_from"] == path.name
    done_after = {i for i, s in trial_statuses(arc2).items() if s == "completed"}
    n_trials = len(json.loads(arc.attachments["expanded.json"])["trials"])
    assert done_before | done_after == set(range(n_trials))  # nothing lost
    assert not done_before & done_after  # nothing run twice
    assert min(done_after) == int(s2["start_trial_index"]) == (max(done_before) + 1 if done_before else 0)

    r = main("run", "--rig", "sim", "--protocol", "mjt", "--participant", "P09", "--resume", str(part2), "--out", str(out_dir))
    assert r.returncode == 2 and "nothing to resume" in r.stderr


def test_resume_refuses_another_protocol_or_participant(out_dir: Path) -> None:
    r = main("run", "--protocol", "bench-ramp", "--condition", "DF", "--participant", "B01", "--out", str(out_dir))
    assert r.returncode == 0, r.stderr
    path = _only_archive(out_dir)
    r = main("run", "--protocol", "mjt", "--participant", "B01", "--resume", str(path), "--out", str(out_dir))
    assert r.returncode == 2 and "bench-ramp" in r.stderr
    r = main("run", "--protocol", "bench-ramp", "--participant", "B02", "--resume", str(path), "--out", str(out_dir))
    assert r.returncode == 2 and "B01" in r.stderr


@pytest.mark.skipif(sys.platform != "linux", reason="pty")
def test_progress_bar_on_a_terminal(out_dir: Path) -> None:
    import pty

    leader, follower = pty.openpty()
    proc = subprocess.Popen([*EXOCONSOLE, "run", "--protocol", "bench-ramp", "--condition", "DF", "--participant", "B01",
                             "--out", str(out_dir)], cwd=ROOT, stdout=subprocess.PIPE, stderr=follower)  # fmt: skip
    os.close(follower)
    seen = b""
    while True:
        try:
            chunk = os.read(leader, 4096)
        except OSError:
            break
        if not chunk:
            break
        seen += chunk
    proc.wait(timeout=120)
    os.close(leader)
    assert proc.returncode == 0
    assert b"\r[" in seen and b"trial" in seen and b"left" in seen
