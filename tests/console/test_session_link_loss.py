"""A session on the serial rig survives a pulled cable: the device drops to its safe
state, the interrupted trial is marked in the archive, and after the link is back the
trial runs again (unattended) or waits for the operator's resume."""
from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path

import pytest

from analysis.archive import read_archive
from console.session import ParticipantInfo, Session, SessionState
from protocols import load_protocol
from rig.serial_rig import SerialRig
from session_fixtures import trial_statuses
from sim.emulator import EmulatedDevice

pytestmark = pytest.mark.timeout(120)
PARTICIPANT = ParticipantInfo(id="B01", number=1, sex="male", age_years=30, height_m=1.75, body_mass_kg=70.0,
                              a_m=0.12, b_m=0.2, phi_deg=20.0)  # fmt: skip


def _pull_cable_mid_trial(session: Session, device: EmulatedDevice, trial_index: int, plugged_out_s: float) -> None:
    while not (session.current_trial is not None and session.current_trial.index == trial_index
               and session.trial_time_s > 1.0):  # fmt: skip
        if session.state in (SessionState.finished, SessionState.aborted, SessionState.faulted):
            return
        time.sleep(0.02)
    device.unplug()
    time.sleep(plugged_out_s)
    device.replug()


def _run(tmp_path: Path, *, unattended: bool) -> tuple[Session, list[dict]]:
    expanded = load_protocol("bench-ramp").expand(seed=1, conditions=["IF"])
    expanded = dataclasses.replace(expanded, trials=expanded.trials[:2],
                                   total_duration_s=sum(t.duration_s for t in expanded.trials[:2]))
    with EmulatedDevice(seed=1, watchdog_s=1.0) as device:
        rig = SerialRig(device.path)
        session = Session(expanded, rig, PARTICIPANT, tmp_path, realtime=True, auto_accept_calibration=True,
                          auto_resume_after_link_loss=unattended, link_wait_s=20.0)  # fmt: skip
        puller = threading.Thread(target=_pull_cable_mid_trial, args=(session, device, 1, 0.6), daemon=True)
        puller.start()
        seen: list[str] = []
        session.subscribe(lambda ev: seen.append(ev["type"]))
        runner = threading.Thread(target=session.run, daemon=True)
        runner.start()
        if not unattended:
            deadline = time.monotonic() + 30
            while "link_restored" not in seen and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(0.3)
            assert session.state is SessionState.paused  # waits for the operator
            session.resume("operator")
        runner.join(90)
        puller.join(5)
    assert session.archive_path is not None
    return session, read_archive(session.archive_path).events


@pytest.mark.parametrize("unattended", [True, False])
def test_a_pulled_cable_pauses_the_trial_and_the_session_goes_on(tmp_path: Path, unattended: bool) -> None:
    session, events = _run(tmp_path, unattended=unattended)
    assert session.state is SessionState.finished, session.error
    types = [e["type"] for e in events]
    assert "link_lost" in types and "link_restored" in types
    assert types.index("link_lost") < types.index("link_restored")
    ends = [e for e in events if e["type"] == "trial_end" and e["trial_index"] == 1]
    assert ends[0]["detail"]["status"] == "aborted" and ends[0]["detail"]["reason"] == "link_lost"
    assert ends[-1]["detail"]["status"] == "completed"  # run again after the link came back
    assert trial_statuses(read_archive(session.archive_path)) == {0: "completed", 1: "completed"}
