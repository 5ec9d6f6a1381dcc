"""The browser console in a real Chromium: `exoconsole serve` on the simulated rig,
driven from the operator dashboard, watched on the participant view.

One console serves the whole module (tests run in file order and each starts
from "no session running"); the token test starts its own on a non-loopback bind.
"""
from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from analysis.archive import read_archive
from browser_pages import (
    CHROMIUM, CHROMIUM_ARGS, SHORT_PROTOCOL, Served, body_text, choose, exoconsole_command, fill, mark_input, open_page, press, state_of,
    wait_for, wait_state,
)  # fmt: skip
from rig.interface import Status

# A developer without Chromium may skip these; CI (CI=true) never does: there a missing browser fails.
pytestmark = pytest.mark.skipif(not Path(CHROMIUM).exists() and not os.environ.get("CI"),
                                reason="needs Debian's chromium (scripts/test.sh installs it)")
sync_api = pytest.importorskip("playwright.sync_api")

REFERENCE_RGB = (0x38, 0xD9, 0xF5)
MEASURED_RGB = (0xFF, 0xB0, 0x20)


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def protocols_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("protocols")
    (d / "browser-short.toml").write_text(SHORT_PROTOCOL)
    return d


@pytest.fixture(scope="module")
def console(tmp_path_factory, protocols_dir):
    out = tmp_path_factory.mktemp("sessions")
    served = Served(out, protocols_dir)
    served.out_dir = out
    yield served
    assert served.stop() == 0, "".join(served.lines[-20:])


@pytest.fixture()
def shots(tmp_path) -> Path:
    return tmp_path


def colour_pixels(png: Path, rgb: tuple[int, int, int], tol: int = 40) -> int:
    img = (imread(png)[..., :3] * 255).astype(int)
    return int(np.sum(np.all(np.abs(img - np.array(rgb)) <= tol, axis=-1)))


def dark_fraction(png: Path) -> float:
    img = imread(png)[..., :3]
    return float(np.mean(img.mean(axis=-1) < 0.12))


def fill_participant(page, participant_id: str = "P01") -> None:
    page.get_by_role("tab", name="Participant").click()
    fill(page, "Pseudonymous ID", participant_id)


def start_short_protocol(page) -> None:
    page.get_by_role("tab", name="Protocol").click()
    choose(page, "Protocol", "browser-short")
    wait_for(page, lambda: "3 trials" in body_text(page), 10, "the expanded protocol")
    press(page, "Start session", lambda: state_of(page) == "RUNNING", "a running session")


def archive_of(page) -> Path:
    m = re.search(r"Archive: (\S+\.mcap)", body_text(page))
    assert m, body_text(page)[:800]
    return Path(m.group(1))


def test_participant_page_shows_no_controls_and_no_chrome(browser, console, shots):
    ctx, page = open_page(browser, console.urls["participant view"], 1600, 900)
    try:
        time.sleep(1.0)
        assert page.locator("button:visible").count() == 0
        assert page.locator("input:visible, select:visible, textarea:visible, [role=slider]:visible").count() == 0
        box = page.locator("#exo-participant").bounding_box()
        assert box is not None and box["width"] >= 1599 and box["height"] >= 899, box
        assert "Please wait" in body_text(page)
        # Clicks and keys on the participant page must change nothing.
        for x, y in ((20, 20), (800, 450), (1580, 880), (1580, 20)):
            page.mouse.click(x, y)
        page.keyboard.press("Enter")
        page.keyboard.press("Space")
        png = shots / "participant-idle.png"
        page.screenshot(path=str(png))
        assert dark_fraction(png) > 0.9, "the participant screen is not a dark full-window view"
    finally:
        ctx.close()
    octx, op = open_page(browser, console.urls["operator dashboard"])
    try:
        wait_for(op, lambda: "No session yet" in body_text(op), 10, "the idle dashboard")
    finally:
        octx.close()


