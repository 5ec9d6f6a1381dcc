"""`exoconsole analyze` and `exoconsole study` from outside: exit codes, the JSON contract, the report files."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from synthetic_sessions import suit_session, write_session

from console.cli import main

CONTRACT_METRICS = {"rise_time_s", "settling_time_s", "overshoot_pct"}


def run_cli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_analyze_json_bench_step(bench_step_archive: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_cli(capsys, "analyze", str(bench_step_archive), "--json")
    assert code == 0
    d = json.loads(out)
    assert set(d) == {"sessions", "trials", "summary"}
    assert d["sessions"][0]["protocol"] == "bench-step" and d["sessions"][0]["complete"] is True
    for t in d["trials"]:
        assert {"session", "index", "protocol", "condition", "kind", "metrics"} <= set(t)
    rise = [t["metrics"]["rise_time_s"] for t in d["trials"]]
    assert sum(r is not None for r in rise) == 6 and rise[-1] is None
    assert d["trials"][-1]["metrics"]["rise_status"] == "did not reach 90 %"
    assert set(d["summary"]) == {"DF", "IF"}
    df = d["summary"]["DF"]["rise_time_s"]
    assert CONTRACT_METRICS <= set(d["summary"]["DF"])
    # the missing rise time is counted, not averaged in
    assert df["n"] == 3 and df["n_missing"] == 1
    assert df["mean"] == pytest.approx(np.mean([r for t, r in zip(d["trials"], rise) if t["condition"] == "DF" and r]))
    assert {"mean", "sd", "n"} <= set(df)


def test_analyze_text_output_names_each_trial(bench_step_archive: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_cli(capsys, "analyze", str(bench_step_archive))
    assert code == 0
    assert "did not reach 90 %" in out and "amplitude_n=150" in out and "summary" in out


def test_analyze_bad_input_exits_2_with_a_message(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run_cli(capsys, "analyze", str(tmp_path / "nope.mcap"))
    assert code == 2 and "no such file" in err
    junk = tmp_path / "junk.mcap"
    junk.write_text("not an archive")
    code, _, err = run_cli(capsys, "analyze", str(junk))
    assert code == 2 and "not an MCAP archive" in err and "Traceback" not in err


def test_analyze_truncated_says_so(suit_archive: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(suit_archive.read_bytes()[:200_000])
    code, out, err = run_cli(capsys, "analyze", str(cut), "--json")
    assert code == 0
    assert "salvaged" in err and "analysed up to where it ends" in err
    d = json.loads(out)
    assert d["sessions"][0]["complete"] is False and d["trials"]


def test_study_report_across_participants(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sessions = tmp_path / "sessions"
    sessions.mkdir()
    for p in ("P01", "P02"):
        write_session(sessions / f"{p}_suit-study.mcap", suit_session(p, freqs=(0.1, 0.3, 0.6)))
    out_dir = tmp_path / "report"
    code, out, err = run_cli(capsys, "study", str(sessions), "--out", str(out_dir), "--workers", "1")
    assert code == 0, err
    html = (out_dir / "report.html").read_text()
    assert html.count("<svg") >= 4
    assert 'src="http' not in html and 'href="http' not in html  # self-contained: nothing fetched
    with open(out_dir / "suit_tracking.csv") as f:
        rows = {r["condition"]: r for r in csv.DictReader(f)}
    assert set(rows) == {"DF", "IF"}
    assert rows["DF"]["angle_rmse_deg_n"] == "2"  # two participants
    # traceable: the table's mean is the mean over participants of each one's trial mean
    with open(out_dir / "trials.csv") as f:
        trials = [r for r in csv.DictReader(f) if r["condition"] == "DF" and r["kind"] in ("mjt", "sine")]
    per_p = [np.mean([float(r["angle_rmse_deg"]) for r in trials if r["participant"] == p]) for p in ("P01", "P02")]
    assert float(rows["DF"]["angle_rmse_deg_mean"]) == pytest.approx(np.mean(per_p), rel=1e-4)
    assert (out_dir / "suit_frequency.csv").is_file() and (out_dir / "bandwidth.csv").is_file()


def test_study_of_an_empty_folder_is_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run_cli(capsys, "study", str(tmp_path))
    assert code == 2 and "no session archives" in err


def test_faulted_trials_are_listed_but_not_summarised(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from synthetic_sessions import SyntheticSession, step_trial

    faulted = step_trial("DF", 90.0, 0.08, reach=0.5)
    faulted.status = "faulted"
    p = write_session(tmp_path / "s.mcap", SyntheticSession("bench-step", "bench", "B", [step_trial("DF", 90.0, 0.08), faulted]))
    code, out, _ = run_cli(capsys, "analyze", str(p), "--json")
    d = json.loads(out)
    assert [t["status"] for t in d["trials"]] == ["completed", "faulted"]
    assert d["trials"][1]["metrics"]["rise_status"] == "did not reach 90 %"
    assert d["summary"]["DF"]["rise_time_s"]["n"] == 1 and d["summary"]["DF"]["rise_time_s"]["n_missing"] == 0
