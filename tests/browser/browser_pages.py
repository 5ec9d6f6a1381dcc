"""Driving `exoconsole serve` and its two pages from the browser tests.

The console runs as a real subprocess (`exoconsole serve` on free ports, URLs
read from what it prints); the pages are driven through Debian's Chromium by
Playwright. viser's inputs have labels whose `for` is not the input's id, so
`mark_input` tags the input next to a label before Playwright touches it.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]  # fmt: skip
URL_LINE = re.compile(r"^(participant view|operator dashboard):\s+(http://\S+)")
TOKEN_LINE = re.compile(r"^access token .*: (\S+)$")

SHORT_PROTOCOL = """
description = "Browser test: a short calibration sweep, then two minimum-jerk moves"
kind = "suit"
end_effector = "suit"
preview_s = 2.0

[conditions]
names = ["DF"]

[[blocks]]
name = "calibration"
trial = "calibration"
controller = "position"
skip_cycles = 1

[blocks.reference]
low_deg = 10
high_deg = 90
sweep_s = 5
cycles = 2

[[blocks]]
name = "mjt"
trial = "mjt"
repetitions = 2

[blocks.reference]
target_deg = [40]
start_deg = 0
peak_speed_deg_s = 84
hold_s = 1
"""


def exoconsole_command() -> list[str]:
    script = Path(sys.executable).with_name("exoconsole")
    return [str(script)] if script.exists() else [sys.executable, "-m", "console.cli"]


class Served:
    """A running `exoconsole serve` subprocess and what it printed."""

    def __init__(self, out_dir: Path, protocols_dir: Path, *extra: str) -> None:
        env = dict(os.environ, EXOCONSOLE_PROTOCOLS=str(protocols_dir), PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [*exoconsole_command(), "serve", "--participant-port", "0", "--operator-port", "0", "--out", str(out_dir), *extra],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, start_new_session=True,
        )  # fmt: skip
        self.lines: list[str] = []
        self.urls: dict[str, str] = {}
        self.token: str | None = None
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        deadline = time.monotonic() + 60
        while len(self.urls) < 2:
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError("exoconsole serve did not print both URLs:\n" + "".join(self.lines[-30:]))
            time.sleep(0.1)

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)
            m = URL_LINE.match(line.strip())
            if m:
                self.urls[m.group(1)] = m.group(2)
            t = TOKEN_LINE.match(line.strip())
            if t:
                self.token = t.group(1)

    def local_url(self, role: str) -> str:
        """The page's URL with the host replaced by the loopback address (for --host 0.0.0.0)."""
        port = self.urls[role].rstrip("/").rsplit(":", 1)[1]
        return f"http://127.0.0.1:{port}/"

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


def open_page(browser, url: str, width: int = 1600, height: int = 1000):
    ctx = browser.new_context(viewport={"width": width, "height": height})
    page = ctx.new_page()
    page.goto(url, timeout=30000)
    page.wait_for_function("window.__viserSceneTree !== undefined", timeout=30000)
    return ctx, page


_MARK = """(label) => {
  const l = [...document.querySelectorAll('label')].find(x => x.textContent.trim() === label);
  if (!l) return false;
  let e = l;
  while (e && !e.querySelector('input,textarea')) e = e.parentElement;
  if (!e) return false;
  e.querySelector('input,textarea').setAttribute('data-test', label);
  return true;
}"""


def mark_input(page, label: str) -> str:
    page.wait_for_function(_MARK, arg=label, timeout=15000)
    return f'[data-test="{label}"]'


def fill(page, label: str, value: str) -> None:
    sel = mark_input(page, label)
    page.fill(sel, value)
    page.keyboard.press("Tab")


def choose(page, label: str, option: str) -> None:
    page.click(mark_input(page, label))
    page.get_by_role("option", name=option, exact=True).click()


def body_text(page) -> str:
    return page.inner_text("body")


def state_of(page) -> str:
    m = re.search(r"State: ([A-Z ]+)", body_text(page))
    if m:
        return m.group(1).strip()
    return "NO SESSION" if "No session yet" in body_text(page) else "?"


def wait_for(page, predicate, timeout_s: float, what: str, poll_s: float = 0.2):
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        last = predicate()
        if last:
            return last
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}; page says:\n{body_text(page)[:1500]}")


def wait_state(page, states: tuple[str, ...], timeout_s: float) -> str:
    return wait_for(page, lambda: (s := state_of(page)) in states and s, timeout_s, f"state in {states}")


def press(page, button: str, done, what: str, tries: int = 3, wait_s: float = 5.0) -> None:
    """Click a button until `done()` holds. The browser sends GUI events through a
    50 ms throttle that keeps only the latest one, so a click right after another
    input's event can be dropped; the console's buttons are idempotent, so a
    second click is safe, and this is what an operator does too."""
    for _ in range(tries):
        target = page.get_by_role("button", name=button, exact=True).locator("visible=true").first
        try:
            target.click(timeout=wait_s * 1000)
        except Exception as e:  # disabled or absent: report what the page says
            raise AssertionError(f"cannot press {button!r} ({type(e).__name__}); page says:\n{body_text(page)[:1500]}") from e
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            if done():
                return
            time.sleep(0.1)
    raise AssertionError(f"{button!r} did not lead to {what}; page says:\n{body_text(page)[:1500]}")
