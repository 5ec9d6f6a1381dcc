"""Benchmark: analysing a simulated study (4 participants x 3 conditions of suit-study), as `exoconsole study` does.

Prints:
    study_analysis_s: N        `exoconsole study DIR --out REPORT` end to end (target < 10 s)
    numba_warm_up_s: N         loading the archive decoders (numba's cache), once per process
    read_archive_s: N          one session's `read_archive`, every column decoded
    analyse_session_s: N       one session's metrics after reading
    analyse_file_s: N          one session as a study worker does it (only the columns used decoded, then metrics)
    telemetry_messages: N      per session
"""
from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def main() -> int:
    with tempfile.TemporaryDirectory(prefix="bench-analysis-") as tmp:
        sessions = Path(tmp) / "sessions"
        for p in range(1, 5):
            r = subprocess.run([sys.executable, "-m", "console.cli", "run", "--rig", "sim", "--protocol", "suit-study",
                                "--participant", f"P{p:02d}", "--participant-number", str(p), "--seed", str(p),
                                "--out", str(sessions)], cwd=ROOT, capture_output=True, text=True, timeout=1800)  # fmt: skip
            if not list(sessions.glob(f"P{p:02d}_*.mcap")):
                print(f"# run of P{p:02d} wrote no archive: {r.stderr[-300:]}")
                return 1
        files = sorted(sessions.glob("*.mcap"))
        from analysis.archive import read_archive, warm_up
        from analysis.session_report import analyse_archive, analyse_file

        t0 = time.perf_counter()
        warm_up()
        t1 = time.perf_counter()
        arc = read_archive(files[0])
        t2 = time.perf_counter()
        analyse_archive(arc)
        t3 = time.perf_counter()
        analyse_file(files[0])
        t4 = time.perf_counter()
        print(f"numba_warm_up_s: {t1 - t0:.2f}")
        print(f"read_archive_s: {t2 - t1:.2f}")
        print(f"analyse_session_s: {t3 - t2:.2f}")
        print(f"analyse_file_s: {t4 - t3:.2f}")
        print(f"telemetry_messages: {arc.message_counts.get('/telemetry', 0)}")
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "console.cli", "study", str(sessions), "--out", str(Path(tmp) / "report")],
                           cwd=ROOT, capture_output=True, text=True, timeout=1800)  # fmt: skip
        el = time.perf_counter() - t0
        if r.returncode != 0:
            print(f"# study failed: {r.stderr[-300:]}")
            return 1
        print(f"study_analysis_s: {el:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