def test_form_validation_messages_sit_next_to_the_field(browser, console):
    ctx, page = open_page(browser, console.urls["operator dashboard"])
    try:
        page.get_by_role("tab", name="Participant").click()
        fill(page, "Height (m)", "7")
        wait_for(page, lambda: "height_m" in body_text(page), 10, "a message about the height")
        # the message is rendered directly under the height field, above the next one
        text = body_text(page)
        assert text.index("Height (m)") < text.index("height_m") < text.index("Body mass (kg)")
        # a second tab shows the same form, message included
        ctx2, page2 = open_page(browser, console.urls["operator dashboard"])
        page2.get_by_role("tab", name="Participant").click()
        wait_for(page2, lambda: page2.input_value(mark_input(page2, "Height (m)")) == "7", 10, "the same height")
        assert "height_m" in body_text(page2)
        ctx2.close()
        press(page, "Start session", lambda: "fix the participant form" in body_text(page), "a refusal to start")
        assert state_of(page) == "NO SESSION"
        fill(page, "Height (m)", "1.7")
        wait_for(page, lambda: "height_m" not in body_text(page), 10, "the message to go")
    finally:
        ctx.close()


def test_whole_short_protocol_from_the_dashboard(browser, console, shots):
    octx, op = open_page(browser, console.urls["operator dashboard"])
    pctx, pv = open_page(browser, console.urls["participant view"], 1600, 900)
    try:
        fill_participant(op, "P01")
        op.get_by_role("tab", name="Assistance").click()
        choose(op, "Shows", "avatar")
        wait_for(pv, lambda: pv.locator("#exo-participant[data-mode=avatar]").count() == 1, 10, "the avatar mode")
        start_short_protocol(op)
        assert op.get_by_role("button", name="Start session").is_disabled()
        # A second operator tab sees the same run, and a reload does not disturb it.
        ctx2, op2 = open_page(browser, console.urls["operator dashboard"])
        wait_state(op2, ("RUNNING",), 10)
        assert op2.get_by_role("button", name="Start session").is_disabled()
        ctx2.close()
        op.reload()
        op.wait_for_function("window.__viserSceneTree !== undefined", timeout=30000)
        wait_state(op, ("RUNNING",), 10)
        png = shots / "participant-avatar.png"
        # the first session of a process compiles the simulator first: wait for telemetry to draw
        wait_for(pv, lambda: pv.screenshot(path=str(png)) and colour_pixels(png, MEASURED_RGB) > 5000, 30,
                 "a solid measured arm", poll_s=0.5)
        assert colour_pixels(png, REFERENCE_RGB, tol=60) + colour_pixels(png, (0x16, 0x4A, 0x58), tol=30) > 3000, "no reference arm"
        assert pv.locator("button:visible").count() == 0

        wait_state(op, ("REVIEWING CALIBRATION",), 40)
        # An assistance change during the run asks first, then is logged.
        op.get_by_role("tab", name="Assistance").click()
        choose(op, "Shows", "trace")
        slider = op.locator("[role=slider]:visible").first
        slider.focus()
        for _ in range(5):
            slider.press("ArrowLeft")
        wait_for(op, lambda: slider.get_attribute("aria-valuenow") == "70", 5, "the slider at 70 %")
        time.sleep(0.3)
        press(op, "Apply assistance to the running session", lambda: "Change assistance" in body_text(op), "a confirmation")
        assert "70 %" in body_text(op)
        press(op, "Confirm", lambda: "Change assistance" not in body_text(op), "the confirmation to close")
        op.get_by_role("tab", name="Calibration").click()
        wait_for(op, lambda: "Calibration fit" in body_text(op), 10, "the calibration review")
        fit_ok = "Calibration fit: OK" in body_text(op)
        if fit_ok:
            press(op, "Accept calibration", lambda: state_of(op) == "RUNNING", "the run going on")
        else:  # a fit that fails its checks cannot be accepted: the button is not offered
            assert op.get_by_role("button", name="Accept calibration", exact=True).locator("visible=true").count() == 0 or \
                op.get_by_role("button", name="Accept calibration", exact=True).locator("visible=true").first.is_disabled()
            press(op, "Skip trial", lambda: state_of(op) == "RUNNING", "the run going on with the geometric model")

        wait_for(op, lambda: "Trial 2 / 3" in body_text(op) or "Trial 3 / 3" in body_text(op), 15, "an mjt trial")
        time.sleep(1.0)
        png = shots / "participant-trace.png"
        pv.screenshot(path=str(png))
        assert pv.locator("button:visible").count() == 0
        assert dark_fraction(png) > 0.7
        assert colour_pixels(png, REFERENCE_RGB) > 3000, "no reference trace on the participant screen"
        assert colour_pixels(png, MEASURED_RGB) > 1000, "no measured trace on the participant screen"
        op.get_by_role("tab", name="Live").click()
        png = shots / "operator-live.png"
        op.screenshot(path=str(png))
        assert colour_pixels(png, (0xFA, 0x52, 0x52), tol=30) > 500, "the e-stop button is not on screen"

        wait_state(op, ("FINISHED",), 40)
        wait_for(pv, lambda: "Session finished" in body_text(pv), 5, "the finished cue")
        op.get_by_role("tab", name="Trials").click()
        wait_for(op, lambda: "angle_rmse_deg" in body_text(op), 5, "the quick-metrics table")
        path = archive_of(op)
    finally:
        octx.close()
        pctx.close()
    arch = read_archive(path)
    assert arch.complete
    types = [e["type"] for e in arch.events]
    ends = [e for e in arch.events if e["type"] == "session_end"]
    assert ends and ends[-1]["detail"]["status"] == "completed", ends
    finals = {e["trial_index"]: e["detail"]["status"] for e in arch.events if e["type"] == "trial_end"}
    assert finals[1] == finals[2] == "completed" and set(finals) == {0, 1, 2}, finals
    accepted = [e for e in arch.events if e["type"] == "calibration_fit" and e["detail"].get("accepted") is True]
    if fit_ok:
        assert accepted, types
        assert any(e["type"] == "operator_action" and e["detail"]["action"] == "accept_calibration" for e in arch.events)
    else:
        assert not accepted and any(e["type"] == "skip" and e["source"] == "operator" for e in arch.events), types
    assert arch.telemetry["t_us"].size > 200 * 20  # ~30 s at 200 Hz, gaps allowed
    changes = [e for e in arch.events if e["type"] == "operator_action" and e["detail"]["action"] == "set_assistance"]
    assert [c["detail"]["value"] for c in changes] == [pytest.approx(0.70)], changes
    assert changes[0]["source"] == "operator" and changes[0]["t_us"] > 0


