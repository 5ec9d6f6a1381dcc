"""The participant screen's frames, built from a real session on the simulated rig."""
from __future__ import annotations

import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from console.participant_view import (
    FrameBuilder, ViewFrame, backdrop_key, render_backdrop, render_html,
)  # fmt: skip


def _numbers(points: str) -> np.ndarray:
    return np.array([float(v) for v in re.split(r"[ ,]", points) if v])


def test_trace_frame_draws_reference_ahead_and_measured_behind_now():
    ref_t = np.linspace(-3.0, 2.0, 201)
    past_t = np.linspace(-3.0, 0.0, 121)
    frame = ViewFrame(ref_t_s=ref_t, ref_angle_deg=50 + 40 * np.sin(ref_t), past_t_s=past_t,
                      past_angle_deg=np.full(past_t.size, 30.0), preview_s=2.0, sample_wall_ms=123.5)
    page = render_html(frame)
    assert 'data-sample-wall-ms="123.500"' in page
    lines = re.findall(r'<polyline points="([^"]*)"', page)
    assert len(lines) == 3  # reference behind, reference ahead, measured
    ahead_x = _numbers(lines[1])[0::2]
    measured_x = _numbers(lines[2])[0::2]
    now_x = float(re.search(r'<line x1="([\d.]+)" y1="110"', render_backdrop(frame)).group(1))
    assert ahead_x.min() == pytest.approx(now_x, abs=0.1) and ahead_x.max() > now_x + 300
    assert measured_x.max() == pytest.approx(now_x, abs=0.1)
    # 30 deg measured sits on the 30 deg grid line of the backdrop
    grid_30_y = float(re.search(r'<text x="20" y="([\d.]+)"[^>]*>30°', render_backdrop(frame)).group(1)) - 16
    assert np.allclose(_numbers(lines[2])[1::2], grid_30_y, atol=0.1)


def test_frames_hold_no_control_and_escape_text():
    page = render_html(ViewFrame(cue="<b>Rest</b>", cue_detail="a & b", timer="4:32"))
    assert "<b>" not in page and "&lt;b&gt;Rest&lt;/b&gt;" in page and "a &amp; b" in page
    for frame in (ViewFrame(cue="Rest"), ViewFrame(mode="avatar", ref_t_s=np.zeros(2), ref_angle_deg=np.zeros(2))):
        html = render_html(frame) + render_backdrop(frame)
        assert not re.search(r"<(button|input|select|textarea|a)\b", html)


def test_backdrop_changes_only_with_mode_or_cue():
    trace = ViewFrame(past_t_s=np.zeros(3), past_angle_deg=np.ones(3))
    assert backdrop_key(trace) == backdrop_key(ViewFrame(past_t_s=np.ones(2), past_angle_deg=np.zeros(2)))
    assert backdrop_key(trace) != backdrop_key(ViewFrame(mode="avatar"))
    assert backdrop_key(trace) != backdrop_key(ViewFrame(cue="Rest"))


def test_rest_cue_splits_and_counts_down():
    b = FrameBuilder()
    rest = b._rest_frame("trace", 272.0, "Rest: relax your arm")
    assert (rest.cue, rest.cue_detail, rest.timer, rest.countdown) == ("Rest", "relax your arm", "4:32", None)
    last = b._rest_frame("trace", 2.2, "Rest: relax your arm")
    assert (last.cue, last.countdown) == ("Get ready", 3)


def test_frames_follow_a_real_session(tmp_path: Path):
    sim = pytest.importorskip("sim")
    from console.session import ParticipantInfo, Session
    from protocols import load_protocol

    ex = load_protocol("mjt").expand(participant_number=1)
    person = ParticipantInfo(id="P01", number=1, sex="female", age_years=30, height_m=1.7, body_mass_kg=65,
                             a_m=0.12, b_m=0.2, phi_deg=20)  # fmt: skip
    session = Session(ex, sim.SimRig(seed=3, realtime=True), person, tmp_path, realtime=True)
    builder = FrameBuilder()
    assert builder.build(None, "trace", time.time()).cue == "Please wait"
    runner = threading.Thread(target=session.run, daemon=True)
    runner.start()
    try:
        deadline = time.monotonic() + 60
        frame = builder.build(session, "trace", time.time())
        while (frame.cue is not None or frame.past_t_s.size < 50) and time.monotonic() < deadline:
            time.sleep(0.1)
            frame = builder.build(session, "trace", time.time())
        assert frame.cue is None and frame.header == f"Task 1 of {len(ex.trials)}"
        assert frame.past_t_s[-1] == 0.0 and frame.past_t_s[0] >= -3.0
        assert frame.ref_t_s[0] == -3.0 and frame.ref_t_s[-1] == pytest.approx(ex.trials[0].preview_s)
        # the newest sample's wall time is no later than now and not far behind it
        assert 0.0 <= time.time() * 1000.0 - frame.sample_wall_ms < 5000.0
        session.abort("operator")
        runner.join(timeout=15)
        assert builder.build(session, "trace", time.time()).cue == "Session stopped"
    finally:
        if runner.is_alive():
            session.estop("operator")
            runner.join(timeout=15)
