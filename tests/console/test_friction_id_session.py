"""The friction-id protocol end to end: headless on the simulated rig, then `exoconsole analyze --json`."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from console.session import ParticipantInfo, Session, SessionState
from protocols import load_protocol
from sim import SimRig

from session_fixtures import main


def _friction_id_subset() -> object:
    """One pull at every fifth speed (6 speeds across the range) and three break-away ramps: ~35 s of protocol."""
    expanded = load_protocol("friction-id").expand(participant_number=1, seed=7)
    speeds = sorted({t.params["speed_m_s"] for t in expanded.trials if t.kind == "friction_speed"})[::5]
    pulls = [next(t for t in expanded.trials if t.kind == "friction_speed" and t.params["speed_m_s"] == v) for v in speeds]
    ramps = [t for t in expanded.trials if t.kind == "friction_breakaway"][:3]
    trials = (*pulls, *ramps)
    return dataclasses.replace(expanded, trials=trials, total_duration_s=sum(t.duration_s for t in trials))


def test_friction_id_session_gives_a_viscous_line_and_breakaway_statistics(out_dir: Path) -> None:
    session = Session(_friction_id_subset(), SimRig(seed=7, chunk_s=1.0), ParticipantInfo("P01", number=1), out_dir,
                      realtime=False)  # fmt: skip
    assert session.run() is SessionState.finished, session.error
    (archive,) = out_dir.rglob("*.mcap")
    res = main("analyze", "--json", str(archive))
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    (sess,) = out["sessions"]
    assert sess["problems"] == []
    fm = sess["friction_metrics"]
    assert fm["viscous_status"] == "ok" and fm["viscous_n_pulls"] == 6
    assert fm["viscous_slope_kg_s"] > 0 and fm["viscous_intercept_n"] > 0 and fm["viscous_r_squared"] > 0.8
    assert fm["breakaway_n"] == 3 and fm["breakaway_n_without_motion"] == 0
    assert 0 < fm["breakaway_min_n"] <= fm["breakaway_mean_n"] <= fm["breakaway_max_n"]
    assert fm["breakaway_ratio_max_min"] >= 1.0 and fm["breakaway_sd_n"] > 0
    pulls = [t["metrics"] for t in out["trials"] if t["kind"] == "friction_speed"]
    # each pull's measured speed is its commanded one, and the friction grows with speed
    assert all(abs(p["cable_speed_m_s"] - p["speed_m_s"]) < 0.05 * p["speed_m_s"] for p in pulls)
    by_speed = sorted(pulls, key=lambda p: p["speed_m_s"])
    assert by_speed[-1]["friction_force_n"] > by_speed[0]["friction_force_n"] + 3.0
    ramps = [t["metrics"]["breakaway_force_n"] for t in out["trials"] if t["kind"] == "friction_breakaway"]
    assert sorted(ramps) == [fm["breakaway_min_n"], *sorted(ramps)[1:-1], fm["breakaway_max_n"]]