def test_estop_mid_trial_reaches_the_safe_state(browser, console):
    octx, op = open_page(browser, console.urls["operator dashboard"])
    try:
        fill_participant(op, "P02")
        start_short_protocol(op)
        # A gains change during the run asks first, then is logged.
        op.get_by_role("tab", name="Assistance").click()
        choose(op, "Condition", "DF")
        fill(op, "P", "2.5")
        time.sleep(0.3)
        press(op, "Apply gains", lambda: "Change DF gains" in body_text(op), "a confirmation")
        press(op, "Confirm", lambda: "Change DF gains" not in body_text(op), "the confirmation to close")
        time.sleep(2.0)  # inside the calibration sweep, motor armed
        op.get_by_role("button", name="EMERGENCY STOP").click()  # one click, no retry: it must act on it
        wait_state(op, ("PAUSED", "ABORTED", "FAULTED"), 10)
        time.sleep(0.5)
        if state_of(op) == "PAUSED":
            press(op, "Abort", lambda: state_of(op) in ("ABORTED", "FAULTED"), "an aborted session")
        path = archive_of(op)
    finally:
        octx.close()
    arch = read_archive(path)
    gains = [e for e in arch.events if e["type"] == "operator_action" and e["detail"]["action"] == "set_gains"]
    assert len(gains) == 1 and gains[0]["detail"]["value"]["condition"] == "DF", gains
    assert gains[0]["detail"]["value"]["p"] == pytest.approx(2.5)
    stops = [e for e in arch.events if e["type"] == "estop"]
    assert stops and stops[0]["source"] == "operator", [e["type"] for e in arch.events]
    t_us, status = arch.telemetry["t_us"], arch.telemetry["status"].astype(int)
    armed_before = status[(t_us < stops[0]["t_us"])] & int(Status.ARMED)
    assert armed_before.any(), "the rig was never armed before the e-stop"
    after = (t_us > stops[0]["t_us"] + 20_000)
    assert after.sum() > 10, "no telemetry after the e-stop"
    safe = (status[after] & int(Status.ESTOP | Status.SAFE_STATE)) != 0
    not_armed = (status[after] & int(Status.ARMED)) == 0
    assert np.all(safe | not_armed), "the rig left its safe state after the e-stop"


