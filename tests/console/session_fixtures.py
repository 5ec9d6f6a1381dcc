"""What the console tests share: the CLI as a user runs it, shortened real protocols, archive checks."""
from __future__ import annotations

import dataclasses
import errno
import os
import subprocess
import sys
from pathlib import Path
from typing import IO, Any, Callable

from analysis.archive import Archive

ROOT = Path(__file__).resolve().parents[2]
EXOCONSOLE = [sys.executable, "-m", "console.cli"]

ARCHIVE_METADATA_KEYS = {
    "participant": {"id", "number", "sex", "age_years", "height_m", "body_mass_kg", "a_m", "b_m", "phi_deg"},
    "protocol": {"name", "kind", "end_effector", "seed", "condition_order", "source"},
    "session": {"session_id", "part", "resumed_from", "start_unix_ns", "t0_us", "rig", "assistance"},
    "software": {"exoconsole", "python", "numpy", "mcap"},
}


def cli(*args: str, timeout: float = 300, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Run `exoconsole ARGS` as a user would, in a fresh interpreter."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run([*EXOCONSOLE, *args], capture_output=True, text=True, timeout=timeout, cwd=cwd or ROOT, env=env)


def main(*args: str) -> subprocess.CompletedProcess:
    """Run the CLI in this process (cheaper than a fresh interpreter), capturing what it prints."""
    import contextlib
    import io

    from console.cli import main as cli_main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = cli_main(list(args))
        except SystemExit as e:  # argparse's own errors
            rc = int(e.code or 0)
    return subprocess.CompletedProcess(list(args), rc, out.getvalue(), err.getvalue())


def shortened(expanded: Any, max_s: float) -> Any:
    """The first trials of an expansion up to about max_s of protocol time, keeping at least
    one trial of every kind, so long protocols stay cheap to run in a test."""
    kept, seen, total = [], set(), 0.0
    for t in expanded.trials:
        key = (t.kind, t.controller)
        if total < max_s or key not in seen:
            kept.append(t)
            seen.add(key)
            total += t.duration_s if t.kind != "rest" else 0.0
    return dataclasses.replace(expanded, trials=tuple(kept), total_duration_s=sum(t.duration_s for t in kept))


def trial_statuses(arc: Archive) -> dict[int, str]:
    """Final status per trial index (the last trial_end of each)."""
    out: dict[int, str] = {}
    for ev in arc.events:
        if ev["type"] == "trial_end":
            out[ev["trial_index"]] = ev["detail"]["status"]
    return out




def full_disk_opener(budget_bytes: int) -> Callable[[Path], IO[bytes]]:
    """An archive opener whose disk fills up after `budget_bytes` (no small filesystem needed):
    the write that would pass the budget raises ENOSPC, as a full disk does."""
    left = {"bytes": budget_bytes}

    class FullDisk:
        def __init__(self, path: Path):
            self.f = open(path, "xb")

        def write(self, b: bytes) -> int:
            if len(b) > left["bytes"]:
                raise OSError(errno.ENOSPC, "No space left on device")
            left["bytes"] -= len(b)
            return self.f.write(b)

        def flush(self) -> None:
            self.f.flush()

        def close(self) -> None:
            self.f.close()

    return FullDisk  # type: ignore[return-value]
