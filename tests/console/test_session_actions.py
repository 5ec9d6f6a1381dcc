"""Operator actions on a running session (real SimRig, unpaced): pause, resume, skip, abort,
e-stop, assistance, calibration review; every action archived with its value and source."""
from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest

from analysis.archive import read_archive
from console.session import ActionNotAllowed, ParticipantInfo, Session, SessionState
from protocols import load_protocol
from sim import SimRig

from session_fixtures import trial_statuses


def _session(out_dir: Path, protocol: str = "bench-ramp", condition: str | None = "DF", **kw: Any) -> Session:
    expanded = load_protocol(protocol).expand(participant_number=1, seed=5, conditions=[condition] if condition else None)
    kw.setdefault("auto_accept_calibration", True)
    return Session(expanded, SimRig(seed=5, chunk_s=0.25), ParticipantInfo("P05"), out_dir, realtime=False, **kw)


def _on(session: Session, when: Callable[[dict[str, Any]], bool], action: Callable[[], None]) -> None:
    """Do `action` once, from the session thread, at the first event matching `when`."""
    fired = {"done": False}

    def cb(ev: dict[str, Any]) -> None:
        if not fired["done"] and when(ev):
            fired["done"] = True
            action()

    session.subscribe(cb)


def _when_state(session: Session, state: SessionState, action: Callable[[], None]) -> threading.Thread:
    """Do `action` from another thread (as the dashboard does) once the session is in `state`."""

    def run() -> None:
        deadline = time.monotonic() + 60
        while session.state is not state and time.monotonic() < deadline:
            time.sleep(0.002)
        action()

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def _start(ev: dict[str, Any], index: int, attempt: int = 1) -> bool:
    return ev["type"] == "trial_start" and ev["trial_index"] == index and ev["detail"].get("attempt") == attempt


def test_pause_interrupts_a_trial_and_resume_runs_it_again(out_dir: Path) -> None:
    s = _session(out_dir)
    _on(s, lambda ev: _start(ev, 1), lambda: s.pause("operator"))
    t = _when_state(s, SessionState.paused, lambda: s.resume("operator"))
    assert s.run() is SessionState.finished, s.error
    t.join()
    arc = read_archive(s.archive_path)
    flow = ("trial_start", "trial_end", "pause", "resume")
    ev1 = [(e["type"], e["detail"].get("status"), e["detail"].get("attempt")) for e in arc.events
           if e["trial_index"] == 1 and e["type"] in flow]  # fmt: skip
    assert ev1[:4] == [("trial_start", None, 1), ("pause", None, None), ("trial_end", "aborted", 1), ("resume", None, None)]
    assert ev1[4:] == [("trial_start", None, 2), ("trial_end", "completed", 2)]
    assert trial_statuses(arc) == {0: "completed", 1: "completed", 2: "completed", 3: "completed"}
    pause = next(e for e in arc.events if e["type"] == "pause")
    assert pause["source"] == "operator" and pause["detail"] == {"action": "pause", "value": None}
    # The completed attempt has its full length of samples inside its own window.
    start = next(e for e in arc.events if _start(e, 1, 2))
    t_us = arc.telemetry["t_us"]
    inside = (t_us >= start["detail"]["t_start_us"]) & (t_us < start["detail"]["t_end_us"])
    assert abs(int(inside.sum()) - 9.0 * 200) <= 1
    assert np.all(arc.telemetry["trial_index"][inside] == 1)


def test_skip_ends_the_trial_and_the_session_goes_on(out_dir: Path) -> None:
    s = _session(out_dir)
    _on(s, lambda ev: _start(ev, 2), lambda: s.skip("operator"))
    assert s.run() is SessionState.finished, s.error
    arc = read_archive(s.archive_path)
    assert trial_statuses(arc) == {0: "completed", 1: "completed", 2: "skipped", 3: "completed"}
    skip = next(e for e in arc.events if e["type"] == "skip")
    assert skip["trial_index"] == 2 and skip["source"] == "operator"


def test_abort_closes_a_complete_archive(out_dir: Path) -> None:
    s = _session(out_dir)
    _on(s, lambda ev: _start(ev, 1), lambda: s.abort("cli"))
    assert s.run() is SessionState.aborted
    arc = read_archive(s.archive_path)
    assert arc.complete
    assert trial_statuses(arc) == {0: "completed", 1: "aborted"}
    assert [e["type"] for e in arc.events][-3:] == ["abort", "trial_end", "session_end"]
    assert arc.events[-1]["detail"]["status"] == "aborted"
    assert next(e for e in arc.events if e["type"] == "abort")["source"] == "cli"
    with pytest.raises(ActionNotAllowed, match="aborted"):
        s.pause("operator")


