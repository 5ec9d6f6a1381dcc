"""Participant view: sample-to-paint latency in a real browser, and the console's CPU.

Starts `exoconsole serve` on the simulated rig (200 Hz telemetry, paced to the
wall clock), starts the built-in `mjt` protocol from the operator dashboard and
keeps both pages open, as in a session. On the participant page a
MutationObserver notes each new frame's `data-sample-wall-ms` (the wall time
at which the newest sample it draws existed on the rig) and, in the next
animation frame (the one that paints it), the wall time; the difference is the
sample-to-paint latency. CPU is the console process's user+system time over the
same window, in % of one core.

Prints: view_latency_p50_ms, view_latency_p99_ms, view_updates_per_s, console_cpu_pct.
"""
from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "browser"))
from browser_pages import CHROMIUM, CHROMIUM_ARGS, Served, choose, fill, open_page, press, state_of  # noqa: E402

WARM_UP_S = 3.0
MEASURE_S = 15.0

OBSERVER = """() => {
  window.__lat = []; window.__send = []; window.__frames = 0;
  let last = null;
  const obs = new MutationObserver(() => {
    const el = document.getElementById('exo-participant');
    if (!el) return;
    const ms = parseFloat(el.dataset.sampleWallMs);
    if (!ms || ms === last) return;
    last = ms; window.__frames += 1;
    const sent = parseFloat(el.dataset.sentWallMs);
    requestAnimationFrame(() => {
      const now = performance.timeOrigin + performance.now();
      window.__lat.push(now - ms); window.__send.push(now - sent);
    });
  });
  obs.observe(document.body, {subtree: true, childList: true, attributes: true});
}"""


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main() -> int:
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        served = Served(Path(tmp) / "out", Path(tmp))
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
                octx, op = open_page(browser, served.urls["operator dashboard"])
                pctx, pv = open_page(browser, served.urls["participant view"], 1600, 900)
                op.get_by_role("tab", name="Participant").click()
                fill(op, "Pseudonymous ID", "BENCH01")
                op.get_by_role("tab", name="Protocol").click()
                choose(op, "Protocol", "mjt")
                press(op, "Start session", lambda: state_of(op) == "RUNNING", "a running session")
                op.get_by_role("tab", name="Live").click()
                pv.evaluate(OBSERVER)
                time.sleep(WARM_UP_S)
                pv.evaluate("() => { window.__lat = []; window.__send = []; window.__frames = 0; }")
                c0, t0 = cpu_seconds(served.proc.pid), time.monotonic()
                time.sleep(MEASURE_S)
                c1, t1 = cpu_seconds(served.proc.pid), time.monotonic()
                lat = np.asarray(pv.evaluate("() => window.__lat"), dtype=float)
                frames = int(pv.evaluate("() => window.__frames"))
                send = np.asarray(pv.evaluate("() => window.__send"), dtype=float)
                op.get_by_role("button", name="Abort").click()
                time.sleep(0.5)
                octx.close()
                pctx.close()
                browser.close()
        finally:
            served.stop()
    if lat.size == 0:
        print("# bench_view: no frames measured", file=sys.stderr)
        return 1
    print(f"view_latency_p50_ms: {np.percentile(lat, 50):.1f}")
    print(f"view_latency_p99_ms: {np.percentile(lat, 99):.1f}")
    print(f"view_send_to_paint_p50_ms: {np.percentile(send, 50):.1f}")
    print(f"view_send_to_paint_p99_ms: {np.percentile(send, 99):.1f}")
    print(f"view_updates_per_s: {frames / (t1 - t0):.1f}")
    print(f"console_cpu_pct: {100.0 * (c1 - c0) / (t1 - t0):.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
