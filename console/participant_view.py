"""The participant's screen: its own viser server, showing only what the protocol shows.

Two modes, chosen by the operator:

- ``trace``: the study's screen. Time runs right to left past a fixed "now"
  line; the reference elevation is drawn ahead of it by the trial's preview
  horizon (2 s in the study) and the measured elevation trails behind it as a
  moving trace.
- ``avatar``: a side view of the arm: a translucent arm at the reference angle
  and a solid arm at the measured angle.

Between trials the screen shows cues (rest with its timer, a countdown, get
ready, session finished). Nothing on this server changes any state: the page
holds no control element, and the viser chrome is hidden by a ``<style>`` block
(it depends on the client's DOM, so `tests/browser/` guards it).

The picture is one SVG inside an HTML element that is replaced at up to 60 Hz;
each frame carries ``data-sample-wall-ms``, the wall-clock time (ms since the
epoch) at which the newest sample it draws existed on the rig, so a browser can
measure sample-to-paint latency (`tests/perf/bench_view.py`).
"""
from __future__ import annotations

import contextlib
import io
import dataclasses
import html
import math
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import viser

ViewMode = Literal["trace", "avatar"]
VIEW_MODES: tuple[str, ...] = ("trace", "avatar")

FRAME_RATE_HZ = 40.0  # >= 30 required; more only loads the browser and adds latency under load
TRACE_POINTS_PER_S = 40.0
PAST_S = 3.0  # how much measured trace stays on screen behind "now"
ANGLE_RANGE_DEG = (-5.0, 105.0)
WIDTH, HEIGHT = 1600, 900  # SVG user units; the SVG scales to the window

BACKGROUND = "#05070b"
REFERENCE_COLOUR = "#38d9f5"
MEASURED_COLOUR = "#ffb020"
GRID_COLOUR = "#2a3140"
TEXT_COLOUR = "#e8ecf2"

# Hides viser's panel chrome, buttons and notifications; the overlay below is
# position:fixed, so it escapes the (hidden-looking) panel it lives in.
CHROME_STYLE = """<style>
button, input, select, textarea, [role=slider], .mantine-Notifications-root,
.mantine-Notification-root { display: none !important; }
body, #root { background: %s !important; cursor: none; }
canvas { display: none !important; }
</style>""" % BACKGROUND


@dataclass(frozen=True)
class ViewFrame:
    """Everything one participant frame shows (angles in degrees, times in seconds)."""

    mode: ViewMode = "trace"
    cue: str | None = None  # big text instead of the trace/avatar
    cue_detail: str = ""  # smaller line under the cue (a timer, "thank you")
    countdown: int | None = None  # a big number, e.g. the last seconds of a rest
    timer: str = ""  # a rest's time left, m:ss
    header: str = ""  # small line at the top (trial progress)
    hint: str = ""  # line under the header (e.g. "relax your arm")
    past_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # measured, relative to now (<= 0)
    past_angle_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    ref_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # reference, relative to now
    ref_angle_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    preview_s: float = 2.0
    sample_wall_ms: float = 0.0  # wall time at which the newest drawn sample existed
    sent_wall_ms: float = 0.0  # wall time at which the frame was handed to the server


def _x_of(t_rel_s: np.ndarray, preview_s: float) -> np.ndarray:
    """Screen x of a time relative to now: past on the left, preview on the right."""
    span_s = PAST_S + preview_s
    left, right = 140.0, WIDTH - 40.0
    return left + (np.asarray(t_rel_s) + PAST_S) / span_s * (right - left)


def _y_of(angle_deg: np.ndarray) -> np.ndarray:
    lo, hi = ANGLE_RANGE_DEG
    top, bottom = 120.0, HEIGHT - 40.0
    return bottom - (np.asarray(angle_deg) - lo) / (hi - lo) * (bottom - top)


def _polyline(x: np.ndarray, y: np.ndarray) -> str:
    ok = np.isfinite(x) & np.isfinite(y)
    return " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(x[ok], y[ok]))


def _layer_open(element_id: str, z: int, background: str, attrs: str = "") -> str:
    # (no will-change: an own compositing layer per overlay measured slower with software compositing)
    return (
        f'<div id="{element_id}" {attrs}style="position:fixed;inset:0;z-index:{z};background:{background};'
        f'pointer-events:none">'
        f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {WIDTH} {HEIGHT}" preserveAspectRatio="xMidYMid meet" '
        f'style="width:100vw;height:100vh;display:block;font-family:DejaVu Sans,Arial,sans-serif">'
    )