def test_estop_stops_the_rig_at_once_and_resume_rearms(out_dir: Path) -> None:
    s = _session(out_dir)
    _on(s, lambda ev: _start(ev, 0), lambda: s.estop("operator"))
    t = _when_state(s, SessionState.paused, lambda: s.resume("operator"))
    assert s.run() is SessionState.finished, s.error
    t.join()
    arc = read_archive(s.archive_path)
    types = [e["type"] for e in arc.events if e["trial_index"] == 0 and e["type"] in ("trial_start", "trial_end", "estop", "resume")]
    assert types[:4] == ["trial_start", "estop", "trial_end", "resume"]
    estop_t = next(e["t_us"] for e in arc.events if e["type"] == "estop")
    status = arc.telemetry["status"][arc.telemetry["t_us"] > estop_t]
    assert status[0] & 4  # Status.ESTOP latched on the rig right after the request
    assert trial_statuses(arc)[0] == "completed"


def test_assistance_changes_are_archived_and_applied(out_dir: Path) -> None:
    s = _session(out_dir, protocol="mjt", condition="DF")
    with pytest.raises(ActionNotAllowed, match="out of range"):
        s.set_assistance(1.5, "operator")
    _on(s, lambda ev: _start(ev, 3), lambda: s.set_assistance(0.5, "operator"))
    assert s.run() is SessionState.finished, s.error
    arc = read_archive(s.archive_path)
    action = next(e for e in arc.events if e["type"] == "operator_action")
    assert action["detail"] == {"action": "set_assistance", "value": 0.5} and action["source"] == "operator"
    assert [c["config"]["assistance"] for c in arc.configs] == [0.75, 0.5]
    assert "assistance" in arc.configs[-1]["reason"]


def test_actions_that_do_not_apply_say_why(out_dir: Path) -> None:
    s = _session(out_dir)
    with pytest.raises(ActionNotAllowed, match="idle"):
        s.resume("operator")
    assert "estop" in s.allowed_actions()
    errors: list[str] = []

    def try_resume() -> None:
        try:
            s.resume("operator")
        except ActionNotAllowed as e:
            errors.append(str(e))

    _on(s, lambda ev: _start(ev, 0), try_resume)
    assert s.run() is SessionState.finished
    assert errors and "running" in errors[0] and "pause" in errors[0]


def test_calibration_is_reviewed_by_the_operator(out_dir: Path) -> None:
    s = _session(out_dir, protocol="ga-calibration", condition=None, auto_accept_calibration=False)

    def decide() -> None:
        if "accept_calibration" in s.allowed_actions():
            s.accept_calibration("operator")
        else:
            with pytest.raises(ActionNotAllowed, match="failed its checks"):
                s.accept_calibration("operator")
            s.skip("operator")

    t = _when_state(s, SessionState.reviewing_calibration, decide)
    assert s.run() is SessionState.finished, s.error
    t.join()
    arc = read_archive(s.archive_path)
    fits = [e["detail"] for e in arc.events if e["type"] == "calibration_fit"]
    assert fits[0]["awaiting"] == "operator" and fits[0]["accepted"] is None
    assert fits[-1]["accepted"] is bool(fits[-1]["ok"])
    assert ("calibration-fit.json" in arc.attachments) is bool(fits[-1]["ok"])
    assert s.calibration is not None


def test_live_buffer_holds_the_latest_telemetry(out_dir: Path) -> None:
    s = _session(out_dir, protocol="mjt", condition="DF")
    assert s.run() is SessionState.finished, s.error
    snap = s.live.snapshot(2.0)
    assert set(snap) == {"t_s", "angle_deg", "angle_ref_deg", "force_n", "force_ref_n", "command_force_n", "command_speed_m_s"}
    assert 395 <= len(snap["t_s"]) <= 401 and np.all(np.diff(snap["t_s"]) > 0)
    arc = read_archive(s.archive_path)
    assert snap["t_s"][-1] == pytest.approx(arc.telemetry["t_us"][-1] / 1e6)
    assert np.allclose(snap["force_n"], arc.telemetry["force_n"][-len(snap["t_s"]) :], atol=1e-4)
    assert s.last_trial_metrics["trial_index"] == 11 and "angle_rmse_deg" in s.last_trial_metrics


