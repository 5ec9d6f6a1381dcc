"""Headless suit-study end to end (SimRig, Session, archive): speed and archive size.

Prints
  run_realtime_factor: protocol time of the trials / wall time of Session.run() (target >= 150)
  run_cli_realtime_factor: the same through `exoconsole run` in a fresh process (start-up included)
  archive_mb_per_hour: archive size per hour of rig time at the default 200 Hz telemetry
  archive_read_s: read_archive() of that archive
"""
from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

from analysis.archive import read_archive
from console.session import ParticipantInfo, Session, SessionState
from protocols import load_protocol
from sim import SimRig

ROOT = Path(__file__).resolve().parents[2]
SIM_CHUNK_S = 1.0  # as `exoconsole run` uses unpaced


def main() -> int:
    expanded = load_protocol("suit-study").expand(participant_number=2, seed=2)
    trials_s = sum(t.duration_s for t in expanded.trials if t.kind != "rest")
    with tempfile.TemporaryDirectory() as d:
        # Warm the jitted kernels so compilation is not counted (the CLI figure below includes it if cold).
        warm = load_protocol("bench-ramp").expand(conditions=["DF"])
        Session(warm, SimRig(seed=0, chunk_s=SIM_CHUNK_S), ParticipantInfo("W01"), Path(d) / "warm",
                realtime=False, auto_accept_calibration=True).run()  # fmt: skip

        session = Session(expanded, SimRig(seed=2, chunk_s=SIM_CHUNK_S), ParticipantInfo("P02", number=2), Path(d),
                          realtime=False, auto_accept_calibration=True)  # fmt: skip
        t0 = time.perf_counter()
        state = session.run()
        wall = time.perf_counter() - t0
        done_s = trials_s if state is SessionState.finished else session.rig_time_s
        if state is not SessionState.finished:
            print(f"# suit-study ended {state.value} after {session.rig_time_s:.0f} s of rig time: {session.error}")
        print(f"run_realtime_factor: {done_s / wall:.0f}")
        print(f"run_wall_s: {wall:.2f}")
        assert session.archive_path is not None
        size_mb = session.archive_path.stat().st_size / 1e6
        print(f"archive_mb_per_hour: {size_mb / (session.rig_time_s / 3600):.1f}")
        t0 = time.perf_counter()
        read_archive(session.archive_path)
        print(f"archive_read_s: {time.perf_counter() - t0:.2f}")

        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "console.cli", "run", "--rig", "sim", "--protocol", "suit-study",
                            "--participant", "P02", "--participant-number", "2", "--seed", "2", "--out", str(Path(d) / "cli")],
                           cwd=ROOT, capture_output=True, text=True, timeout=1800)  # fmt: skip
        wall = time.perf_counter() - t0
        if r.returncode == 0:
            print(f"run_cli_realtime_factor: {trials_s / wall:.0f}")
        else:
            print(f"# exoconsole run exited {r.returncode}: {r.stderr.strip()[-300:]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