def _header(frame: ViewFrame) -> str:
    parts = []
    if frame.header:
        parts.append(f'<text x="60" y="70" font-size="44" fill="{TEXT_COLOUR}" opacity="0.85">{html.escape(frame.header)}</text>')
    if frame.hint:
        parts.append(
            f'<text x="{WIDTH - 40}" y="70" font-size="44" fill="{MEASURED_COLOUR}" text-anchor="end">{html.escape(frame.hint)}</text>'
        )
    return "".join(parts)


def _trace_backdrop_svg(preview_s: float) -> str:
    out = []
    x_now = float(_x_of(np.array([0.0]), preview_s)[0])
    for a in (0, 30, 60, 90):
        y = float(_y_of(np.array([a]))[0])
        out.append(f'<line x1="140" y1="{y:.1f}" x2="{WIDTH - 40}" y2="{y:.1f}" stroke="{GRID_COLOUR}" stroke-width="3"/>')
        out.append(f'<text x="20" y="{y + 16:.1f}" font-size="44" fill="{TEXT_COLOUR}" opacity="0.7">{a}°</text>')
    # the preview region is slightly lighter so "ahead" reads at a glance
    out.append(f'<rect x="{x_now:.1f}" y="110" width="{WIDTH - 40 - x_now:.1f}" height="{HEIGHT - 150}" fill="#ffffff" opacity="0.04"/>')
    out.append(f'<line x1="{x_now:.1f}" y1="110" x2="{x_now:.1f}" y2="{HEIGHT - 40}" stroke="#ffffff" stroke-width="4" opacity="0.6"/>')
    return "".join(out)


def _trace_svg(frame: ViewFrame) -> str:
    out = []
    x_now = float(_x_of(np.array([0.0]), frame.preview_s)[0])
    if frame.ref_t_s.size:
        x, y = _x_of(frame.ref_t_s, frame.preview_s), _y_of(frame.ref_angle_deg)
        past = frame.ref_t_s <= 0
        out.append(f'<polyline points="{_polyline(x[past], y[past])}" fill="none" stroke="{REFERENCE_COLOUR}" '
                   f'stroke-width="10" stroke-linejoin="round" stroke-linecap="round" opacity="0.35"/>')
        ahead = frame.ref_t_s >= 0
        out.append(f'<polyline points="{_polyline(x[ahead], y[ahead])}" fill="none" stroke="{REFERENCE_COLOUR}" '
                   f'stroke-width="14" stroke-linejoin="round" stroke-linecap="round"/>')
        now_ref = np.interp(0.0, frame.ref_t_s, frame.ref_angle_deg)
        out.append(f'<circle cx="{x_now:.1f}" cy="{float(_y_of(np.array([now_ref]))[0]):.1f}" r="22" fill="none" '
                   f'stroke="{REFERENCE_COLOUR}" stroke-width="8"/>')
    if frame.past_t_s.size:
        x, y = _x_of(frame.past_t_s, frame.preview_s), _y_of(frame.past_angle_deg)
        out.append(f'<polyline points="{_polyline(x, y)}" fill="none" stroke="{MEASURED_COLOUR}" stroke-width="12" '
                   f'stroke-linejoin="round" stroke-linecap="round"/>')
        out.append(f'<circle cx="{x[-1]:.1f}" cy="{y[-1]:.1f}" r="18" fill="{MEASURED_COLOUR}"/>')
    return "".join(out)


def _arm_end(cx: float, cy: float, length: float, angle_deg: float) -> tuple[float, float]:
    """Hand position of an arm elevated by angle_deg (0 = hanging down), facing right, SVG y down."""
    r = math.radians(angle_deg)
    return cx + length * math.sin(r), cy + length * math.cos(r)


AVATAR_SHOULDER = (640.0, 300.0)
AVATAR_ARM = 420.0


