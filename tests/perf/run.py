"""Runs every benchmark in this folder (`bench_*.py`) and prints its figures,
one `name: value` line each. Figures are reported, never asserted: timing does
not belong in pass/fail tests on a noisy machine.

    python tests/perf/run.py            # all benchmarks
    python tests/perf/run.py sim serial # only bench_sim*.py and bench_serial*.py
"""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent


def main(argv: list[str]) -> int:
    benches = sorted(HERE.glob("bench_*.py"))
    if argv:
        benches = [b for b in benches if any(b.stem.startswith(f"bench_{a}") for a in argv)]
    status = 0
    for bench in benches:
        t0 = time.perf_counter()
        try:
            r = subprocess.run([sys.executable, str(bench)], cwd=ROOT, capture_output=True, text=True, timeout=900)
        except subprocess.TimeoutExpired:
            print(f"# {bench.name}: timed out after 900 s", flush=True)
            status = 1
            continue
        sys.stdout.write(r.stdout)
        if r.returncode != 0:
            status = 1
            print(f"# {bench.name} failed (exit {r.returncode}): {r.stderr.strip()[-500:]}", flush=True)
        print(f"# {bench.name} took {time.perf_counter() - t0:.1f} s", flush=True)
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