def test_operator_controls_need_the_token_beyond_loopback(browser, tmp_path, protocols_dir):
    served = Served(tmp_path / "out", protocols_dir, "--host", "0.0.0.0")
    try:
        assert served.token, "no access token printed:\n" + "".join(served.lines)
        ctx, page = open_page(browser, served.local_url("operator dashboard"))
        try:
            time.sleep(1.0)
            text = body_text(page)
            assert "Access token" in text
            for control in ("EMERGENCY STOP", "Start session", "Abort", "Height (m)"):
                assert control not in text
            assert page.get_by_role("button").filter(has_text="Start").count() == 0
            fill(page, "Access token", "not-the-token")
            press(page, "Unlock", lambda: "Wrong token" in body_text(page), "the refusal")
            assert "Start session" not in body_text(page)
            fill(page, "Access token", served.token)
            press(page, "Unlock", lambda: "Start session" in body_text(page), "the unlocked dashboard")
        finally:
            ctx.close()
        # The participant view on the same bind holds no controls at all.
        pctx, pv = open_page(browser, served.local_url("participant view"))
        try:
            assert pv.locator("button:visible").count() == 0
        finally:
            pctx.close()
    finally:
        assert served.stop() == 0
    shutil.rmtree(tmp_path / "out", ignore_errors=True)


def test_serial_rig_on_the_emulated_device(browser, tmp_path, protocols_dir):
    emu = subprocess.Popen([*exoconsole_command(), "emulate"], stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        m = re.search(r"(/\S+ttyEMU\d+)", emu.stdout.readline())
        assert m, "the emulator printed no device"
        served = Served(tmp_path / "out", protocols_dir, "--rig", "serial", "--port", m.group(1))
        try:
            ctx, op = open_page(browser, served.urls["operator dashboard"])
            try:
                fill_participant(op, "P03")
                op.get_by_role("tab", name="Protocol").click()
                choose(op, "Protocol", "mjt")
                press(op, "Start session", lambda: state_of(op) == "RUNNING", "a running session")
                op.get_by_role("tab", name="Rig").click()
                wait_for(op, lambda: re.search(r"Connected: yes · [1-9]\d* frames/s", body_text(op)), 20, "link status")
                assert f"serial on {m.group(1)}" in body_text(op)
                wait_for(op, lambda: "Trial 1 / 12" in body_text(op), 20, "the first trial")
                time.sleep(2.0)
                press(op, "Abort", lambda: state_of(op) in ("ABORTED", "FAULTED"), "an aborted session")
                assert state_of(op) == "ABORTED"
                path = archive_of(op)
            finally:
                ctx.close()
        finally:
            assert served.stop() == 0
        arch = read_archive(path)
        assert arch.complete and arch.telemetry["t_us"].size > 200  # > 1 s at 200 Hz
    finally:
        os.killpg(emu.pid, signal.SIGTERM)
        emu.wait(timeout=15)