def _avatar_backdrop_svg() -> str:
    cx, cy = AVATAR_SHOULDER
    arm = AVATAR_ARM
    out = [
        # torso and head, for orientation only
        f'<rect x="{cx - 130}" y="{cy - 40}" width="150" height="480" rx="60" fill="#2c3444"/>',
        f'<circle cx="{cx - 55}" cy="{cy - 120}" r="70" fill="#2c3444"/>',
    ]
    for a in (0, 30, 60, 90):
        ex, ey = _arm_end(cx, cy, arm + 60, a)
        out.append(f'<line x1="{cx}" y1="{cy}" x2="{ex:.1f}" y2="{ey:.1f}" stroke="{GRID_COLOUR}" stroke-width="3"/>')
        tx, ty = _arm_end(cx, cy, arm + 115, a)
        out.append(f'<text x="{tx:.1f}" y="{ty + 16:.1f}" font-size="40" fill="{TEXT_COLOUR}" opacity="0.7" text-anchor="middle">{a}°</text>')
    return "".join(out)


def _avatar_svg(frame: ViewFrame) -> str:
    cx, cy = AVATAR_SHOULDER
    arm = AVATAR_ARM
    out = []
    if frame.ref_t_s.size:
        ref_now = float(np.interp(0.0, frame.ref_t_s, frame.ref_angle_deg))
        ex, ey = _arm_end(cx, cy, arm, ref_now)
        out.append(f'<line x1="{cx}" y1="{cy}" x2="{ex:.1f}" y2="{ey:.1f}" stroke="{REFERENCE_COLOUR}" stroke-width="90" '
                   f'stroke-linecap="round" opacity="0.35"/>')
    if frame.past_t_s.size:
        ex, ey = _arm_end(cx, cy, arm, float(frame.past_angle_deg[-1]))
        out.append(f'<line x1="{cx}" y1="{cy}" x2="{ex:.1f}" y2="{ey:.1f}" stroke="{MEASURED_COLOUR}" stroke-width="56" '
                   f'stroke-linecap="round"/>')
    out.append(f'<circle cx="{cx}" cy="{cy}" r="34" fill="#8a93a6"/>')
    return "".join(out)


def _cue_svg(frame: ViewFrame) -> str:
    cue = frame.cue or ""
    size = min(150, int(2.4 * WIDTH / max(1, len(cue))))  # long cues shrink to stay on screen
    out = [f'<text x="{WIDTH / 2}" y="{HEIGHT * 0.30:.0f}" font-size="{size}" font-weight="bold" fill="{TEXT_COLOUR}" '
           f'text-anchor="middle">{html.escape(cue)}</text>']
    if frame.cue_detail:
        size = min(90, int(2.4 * WIDTH / max(1, len(frame.cue_detail))))
        out.append(f'<text x="{WIDTH / 2}" y="{HEIGHT * 0.47:.0f}" font-size="{size}" fill="{REFERENCE_COLOUR}" '
                   f'text-anchor="middle">{html.escape(frame.cue_detail)}</text>')
    big = str(frame.countdown) if frame.countdown is not None else frame.timer
    if big:
        size = 300 if frame.countdown is not None else 220
        out.append(f'<text x="{WIDTH / 2}" y="{HEIGHT * 0.85:.0f}" font-size="{size}" font-weight="bold" '
                   f'fill="{MEASURED_COLOUR}" text-anchor="middle">{html.escape(big)}</text>')
    return "".join(out)


def backdrop_key(frame: ViewFrame) -> tuple[str, float, str, str]:
    """What the backdrop depends on: it is resent only when this changes."""
    return ("cue" if frame.cue is not None else frame.mode, frame.preview_s, frame.header, frame.hint)


def render_backdrop(frame: ViewFrame) -> str:
    """The still part of the screen (background, grid, labels, torso, the trial's header),
    behind `render_html`; text is costly to paint, so none of it is redrawn per frame."""
    kind, preview_s, _, _ = backdrop_key(frame)
    body = "" if kind == "cue" else _avatar_backdrop_svg() if kind == "avatar" else _trace_backdrop_svg(preview_s)
    return _layer_open("exo-backdrop", 9999, BACKGROUND) + _header(frame) + body + "</svg></div>"


def render_html(frame: ViewFrame) -> str:
    """The moving part of the participant page for one frame (an SVG in a full-window overlay)."""
    if frame.cue is not None:
        body = _cue_svg(frame)
    elif frame.mode == "avatar":
        body = _avatar_svg(frame)
    else:
        body = _trace_svg(frame)
    attrs = (f'data-mode="{frame.mode}" data-sample-wall-ms="{frame.sample_wall_ms:.3f}" '
             f'data-sent-wall-ms="{frame.sent_wall_ms:.3f}" ')
    return _layer_open("exo-participant", 10000, "transparent", attrs) + body + "</svg></div>"


