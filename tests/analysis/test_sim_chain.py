"""The whole chain on headless simulated sessions: `exoconsole run --rig sim` then `exoconsole analyze`."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

EXOCONSOLE = [sys.executable, "-m", "console.cli"]


def _run(out: Path, protocol: str, *extra: str) -> Path:
    r = subprocess.run([*EXOCONSOLE, "run", "--rig", "sim", "--protocol", protocol, "--participant", "T01",
                        "--participant-number", "1", "--seed", "3", "--out", str(out), *extra],
                       capture_output=True, text=True, timeout=600)  # fmt: skip
    files = sorted(out.rglob("*.mcap"))
    assert files, f"run wrote no archive: {r.stderr[-400:]}"
    return files[0]


def _analyze(path: Path) -> dict:
    r = subprocess.run([*EXOCONSOLE, "analyze", str(path), "--json"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.mark.timeout(900)
def test_bench_step_gives_a_rise_time_per_amplitude_and_controller(tmp_path: Path) -> None:
    d = _analyze(_run(tmp_path, "bench-step", "--condition", "IF"))
    steps = [t for t in d["trials"] if t["kind"] == "step"]
    assert steps and all(t["condition"] == "IF" for t in steps)
    for t in steps:
        mt = t["metrics"]
        # a value or the reason there is none, never silently absent
        assert (mt["rise_time_s"] is None) == (mt["rise_status"] != "ok")
        assert (mt["settling_time_s"] is None) == (mt["settling_status"] != "ok")
    amplitudes = {t["metrics"]["amplitude_n"] for t in steps}
    assert len(amplitudes) >= min(5, len(steps))
    assert "rise_time_s" in d["summary"]["IF"]


@pytest.mark.timeout(900)
def test_mjt_session_gives_rmse_and_sparc_per_target(tmp_path: Path) -> None:
    d = _analyze(_run(tmp_path, "mjt"))
    mjt = [t for t in d["trials"] if t["kind"] == "mjt"]
    assert len(mjt) >= 6
    for t in mjt:
        for k in ("angle_rmse_deg", "sparc_angle"):
            assert isinstance(t["metrics"][k], float)
        assert t["metrics"]["sparc_angle"] < 0
    by_target = d["sessions"][0]["angle_rmse_deg_by_target"]
    assert set(next(iter(by_target.values()))) == {"30", "60", "90"}