def test_participant_info_is_validated_with_field_names() -> None:
    from rig.config import ConfigError

    with pytest.raises(ConfigError) as e:
        ParticipantInfo("P01", height_m=3.0, body_mass_kg=5.0, sex="x")
    text = str(e.value)
    assert "participant.height_m = 3.0" in text and "participant.body_mass_kg = 5.0" in text and "participant.sex" in text
    p = ParticipantInfo("P01", number=3, phi_deg=30.0)
    assert ParticipantInfo.from_metadata(p.to_metadata()) == p
    assert p.geometry().phi_rad == pytest.approx(np.radians(30.0))


def test_gains_changes_are_archived_and_applied(out_dir: Path) -> None:
    from rig.config import ControllerGains

    s = _session(out_dir)
    gains = ControllerGains(p=0.5, i=5.0)
    _on(s, lambda ev: _start(ev, 2), lambda: s.set_gains("DF", gains, "operator"))
    assert s.run() is SessionState.finished, s.error
    arc = read_archive(s.archive_path)
    action = next(e for e in arc.events if e["type"] == "operator_action")
    assert action["detail"]["action"] == "set_gains" and action["detail"]["value"]["p"] == 0.5
    assert arc.configs[-1]["config"]["gains"]["i"] == 5.0 and arc.configs[0]["config"]["gains"] is None


def test_resume_carries_an_accepted_calibration_into_the_next_part(out_dir: Path) -> None:
    first = _session(out_dir, protocol="familiarization", condition=None)
    _on(first, lambda ev: _start(ev, 2), lambda: first.abort("operator"))
    assert first.run() is SessionState.aborted
    arc1 = read_archive(first.archive_path)
    fit = [e["detail"] for e in arc1.events if e["type"] == "calibration_fit"][-1]
    expanded = load_protocol("familiarization").expand(participant_number=1, seed=5)
    second = Session(expanded, SimRig(seed=6, chunk_s=0.25), ParticipantInfo("P05"), out_dir, realtime=False,
                     auto_accept_calibration=True, resume_from=first.archive_path)  # fmt: skip
    assert second.start_trial_index == 2
    assert second.run() is SessionState.finished, second.error
    arc2 = read_archive(second.archive_path)
    assert trial_statuses(arc2) == {i: "completed" for i in range(2, 7)}
    assert arc2.metadata["session"]["session_id"] == arc1.metadata["session"]["session_id"]
    kinds = {c["config"]["ga_model"]["kind"] for c in arc2.configs}
    if fit["accepted"]:
        assert kinds == {"fitted"}
        carried = [e["detail"] for e in arc2.events if e["type"] == "calibration_fit"]
        assert carried and carried[0]["decision"].startswith("carried over")
        assert "calibration-fit.json" in arc2.attachments
    else:
        assert kinds == {"geometric"}


REST_PROTOCOL = """
description = "two short MJT blocks with a 1 s rest between them"
kind = "suit"
end_effector = "suit"
preview_s = 2.0

[conditions]
names = ["DF"]

[[blocks]]
name = "first"
trial = "mjt"
repetitions = 1
rest_after_s = 1.0

[blocks.reference]
target_deg = [30]
start_deg = 0
peak_speed_deg_s = 84
hold_s = 0.5

[[blocks]]
name = "second"
trial = "mjt"
repetitions = 1

[blocks.reference]
target_deg = [30]
start_deg = 0
peak_speed_deg_s = 84
hold_s = 0.5
"""


def test_a_paced_rest_is_counted_down_in_real_time(tmp_path: Path, out_dir: Path) -> None:
    path = tmp_path / "short-rest.toml"
    path.write_text(REST_PROTOCOL)
    expanded = load_protocol(str(path)).expand(seed=1)
    assert [t.kind for t in expanded.trials] == ["mjt", "rest", "mjt"]
    s = Session(expanded, SimRig(seed=1, realtime=True), ParticipantInfo("P05"), out_dir, realtime=True,
                auto_accept_calibration=True)  # fmt: skip
    remaining: list[float] = []
    t = _when_state(s, SessionState.resting, lambda: remaining.append(s.rest_remaining_s))
    assert s.run() is SessionState.finished, s.error
    t.join()
    arc = read_archive(s.archive_path)
    assert trial_statuses(arc) == {0: "completed", 1: "completed", 2: "completed"}
    rest = {e["type"]: e["t_us"] for e in arc.events if e["type"] in ("rest_start", "rest_end")}
    assert 0.9e6 <= rest["rest_end"] - rest["rest_start"] <= 1.5e6  # rig clock, paced to the wall clock
    assert remaining and 0.0 < remaining[0] <= 1.0
    assert not np.any(arc.telemetry["trial_index"] == 1)  # rest samples belong to no trial