def _mmss(seconds: float) -> str:
    s = max(0, int(math.ceil(seconds)))
    return f"{s // 60}:{s % 60:02d}"


def _state_name(session: Any) -> str:
    state = getattr(session, "state", "idle")
    return str(getattr(state, "value", state)).lower()


_SENT_ATTR = re.compile(r'data-sent-wall-ms="[^"]*"')
COUNTDOWN_S = 5.0  # the last seconds of a rest show a countdown


class FrameBuilder:
    """Turns a session's live state into `ViewFrame`s.

    Keeps the one piece of state the frames need: the offset between the rig
    clock and the wall clock, estimated as the smallest (wall time seen - sample
    time) so far; the newest sample's wall time is its rig time plus that offset.
    """

    def __init__(self) -> None:
        self._session: Any = None
        self._offset_s = math.inf
        self._last_t_s = -math.inf

    def build(self, session: Any, mode: ViewMode, wall_s: float) -> ViewFrame:
        if session is not self._session:
            self._session, self._offset_s, self._last_t_s = session, math.inf, -math.inf
        if session is None:
            return ViewFrame(mode=mode, cue="Please wait", cue_detail="The session will start soon")
        state = _state_name(session)
        trial = getattr(session, "current_trial", None)
        if state == "finished":
            return ViewFrame(mode=mode, cue="Session finished", cue_detail="Thank you!")
        if state == "aborted":
            return ViewFrame(mode=mode, cue="Session stopped", cue_detail="Please stay relaxed")
        if state == "faulted":
            return ViewFrame(mode=mode, cue="Please wait", cue_detail="The operator is checking the system")
        if state == "paused":
            return ViewFrame(mode=mode, cue="Paused", cue_detail="Please relax your arm")
        if state == "reviewing_calibration":
            return ViewFrame(mode=mode, cue="Please wait", cue_detail="Checking the calibration")
        if state == "resting":
            cue = str(trial.params.get("cue", "") or "Rest") if trial is not None and trial.kind == "rest" else "Rest"
            return self._rest_frame(mode, float(getattr(session, "rest_remaining_s", 0.0) or 0.0), cue)
        if state == "idle" or trial is None:
            return ViewFrame(mode=mode, cue="Get ready", cue_detail="The session will start soon")
        reference = getattr(trial, "reference", "none")
        if trial.kind == "rest" or reference == "none":
            return ViewFrame(mode=mode, cue="Please wait")
        if reference not in ("angle", "position"):
            return ViewFrame(mode=mode, cue="Bench test", cue_detail="running")
        return self._task_frame(session, trial, mode, wall_s)

    def _rest_frame(self, mode: ViewMode, remaining_s: float, cue: str) -> ViewFrame:
        """A rest: its cue ("Rest: relax your arm" -> "Rest" over "relax your arm") and timer,
        then a countdown over its last seconds."""
        if remaining_s <= COUNTDOWN_S:
            return ViewFrame(mode=mode, cue="Get ready", countdown=max(1, int(math.ceil(remaining_s))))
        head, _, tail = cue.partition(":")
        return ViewFrame(mode=mode, cue=head.strip().capitalize() or "Rest", cue_detail=tail.strip(), timer=_mmss(remaining_s))

    def _task_frame(self, session: Any, trial: Any, mode: ViewMode, wall_s: float) -> ViewFrame:
        preview_s = float(getattr(trial, "preview_s", 2.0) or 2.0)
        snap = session.live.snapshot(PAST_S + 0.5)
        t_s = np.asarray(snap.get("t_s", ()), dtype=float)
        angle_deg = np.asarray(snap.get("angle_deg", ()), dtype=float)
        finite = np.isfinite(t_s) & np.isfinite(angle_deg)  # a sensor's first samples may be NaN
        t_s, angle_deg = t_s[finite], angle_deg[finite]
        trial_t_s = float(getattr(session, "trial_time_s", 0.0) or 0.0)
        past_t = past_a = np.zeros(0)
        sample_wall_ms = wall_s * 1000.0
        if t_s.size:
            t_new = float(t_s[-1])
            if t_new < self._last_t_s:  # a new rig clock: start the estimate again
                self._offset_s = math.inf
            self._last_t_s = t_new
            self._offset_s = min(self._offset_s, wall_s - t_new)
            sample_wall_ms = (t_new + self._offset_s) * 1000.0
            keep = np.flatnonzero(t_s >= t_new - PAST_S)
            # ~100 points a second is smooth at this size; every sample would only cost paint time
            step = max(1, int(round(keep.size / (PAST_S * TRACE_POINTS_PER_S))))
            keep = np.unique(np.concatenate((keep[::-1][::step][::-1], keep[-1:])))
            past_t, past_a = t_s[keep] - t_new, angle_deg[keep]
        ref_rel = np.linspace(-PAST_S, preview_s, int((PAST_S + preview_s) * TRACE_POINTS_PER_S) + 1)
        t_in_trial = np.clip(trial_t_s + ref_rel, 0.0, float(trial.duration_s))
        ref = np.asarray(trial.reference_at(t_in_trial), dtype=float)
        total = len(getattr(getattr(session, "expanded", None), "trials", ()) or ())
        header = f"Task {trial.index + 1} of {total}" if total else f"Task {trial.index + 1}"
        hint = "Relax your arm" if trial.kind == "calibration" else ""
        return ViewFrame(mode=mode, header=header, hint=hint, past_t_s=past_t, past_angle_deg=past_a,
                         ref_t_s=ref_rel, ref_angle_deg=ref, preview_s=preview_s, sample_wall_ms=sample_wall_ms)


class ParticipantView:
    """The participant's viser server and its frame loop (a daemon thread).

    get_session returns the session to show (or None); the operator picks the
    mode with `set_mode`. Nothing a participant's browser sends changes state.
    """

    def __init__(self, get_session: Callable[[], Any], host: str = "0.0.0.0", port: int = 8080) -> None:
        self._get_session = get_session
        self._mode: ViewMode = "trace"
        self._builder = FrameBuilder()
        with contextlib.redirect_stdout(io.StringIO()):  # viser prints a banner of its own; serve prints the URLs
            self.server = viser.ViserServer(host=host, port=port, label="exoconsole participant", verbose=False)
        self.server.scene.world_axes.visible = False
        self.server.gui.configure_theme(dark_mode=True, show_logo=False, show_share_button=False, control_width="small")
        self.server.gui.set_panel_label(None)
        self.server.gui.add_html(CHROME_STYLE)
        first = ViewFrame(cue="Please wait")
        self._backdrop = self.server.gui.add_html(render_backdrop(first))
        self._backdrop_key = backdrop_key(first)
        self._screen = self.server.gui.add_html(render_html(first))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="participant-view", daemon=True)
        self.frames_sent = 0

    @property
    def mode(self) -> ViewMode:
        return self._mode

    def set_mode(self, mode: str) -> None:
        if mode not in VIEW_MODES:
            raise ValueError(f"participant view mode {mode!r}: accepted one of {', '.join(VIEW_MODES)}")
        self._mode = mode  # type: ignore[assignment]

    def get_port(self) -> int:
        return self.server.get_port()

    def start(self) -> None:
        self._thread.start()

    def _loop(self) -> None:
        period_s = 1.0 / FRAME_RATE_HZ
        next_s = time.perf_counter()
        last = ""
        while not self._stop.is_set():
            try:
                wall_s = time.time()
                frame = self._builder.build(self._get_session(), self._mode, wall_s)
            except Exception as e:  # a half-started session must not kill the screen
                frame = ViewFrame(cue="Please wait", cue_detail=type(e).__name__)
            frame = dataclasses.replace(frame, sent_wall_ms=time.time() * 1000.0)
            content = render_html(frame)
            key = _SENT_ATTR.sub("", content)  # a frame that differs only in its send time is not sent
            if key != last:
                if backdrop_key(frame) != self._backdrop_key:
                    self._backdrop_key = backdrop_key(frame)
                    self._backdrop.content = render_backdrop(frame)
                self._screen.content = content
                self.server.flush()
                last = key
                self.frames_sent += 1
            next_s += period_s
            delay = next_s - time.perf_counter()
            if delay < 0:
                next_s = time.perf_counter()
            else:
                self._stop.wait(delay)

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.server.stop()
